"""Starting pdem as MPI subprocesses: which ``mpiexec`` to use."""
from __future__ import annotations

import shutil
import sys
from pathlib import Path
from typing import Optional


def mpiexec_path(on_path: bool = True) -> Optional[str]:
    """The ``mpiexec`` next to ``sys.executable`` (the ``mpich`` wheel installs it there, and it
    starts the MPI that mpi4py loads); else, with ``on_path``, the first on PATH (which may
    belong to another MPI: the run then stops with a launcher-mismatch error); None if none."""
    cand = Path(sys.executable).parent / "mpiexec"
    if cand.exists():
        return str(cand)
    return shutil.which("mpiexec") if on_path else None
