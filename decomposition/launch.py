"""Which communicator a job gets: ``world_comm`` (a ``SelfComm`` unless an MPI launcher
started several processes), ``launcher_size`` (what the launcher's environment claims) and the
launcher/library mismatch check (an ``mpirun`` of another MPI than mpi4py's starts every process
as a one-rank job).

mpi4py is imported only when the environment says a launcher is at work (or
``PDEM_FORCE_MPI`` is set), so ``import decomposition`` works on machines without MPI.
"""

from __future__ import annotations

import os
import shutil
import sys

from .comm import MpiComm, SelfComm
from .errors import LauncherMismatchError

__all__ = ["world_comm", "launcher_size", "LAUNCHER_ENV_VARS"]

#: Environment variables whose presence means "some MPI launcher started us".
LAUNCHER_ENV_VARS = (
    "OMPI_COMM_WORLD_SIZE",
    "OMPI_COMM_WORLD_RANK",
    "PMI_SIZE",
    "PMI_RANK",
    "PMIX_RANK",
    "PMIX_NAMESPACE",
    "MPI_LOCALNRANKS",
    "HYDRA_CONTROL_FD",
)


def _env_int(env, name: str) -> int | None:
    try:
        return int(env[name])
    except (KeyError, ValueError):
        return None


def launcher_size(env=None) -> int | None:
    """Number of processes an MPI launcher claims to have started, from the environment.

    Looks at Open MPI (``OMPI_COMM_WORLD_SIZE``), MPICH/Hydra and other PMI
    launchers (``PMI_SIZE``, ``MPI_LOCALNRANKS``) and Slurm
    (``SLURM_STEP_NUM_TASKS`` / ``SLURM_NTASKS``, only when PMI/PMIx variables
    show that srun launched us as an MPI task).  Returns ``None`` when no
    launcher variable is present, else the largest size found (>= 1).
    """
    env = os.environ if env is None else env
    if not any(k in env for k in LAUNCHER_ENV_VARS):
        return None
    sizes = [1]
    for name in ("OMPI_COMM_WORLD_SIZE", "PMI_SIZE", "MPI_LOCALNRANKS"):
        v = _env_int(env, name)
        if v is not None:
            sizes.append(v)
    pmi_present = any(k in env for k in ("PMI_RANK", "PMI_SIZE", "PMIX_RANK", "PMIX_NAMESPACE"))
    if pmi_present:
        v = _env_int(env, "SLURM_STEP_NUM_TASKS")
        if v is None:
            v = _env_int(env, "SLURM_NTASKS")
        if v is not None:
            sizes.append(v)
    return max(sizes)


def _mismatch_message(expected: int, MPI) -> str:
    try:
        lib = MPI.Get_library_version().strip().splitlines()[0].strip()
    except Exception:  # pragma: no cover - extremely old MPI
        lib = "<unknown>"
    venv_mpiexec = os.path.join(os.path.dirname(sys.executable), "mpiexec")
    return (
        f"MPI launcher/library mismatch: the environment says a launcher started {expected} "
        f"processes, but MPI_COMM_WORLD has size 1 in this process.\n"
        f"  mpi4py uses: {lib}\n"
        f"  mpirun on PATH: {shutil.which('mpirun')}\n"
        f"  mpiexec on PATH: {shutil.which('mpiexec')}\n"
        "The mpirun/mpiexec on PATH belongs to a different MPI than the one mpi4py uses, "
        "so every process would run as a separate one-rank job.\n"
        "Use the mpiexec from the same environment as this Python, e.g.\n"
        "  $(python -c 'import sys,os;print(os.path.join(os.path.dirname(sys.executable),"
        "\"mpiexec\"))') -n N python ...\n"
        f"  (here: {venv_mpiexec})"
    )


def world_comm() -> SelfComm | MpiComm:
    """Return the communicator for this job: ``MpiComm`` if it has > 1 rank, else ``SelfComm``.

    Cheap path: if no launcher environment variable is present and
    ``PDEM_FORCE_MPI`` is unset, mpi4py is not imported at all.  Otherwise
    mpi4py is imported (initialising MPI); if the launcher claims several
    processes but ``MPI_COMM_WORLD.size == 1``, ``LauncherMismatchError`` is
    raised (the launcher belongs to a different MPI implementation).
    """
    expected = launcher_size()
    force = bool(os.environ.get("PDEM_FORCE_MPI"))
    if expected is None and not force:
        return SelfComm()
    try:
        from mpi4py import MPI
    except ImportError as exc:
        if expected is not None and expected > 1:
            raise LauncherMismatchError(
                f"an MPI launcher started {expected} processes but mpi4py cannot be imported "
                f"({exc}); every process would run as a separate one-rank job"
            ) from exc
        if force:
            raise
        return SelfComm()
    size = MPI.COMM_WORLD.Get_size()
    if size == 1 and expected is not None and expected > 1:
        raise LauncherMismatchError(_mismatch_message(expected, MPI))
    if size > 1:
        return MpiComm(MPI.COMM_WORLD)
    return SelfComm()
