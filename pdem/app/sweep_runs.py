"""The scene part of a sweep setting: the scene run at one stiffness reduction and time step,
in this process or as ``mpiexec -n N python -m pdem run``, and its columns (wall time,
particle-steps/s, final maximum kinetic energy, overlap, removed particles, the angle of repose
of the last frame through :func:`pdem.analysis.piles.measure_piles`, stability)."""
from __future__ import annotations

import math
import shutil
import subprocess
import sys
import time
from pathlib import Path

from pdem.analysis.piles import frame_index, measure_piles
from pdem.analysis.settled import pile_angles
from pdem.app.sweep_impacts import scaled_scene
from pdem.io import read_diagnostics
from pdem.scene.writer import dump_toml

__all__ = ["REFUSED_NOTE", "not_run", "run_scene_inprocess", "run_scene_mpi",
           "scene_text_with_reduction", "mpiexec_path"]

REFUSED_NOTE = "scene not run where pdem refuses the step at start-up"


class MemberError(Exception):
    """A scene run that failed for another reason than instability (the sweep stops)."""


def not_run(note: str) -> dict:
    """The scene columns of a setting whose scene part is not run (``note`` says why)."""
    return {"scene_steps": 0, "wall_seconds": math.nan, "stable_scene": True,
            "reason_scene": "", "angle_of_repose": math.nan, "angle_note": note,
            "particle_steps_per_second": math.nan, "final_max_kinetic_energy": math.nan,
            "max_overlap_ratio_scene": math.nan, "removed": 0, "scene_time": math.nan}


def _scene_columns(diag: dict, steps: int, wall: float, particles: int) -> dict:
    col = {"scene_steps": steps, "wall_seconds": wall,
           "particle_steps_per_second": particles * steps / wall if wall > 0 else math.nan,
           "final_max_kinetic_energy": math.nan, "max_overlap_ratio_scene": math.nan,
           "removed": 0, "scene_time": math.nan}
    if len(diag.get("step", ())):
        col["final_max_kinetic_energy"] = float(diag["max_kinetic_energy"][-1])
        col["max_overlap_ratio_scene"] = float(diag["max_overlap_ratio"].max())
        col["removed"] = int(diag["removed"][-1])
        col["scene_time"] = float(diag["time"][-1])
    return col


def _diagnostics(out_dir: Path) -> dict:
    path = out_dir / "diagnostics.csv"
    return read_diagnostics(path) if path.is_file() else {}


def measure_angle(run_dir: Path, scene) -> tuple:
    """(angle of repose [deg] of the main compartment's pile, or nan; note) of the last frame of
    ``run_dir/particles.h5`` (:func:`pdem.analysis.settled.pile_angles`)."""
    frames = frame_index(run_dir / "particles.h5")
    if not frames:
        return math.nan, "no particle frame written"
    if frames[-1][2] == 0:
        return math.nan, "no particles left"
    angles = pile_angles(measure_piles(run_dir, scene, frames))
    return angles["angle_of_repose"], angles["note"]


def run_scene_inprocess(scene, reduction: float, dt: float, n_steps: int, out_dir: Path,
                        log=None) -> dict:
    from pdem.engine.startcheck import TimeStepError
    from pdem.engine.simulation import InstabilityError, Simulation, run_simulation
    scaled = scaled_scene(scene, reduction, dt)
    try:
        sim = Simulation(scaled, dt=float(dt))
    except TimeStepError as exc:
        return dict(not_run(REFUSED_NOTE), refused_scene=str(exc))
    t0 = time.perf_counter()
    stable, reason = True, ""
    try:
        summary = run_simulation(sim, n_steps, out_dir, log=log or (lambda *a: None))
        wall, steps, particles = summary.wall_seconds, summary.steps, summary.particles
    except InstabilityError as exc:
        stable, reason = False, str(exc)
        wall, steps, particles = time.perf_counter() - t0, sim.step, sim.n_owned
    col = _scene_columns(_diagnostics(out_dir), steps, wall, particles)
    col.update(stable_scene=stable, reason_scene=reason, angle_of_repose=math.nan, angle_note="")
    if stable:
        col["angle_of_repose"], col["angle_note"] = measure_angle(out_dir, scaled)
    return col


def scene_text_with_reduction(source: str, reduction: float) -> str:
    """The scene's TOML with ``contact.stiffness_reduction`` replaced."""
    try:
        import tomllib
    except ModuleNotFoundError:  # pragma: no cover
        import tomli as tomllib  # type: ignore[no-redef]
    from pdem.scene import embedded_scene_text
    path = Path(source)
    text = path.read_text(encoding="utf-8") if path.is_file() else embedded_scene_text(source)
    doc = tomllib.loads(text)
    doc.setdefault("contact", {})["stiffness_reduction"] = float(reduction)
    return dump_toml(doc)


def mpiexec_path() -> str:
    """The ``mpiexec`` next to the Python interpreter (the venv's, matching its MPI), else on PATH."""
    cand = Path(sys.executable).parent / "mpiexec"
    if cand.exists():
        return str(cand)
    found = shutil.which("mpiexec")
    if not found:
        raise MemberError("--ranks > 1 needs mpiexec next to the Python interpreter or on PATH")
    return found


def run_scene_mpi(source: str, scene, reduction: float, dt: float, n_steps: int, out_dir: Path,
                  ranks: int) -> dict:
    out_dir.mkdir(parents=True, exist_ok=True)
    scene_file = out_dir / "scene.toml"
    scene_file.write_text(scene_text_with_reduction(source, reduction), encoding="utf-8")
    # no --force: the sweep runs only steps that pdem accepts (sweep() asks it first)
    cmd = [mpiexec_path(), "-n", str(ranks), sys.executable, "-m", "pdem", "run", str(scene_file),
           "--dt", repr(float(dt)), "--steps", str(n_steps), "--out", str(out_dir)]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True)
    elapsed = time.perf_counter() - t0
    (out_dir / "run.log").write_text(proc.stdout + proc.stderr, encoding="utf-8")
    diag = _diagnostics(out_dir)
    n = len(diag.get("step", ()))
    steps = int(diag["step"][-1]) if n else 0
    wall = float(diag["wall_seconds"][-1]) if n and math.isfinite(diag["wall_seconds"][-1]) \
        else elapsed
    particles = int(diag["particles"][-1]) if n else 0
    col = _scene_columns(diag, steps, wall, particles)
    stable, reason = True, ""
    if proc.returncode == 3:
        stable = False
        reason = next((ln[len("unstable: "):] for ln in proc.stderr.splitlines()
                       if ln.startswith("unstable: ")), proc.stderr.strip()[-300:])
    elif proc.returncode != 0:
        raise MemberError(f"`{' '.join(cmd)}` failed (exit {proc.returncode}): "
                          f"{proc.stderr.strip()[-500:]}")
    col.update(stable_scene=stable, reason_scene=reason, angle_of_repose=math.nan, angle_note="")
    if stable:
        col["angle_of_repose"], col["angle_note"] = measure_angle(out_dir, scene)
    return col
