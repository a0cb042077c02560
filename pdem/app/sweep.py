"""``python -m pdem sweep``: the speed-accuracy trade of stiffness reduction and time step, measured.

For every stiffness reduction R (E and G of every material of the scene, as the scene file gives
them, divided by R: this replaces the scene's own ``contact.stiffness_reduction``) and every time
step (a fraction of the Rayleigh time at that stiffness, or an absolute step written ``1e-5s``):

micro-benchmarks, at the scene's particle material, radius, interactions, contact model and
``simulation.max_impact_speed`` v (no gravity):
    * head-on particle-particle impact at relative speed v and particle-wall impact at v: measured
      restitution and its relative error against the requested one, each the worst of three
      phases of the first contact step within a step (at coarse steps the result depends on where
      the contact starts between two steps);
    * the largest overlap / radius ratio and the number of steps the contact lasts;
    * the energy error of the same head-on impact made elastic (``damping = "none"``,
      KE_after / KE_before - 1; > 0 is energy created by the integrator);
    * the tangential restitution -u_t'/u_t of the contact point of an oblique wall impact at 20 deg
      from the normal, and its absolute difference to the finest setting of the sweep;
the scene itself (optionally shortened by ``--duration``): wall time of the stepping loop,
particle-steps/s, final maximum kinetic energy, maximum overlap ratio, angle of repose (through
``pdem.analysis.pile.angle_of_repose`` when that module is present), and whether it stayed stable (pdem's
stability monitor raised ``InstabilityError``: stable = False with the reason). A setting that
pdem's start-up check of the time step refuses (pdem.engine.startcheck: the max_dt_ratio ceiling or
an impact of some contact pair of the scene off by more than max_restitution_error, or creating
energy) is recorded as refused = True with the refusal as its reason, and its scene part is not
run; its micro-benchmark columns still show what the step does to an impact.

Outputs in ``--out``: ``sweep.csv`` (one row per setting), ``sweep.png`` (cost against error with
the Pareto front), ``sweep.md`` (recommendation, the cost in accuracy of every coarser step, and
the paragraph for the README on the paper's configuration), and ``runs/<setting>/`` with each
scene run's diagnostics.csv.
"""
from __future__ import annotations

import csv
import dataclasses
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from pdem.engine.impacts import benchmark_setup, impact_scene_text, run_impact
from pdem.engine.simulation import Simulation
from pdem.model import pile_axes, rayleigh_time
from pdem.scene.writer import dump_toml

PAPER_FULL_DT = 1e-6      # the paper's "initial" configuration (real moduli)
PAPER_REDUCED_DT = 1e-5   # the paper's "reduction 1" (E, G / 10)
PAPER_REDUCTION = 10.0
OBLIQUE_ANGLE_DEG = 20.0  # from the normal: tan 20 deg = 0.36 < 3.5 mu (1 + e) for mu >= 0.1
PHASES = (0.25, 0.5, 0.75)

DEFAULT_TOLERANCE = "restitution=1%,overlap=1%,angle=1deg"
TOLERANCE_KEYS = {
    "restitution": "relative error of the restitution (worst of particle-particle and -wall)",
    "overlap": "largest overlap / radius (impacts and scene)",
    "angle": "angle of repose against the finest setting [deg]",
    "energy": "|energy error| of an elastic impact (relative)",
    "tangential": "|tangential restitution - finest setting's|",
}

COLUMNS = [
    "reduction", "dt_fraction", "dt", "t_rayleigh", "steps_per_contact",
    "restitution_requested_pp", "restitution_pp", "restitution_error_pp",
    "restitution_requested_pw", "restitution_pw", "restitution_error_pw", "restitution_error",
    "max_overlap_ratio_impact", "elastic_energy_error", "tangential_restitution",
    "tangential_restitution_error", "impacts_stable",
    "scene_steps", "scene_time", "wall_seconds", "particle_steps_per_second",
    "final_max_kinetic_energy", "max_overlap_ratio_scene", "removed", "angle_of_repose",
    "angle_error", "max_overlap_ratio", "stable", "refused", "speedup", "within_tolerance",
    "reason",
]


class SweepError(Exception):
    """Bad sweep input (the CLI turns it into exit 2)."""


# ------------------------------------------------------------------------------------------
# command line
# ------------------------------------------------------------------------------------------

def add_arguments(parser) -> None:
    parser.add_argument("scene", nargs="?", default="sandpile",
                        help="scene file (TOML) or embedded scene name; default sandpile")
    parser.add_argument("--reduction", default="1,10,100",
                        help="comma-separated stiffness reductions >= 1 (E and G divided by each; "
                             "replaces the scene's contact.stiffness_reduction); default 1,10,100")
    parser.add_argument("--dt-fraction", default="0.05,0.1,0.2,0.5,1,2",
                        help="comma-separated time steps as fractions of the Rayleigh time at "
                             "each stiffness; an entry ending in 's' is an absolute step "
                             "(e.g. 1e-5s); default 0.05,0.1,0.2,0.5,1,2")
    parser.add_argument("--duration", type=float, default=None,
                        help="simulated seconds of the scene part (default: the scene's duration)")
    parser.add_argument("--ranks", type=int, default=1,
                        help="run the scene part under mpiexec -n N (default 1: in-process)")
    parser.add_argument("--tolerance", default=DEFAULT_TOLERANCE,
                        help="acceptance limits, e.g. restitution=1%%,overlap=1%%,angle=1deg "
                             "(also energy=, tangential=); default " + DEFAULT_TOLERANCE.replace("%", "%%"))
    parser.add_argument("--no-scene", action="store_true",
                        help="micro-benchmarks only (skip running the scene)")
    parser.add_argument("--out", type=Path, default=None,
                        help="output folder (default pdem-out/sweep-<scene>)")


def parse_list(text: str, name: str, minimum: float) -> list:
    out = []
    for item in str(text).split(","):
        item = item.strip()
        if not item:
            continue
        try:
            v = float(item)
        except ValueError:
            raise SweepError(f"--{name}: {item!r} is not a number") from None
        if not math.isfinite(v) or v < minimum or (minimum == 0 and v == 0):
            raise SweepError(f"--{name}: {item!r} must be a finite number "
                             + (f">= {minimum:g}" if minimum else "> 0"))
        out.append(v)
    if not out:
        raise SweepError(f"--{name}: empty list")
    return sorted(set(out))


def parse_steps(text: str) -> list:
    """``[(kind, value)]`` with kind "fraction" (of t_R) or "seconds"."""
    out = []
    for item in str(text).split(","):
        item = item.strip()
        if not item:
            continue
        kind = "fraction"
        raw = item
        if item.lower().endswith("s"):
            kind, raw = "seconds", item[:-1]
        try:
            v = float(raw)
        except ValueError:
            raise SweepError(f"--dt-fraction: {item!r} is neither a number nor a step in "
                             "seconds like 1e-5s") from None
        if not math.isfinite(v) or v <= 0:
            raise SweepError(f"--dt-fraction: {item!r} must be > 0")
        if (kind, v) not in out:
            out.append((kind, v))
    if not out:
        raise SweepError("--dt-fraction: empty list")
    return out


def parse_tolerance(text: str) -> dict:
    """``"restitution=1%,overlap=1%,angle=1deg"`` -> {"restitution": 0.01, ...} (angle in deg)."""
    tol = {}
    for item in str(text).split(","):
        item = item.strip()
        if not item:
            continue
        if "=" not in item:
            raise SweepError(f"--tolerance: {item!r}: expected KEY=VALUE, keys: "
                             + ", ".join(TOLERANCE_KEYS))
        key, raw = (s.strip() for s in item.split("=", 1))
        if key not in TOLERANCE_KEYS:
            raise SweepError(f"--tolerance: unknown key {key!r}; keys: " + ", ".join(TOLERANCE_KEYS))
        scale = 1.0
        if raw.endswith("%"):
            raw, scale = raw[:-1], 0.01
        elif raw.endswith("deg"):
            raw = raw[:-3]
            if key != "angle":
                raise SweepError(f"--tolerance: {key} takes a fraction or a percentage, not deg")
        try:
            v = float(raw) * scale
        except ValueError:
            raise SweepError(f"--tolerance: {item!r}: {raw!r} is not a number") from None
        if not math.isfinite(v) or v < 0:
            raise SweepError(f"--tolerance: {item!r} must be >= 0")
        tol[key] = v
    return tol


# ------------------------------------------------------------------------------------------
# micro-benchmarks
# ------------------------------------------------------------------------------------------

def _measure(setup, reduction, dt, kind, reasons, label, **kw) -> dict:
    """One impact with pdem's stability monitor on; if the monitor stops it, the reason is
    recorded and the impact is measured again with the monitor relaxed, so that the columns
    show what that step produces (impacts_stable = False then marks the row)."""
    res = run_impact(impact_scene_text(setup, reduction, dt, kind, **kw), kind, Simulation)
    if not res["stable"]:
        reasons.append(f"{label}: {res['reason']}")
        res = run_impact(impact_scene_text(setup, reduction, dt, kind, monitor=False, **kw), kind,
                         Simulation)
        res["stopped"] = True
    return res


def micro_benchmarks(setup: dict, reduction: float, dt: float) -> dict:
    """All micro-benchmark columns for one setting (see the module docstring)."""
    row = {"restitution_requested_pp": math.nan, "restitution_pp": math.nan,
           "restitution_error_pp": math.nan, "restitution_requested_pw": math.nan,
           "restitution_pw": math.nan, "restitution_error_pw": math.nan,
           "max_overlap_ratio_impact": 0.0, "elastic_energy_error": math.nan,
           "tangential_restitution": math.nan, "steps_per_contact": math.nan}
    reasons = []
    steps = []
    for kind in ("pp", "pw"):
        it = setup[kind]
        if it is None:
            continue
        row[f"restitution_requested_{kind}"] = it.restitution
        worst = None
        for phase in PHASES:
            res = _measure(setup, reduction, dt, kind, reasons, f"{kind} impact", phase=phase)
            row["max_overlap_ratio_impact"] = max(row["max_overlap_ratio_impact"], res["overlap"])
            if not res["stable"] or math.isnan(res["restitution"]):
                worst = None
                break
            steps.append(res["steps"])
            if worst is None or abs(res["restitution"] - it.restitution) > abs(worst - it.restitution):
                worst = res["restitution"]
        if worst is not None:
            row[f"restitution_{kind}"] = worst
            row[f"restitution_error_{kind}"] = (abs(worst - it.restitution) / it.restitution
                                                if it.restitution > 0 else abs(worst))
    errors = [row[f"restitution_error_{k}"] for k in ("pp", "pw") if setup[k] is not None]
    row["restitution_error"] = max(errors) if errors and not any(map(math.isnan, errors)) \
        else math.nan
    row["steps_per_contact"] = min(steps) if steps else math.nan
    if setup["pp"] is not None:
        worst = None
        for phase in PHASES:
            res = _measure(setup, reduction, dt, "pp", reasons, "elastic impact", phase=phase,
                           damping="none", restitution=1.0)
            if not res["stable"]:
                worst = None
                break
            err = res["energy_ratio"] - 1.0
            if worst is None or abs(err) > abs(worst):
                worst = err
        row["elastic_energy_error"] = worst if worst is not None else math.nan
    if setup["pw"] is not None:
        res = _measure(setup, reduction, dt, "pw", reasons, "oblique impact",
                       angle_deg=OBLIQUE_ANGLE_DEG)
        if res["stable"]:
            row["tangential_restitution"] = res["tangential"]
    row["impacts_stable"] = not reasons
    row["_micro_reason"] = "; ".join(reasons)
    return row


# ------------------------------------------------------------------------------------------
# the scene part
# ------------------------------------------------------------------------------------------

def _pile_function():
    """``pdem.analysis.pile.angle_of_repose`` or (None, why)."""
    try:
        from pdem.analysis.pile import angle_of_repose  # noqa: PLC0415 - written by another engineer
    except ImportError as exc:
        return None, f"pdem.analysis.pile not available ({exc})"
    return angle_of_repose, ""


def measure_angle(scene, positions, radii) -> tuple:
    """(angle [deg] or nan, note)."""
    fn, why = _pile_function()
    if fn is None:
        return math.nan, why
    if len(radii) == 0:
        return math.nan, "no particles left"
    up, long_ = pile_axes(scene.simulation.gravity, scene.domain.lo, scene.domain.hi)
    try:
        result = fn(np.asarray(positions, float), np.asarray(radii, float), long_, up)
        if isinstance(result, dict):
            result = result.get("angle", result.get("angle_deg", math.nan))
        elif isinstance(result, (tuple, list)):
            result = result[0]
        elif hasattr(result, "mean_angle_deg"):  # pdem.analysis.pile.PileMeasurement
            for name in ("mean_angle_deg", "left_angle_deg", "right_angle_deg"):
                value = getattr(result, name, None)
                if value is not None:
                    return float(value), ""
            return math.nan, "angle_of_repose found no flank to fit"
        elif hasattr(result, "angle"):
            result = result.angle
        return float(result), ""
    except Exception as exc:  # noqa: BLE001 - the angle is one column; never lose the sweep
        return math.nan, f"angle_of_repose failed: {type(exc).__name__}: {exc}"


def read_diagnostics_csv(path: Path) -> list:
    if not path.is_file():
        return []
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def _scene_columns_from_rows(rows: list, steps: int, wall: float, particles: int) -> dict:
    col = {"scene_steps": steps, "wall_seconds": wall,
           "particle_steps_per_second": particles * steps / wall if wall > 0 else math.nan,
           "final_max_kinetic_energy": math.nan, "max_overlap_ratio_scene": math.nan,
           "removed": 0, "scene_time": math.nan}
    if rows:
        col["final_max_kinetic_energy"] = float(rows[-1]["max_kinetic_energy"])
        col["max_overlap_ratio_scene"] = max(float(r["max_overlap_ratio"]) for r in rows)
        col["removed"] = int(rows[-1]["removed"])
        col["scene_time"] = float(rows[-1]["time"])
    return col


def scaled_scene(scene, reduction: float, dt: float):
    """The scene with ``contact.stiffness_reduction`` and ``simulation.dt`` replaced."""
    return dataclasses.replace(
        scene, contact=dataclasses.replace(scene.contact, stiffness_reduction=float(reduction)),
        simulation=dataclasses.replace(scene.simulation, dt=float(dt)))


def start_up_refusal(scene, reduction: float, dt: float) -> str:
    """'' when pdem accepts dt for the scene at this reduction, else the refusal of its start-up
    check of the time step (pdem.engine.startcheck.check_time_step, which every Simulation runs)."""
    from pdem.engine.generate import build_particles
    from pdem.engine.startcheck import TimeStepError, check_time_step
    from pdem.model import Model
    scaled = Model.from_scene(scaled_scene(scene, reduction, dt))
    ts = scaled.time_step(build_particles(scaled.scene), float(dt))
    try:
        check_time_step(scaled, ts, simulation_class=Simulation)
    except TimeStepError as exc:
        return str(exc)
    return ""


REFUSED_NOTE = "scene not run where pdem refuses the step at start-up"


def _not_run(note: str) -> dict:
    return {"scene_steps": 0, "wall_seconds": math.nan, "stable_scene": True,
            "reason_scene": "", "angle_of_repose": math.nan, "angle_note": note,
            "particle_steps_per_second": math.nan, "final_max_kinetic_energy": math.nan,
            "max_overlap_ratio_scene": math.nan, "removed": 0, "scene_time": math.nan}


def run_scene_inprocess(scene, reduction: float, dt: float, n_steps: int, out_dir: Path,
                        log=None) -> dict:
    from pdem.engine.startcheck import TimeStepError
    from pdem.engine.driver import run_simulation
    from pdem.engine.monitor import InstabilityError
    from pdem.engine.simulation import Simulation
    scaled = scaled_scene(scene, reduction, dt)
    try:
        sim = Simulation(scaled, dt=float(dt))
    except TimeStepError as exc:
        return dict(_not_run(REFUSED_NOTE), refused_scene=str(exc))
    t0 = time.perf_counter()
    stable, reason = True, ""
    try:
        summary = run_simulation(sim, n_steps, out_dir, log=log or (lambda *a: None),
                                 write_frames=False)
        wall = summary.wall_seconds
        steps = summary.steps
        particles = summary.particles
    except InstabilityError as exc:
        stable, reason = False, str(exc)
        wall = time.perf_counter() - t0
        steps = sim.step
        particles = sim.n_owned
    rows = read_diagnostics_csv(out_dir / "diagnostics.csv")
    col = _scene_columns_from_rows(rows, steps, wall, particles)
    col.update(stable_scene=stable, reason_scene=reason, angle_of_repose=math.nan, angle_note="")
    if stable:
        frame = sim.gather_frame()
        col["angle_of_repose"], col["angle_note"] = measure_angle(scaled, frame["position"],
                                                                  frame["radius"])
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
    cand = Path(sys.executable).parent / "mpiexec"
    if cand.exists():
        return str(cand)
    import shutil
    found = shutil.which("mpiexec")
    if not found:
        raise SweepError("--ranks > 1 needs mpiexec next to the Python interpreter or on PATH")
    return found


def _last_frame(out_dir: Path):
    """``(position, radius)`` of the frame with the highest step in ``out_dir/particles.h5``."""
    from pdem.io import list_frames, open_h5
    path = out_dir / "particles.h5"
    if not path.is_file():
        return None
    with open_h5(path) as h5:
        frames = list_frames(h5)
        if not frames:
            return None
        last = h5[frames[-1]["group"]]
        return np.asarray(last["position"]), np.asarray(last["radius"])


def run_scene_mpi(source: str, scene, reduction: float, dt: float, n_steps: int, out_dir: Path,
                  ranks: int) -> dict:
    out_dir.mkdir(parents=True, exist_ok=True)
    scene_file = out_dir / "scene.toml"
    scene_file.write_text(scene_text_with_reduction(source, reduction), encoding="utf-8")
    want_angle = _pile_function()[0] is not None
    # no --force: the sweep runs only steps that pdem accepts (sweep() asks it first)
    cmd = [mpiexec_path(), "-n", str(ranks), sys.executable, "-m", "pdem", "run", str(scene_file),
           "--dt", repr(float(dt)), "--steps", str(n_steps), "--out", str(out_dir)]
    if not want_angle:
        cmd.append("--no-frames")
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True)
    elapsed = time.perf_counter() - t0
    (out_dir / "run.log").write_text(proc.stdout + proc.stderr, encoding="utf-8")
    rows = read_diagnostics_csv(out_dir / "diagnostics.csv")
    steps = int(rows[-1]["step"]) if rows else 0
    wall = float(rows[-1]["wall_seconds"]) if rows and rows[-1].get("wall_seconds") else elapsed
    particles = int(rows[-1]["particles"]) if rows else 0
    col = _scene_columns_from_rows(rows, steps, wall, particles)
    stable, reason = True, ""
    if proc.returncode == 3:
        stable = False
        reason = next((ln[len("unstable: "):] for ln in proc.stderr.splitlines()
                       if ln.startswith("unstable: ")), proc.stderr.strip()[-300:])
    elif proc.returncode != 0:
        raise SweepError(f"`{' '.join(cmd)}` failed (exit {proc.returncode}): "
                         f"{proc.stderr.strip()[-500:]}")
    col.update(stable_scene=stable, reason_scene=reason, angle_of_repose=math.nan, angle_note="")
    if stable:
        if want_angle:
            frame = _last_frame(out_dir)
            if frame is not None:
                col["angle_of_repose"], col["angle_note"] = measure_angle(scene, *frame)
        else:
            col["angle_note"] = _pile_function()[1]
    return col


# ------------------------------------------------------------------------------------------
# analysis
# ------------------------------------------------------------------------------------------

def _nan(x) -> bool:
    return x is None or (isinstance(x, float) and math.isnan(x))


def check_tolerance(row: dict, tol: dict) -> tuple:
    """(ok, list of failed criteria)."""
    failed = []
    if row.get("refused"):
        failed.append("refused at start-up")
    if not row["stable"]:
        failed.append("scene unstable")
    if not row["impacts_stable"]:
        failed.append("impacts stopped by the monitor")
    checks = {
        "restitution": row["restitution_error"],
        "overlap": row["max_overlap_ratio"],
        "angle": row["angle_error"],
        "energy": abs(row["elastic_energy_error"]) if not _nan(row["elastic_energy_error"]) else math.nan,
        "tangential": row["tangential_restitution_error"],
    }
    for key, limit in tol.items():
        value = checks[key]
        if _nan(value):
            if key == "angle" and _nan(row["angle_of_repose"]):
                continue  # not measured (no pile module, scene skipped or stopped)
            if not failed:
                failed.append(f"{key} not measured")
        elif value > limit:
            failed.append(f"{key} {value:.3g} > {limit:.3g}")
    return not failed, failed


def pareto_front(points: list) -> list:
    """Indices of the (cost, error) points not dominated by another (lower cost and error)."""
    idx = sorted(range(len(points)), key=lambda i: (points[i][0], points[i][1]))
    front, best = [], math.inf
    for i in idx:
        if points[i][1] < best:
            front.append(i)
            best = points[i][1]
    return front


def finalize(rows: list, tol: dict) -> None:
    """Reference-relative columns (tangential, angle, speedup), max_overlap_ratio, tolerance."""
    if not rows:
        return
    ref = min(rows, key=lambda r: (r["reduction"], r["dt"]))
    full = reference_full(rows)
    for r in rows:
        r["tangential_restitution_error"] = abs(r["tangential_restitution"] - ref["tangential_restitution"])
        r["angle_error"] = abs(r["angle_of_repose"] - ref["angle_of_repose"])
        r["max_overlap_ratio"] = np.nanmax([r["max_overlap_ratio_impact"],
                                            r.get("max_overlap_ratio_scene", math.nan)]) \
            if not (_nan(r["max_overlap_ratio_impact"]) and _nan(r.get("max_overlap_ratio_scene"))) \
            else math.nan
        if full is not None and not _nan(r["wall_seconds"]) and r["stable"] and r["wall_seconds"] > 0 \
                and not _nan(full["wall_seconds"]):
            r["speedup"] = full["wall_seconds"] / r["wall_seconds"]
        else:
            r["speedup"] = math.nan
        ok, failed = check_tolerance(r, tol)
        r["within_tolerance"] = ok
        r["_failed"] = failed


def recommend(rows: list):
    """The setting ``sweep.md`` recommends: the fastest (least scene wall time) of the rows
    ``finalize`` marked within every tolerance; None when no row is, or none has a wall time
    (scene part skipped). Equal wall times go to the smaller stiffness reduction, then the
    smaller dt (the setting closer to the real material and the finer step)."""
    ok = [r for r in rows if r["within_tolerance"] and not _nan(r["wall_seconds"])]
    if not ok:
        return None
    return min(ok, key=lambda r: (r["wall_seconds"], r["reduction"], r["dt"]))


def reference_full(rows: list):
    """The full-model row the speed-ups refer to: the smallest reduction at the paper's 1e-6 s
    if the sweep has it, else its smallest step."""
    rmin = min(r["reduction"] for r in rows)
    cands = [r for r in rows if r["reduction"] == rmin]
    paper = [r for r in cands if abs(r["dt"] / PAPER_FULL_DT - 1) < 0.02]
    pool = paper or cands
    stable = [r for r in pool if r["stable"] and not _nan(r["wall_seconds"])]
    return min(stable or pool, key=lambda r: r["dt"]) if pool else None


def _short(reason: str, n: int = 170) -> str:
    reason = reason.split(";")[0] if reason else ""
    return reason if len(reason) <= n else reason[:n] + " ..."


def _fmt(x, spec=".3g", pct=False) -> str:
    if isinstance(x, bool):
        return "yes" if x else "no"
    if _nan(x):
        return "-"
    if pct:
        return f"{100 * x:.2f} %"
    return format(x, spec)


def write_csv(rows: list, path: Path) -> None:
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(COLUMNS)
        for r in rows:
            vals = []
            for c in COLUMNS:
                v = r.get(c, "")
                if isinstance(v, bool):
                    v = "true" if v else "false"
                elif isinstance(v, (float, np.floating)):
                    v = "" if math.isnan(v) else repr(float(v))
                elif isinstance(v, np.integer):
                    v = int(v)
                vals.append(v)
            w.writerow(vals)


def plot(rows: list, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    from matplotlib.figure import Figure
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    fig = Figure(figsize=(7.5, 5.0))
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    floor = 1e-5
    timed = any(not _nan(r["wall_seconds"]) for r in rows)
    rows = [dict(r, _cost=(r["wall_seconds"] if timed else 1.0 / r["dt"])) for r in rows]
    ok = [r for r in rows if r["stable"] and not _nan(r["_cost"])
          and not _nan(r["restitution_error"])]
    top = max([max(r["restitution_error"], floor) for r in ok] + [1e-2]) * 3
    markers = "osD^v<>p*h"
    for k, red in enumerate(sorted({r["reduction"] for r in rows})):
        sel = [r for r in ok if r["reduction"] == red]
        ax.scatter([r["_cost"] for r in sel], [max(r["restitution_error"], floor) for r in sel],
                   marker=markers[k % len(markers)], label=f"reduction {red:g}", zorder=3)
        for r in sel:
            ax.annotate(f"{r['dt_fraction']:.2g} t_R", (r["_cost"],
                        max(r["restitution_error"], floor)), textcoords="offset points",
                        xytext=(4, 4), fontsize=7)
    stopped = [r for r in ok if not r["impacts_stable"]]
    if stopped:
        ax.scatter([r["_cost"] for r in stopped],
                   [max(r["restitution_error"], floor) for r in stopped], s=120,
                   facecolors="none", edgecolors="red", label="impacts stopped by monitor", zorder=4)
    bad = [r for r in rows if not r["stable"] and not _nan(r["_cost"])]
    if bad:
        ax.scatter([max(r["_cost"], 1e-3) for r in bad], [top] * len(bad), marker="x",
                   color="red", label="unstable (stopped)", zorder=3)
    good = [r for r in ok if r["impacts_stable"]]
    if good:
        pts = [(r["_cost"], max(r["restitution_error"], floor)) for r in good]
        front = pareto_front(pts)
        fx = [pts[i][0] for i in front]
        fy = [pts[i][1] for i in front]
        ax.step(fx, fy, where="post", color="k", lw=1, ls="--", label="Pareto front", zorder=2)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("cost: wall time of the scene run [s]" if timed
                  else "cost: steps per simulated second (scene not run)")
    ax.set_ylabel("restitution error (worst of pp / pw impacts)")
    ax.set_title("pdem sweep: cost against error")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(str(path), dpi=120)


def paper_paragraph(rows: list, scene_name: str, shortened: str) -> str:
    """The README sentence on the paper's configuration, or why it cannot be written."""
    red = [r for r in rows if r["reduction"] == PAPER_REDUCTION
           and abs(r["dt"] / PAPER_REDUCED_DT - 1) < 0.02]
    full = reference_full(rows)
    if not red or full is None or full["reduction"] != 1.0:
        return ("(The paper's point was not in this sweep: add `--reduction 1,10` and "
                "`--dt-fraction ...,1e-6s,1e-5s` to measure it.)")
    r = red[0]
    if r.get("refused"):
        speed = ("not run: pdem refuses this step at start-up (" + _short(r["refusal"], 240)
                 + ")")
    elif _nan(r["wall_seconds"]) or _nan(full["wall_seconds"]):
        speed = "speed not measured (scene not run)"
    elif not r["stable"]:
        speed = "not faster in any useful sense: the scene run was stopped as unstable"
    else:
        speed = (f"{full['wall_seconds'] / r['wall_seconds']:.1f} times faster than the full "
                 f"model (reduction 1 at dt = {full['dt']:.3g} s = {full['dt_fraction']:.2f} t_R)")
    rest = (f"restitution off by {_fmt(r['restitution_error_pp'], pct=True)} (particle-particle) "
            f"and {_fmt(r['restitution_error_pw'], pct=True)} (particle-wall) at "
            f"{r_speed(rows)} m/s" if not _nan(r["restitution_error"])
            else "restitution not measurable (the impact benchmark diverged)")
    if not r["impacts_stable"]:
        first = r.get("_micro_reason", "").split(";")[0]
        crit = ("energy rise" if "energy rose" in first else "overlap limit" if "overlap" in first
                else "non-finite state" if "non-finite" in first else "monitor")
        rest += (f" (pdem's stability monitor stops such impacts: {crit}; the values are measured "
                 "with the monitor relaxed)")
    if _nan(r["angle_of_repose"]):
        angle = "angle of repose not measured (" + (r.get("angle_note") or "no pile") + ")"
    elif shortened:
        angle = (f"angle of repose not meaningful on this shortened stretch (the particles have "
                 f"not formed a pile; the fitted surfaces differ by {r['angle_error']:.2f} deg)")
    else:
        angle = f"angle of repose by {r['angle_error']:.2f} deg"
    stab = ("not run (refused at start-up)" if r.get("refused") else "not run"
            if _nan(r["wall_seconds"]) else "stable over the simulated stretch"
            if r["stable"] else f"stopped as unstable ({_short(r['reason_scene'])})")
    return (f"Measured by `python -m pdem sweep` on the `{scene_name}` scene{shortened}: "
            f"reduction 10 at dt = 1e-5 s ({r['dt_fraction']:.2f} t_R, "
            f"{_fmt(r['steps_per_contact'], '.0f')} steps per contact at "
            f"{r_speed(rows)} m/s): {speed}; {rest}; {angle}; elastic-impact energy error "
            f"{_fmt(r['elastic_energy_error'], pct=True)}; scene run {stab}.")


_SPEED = {"v": math.nan}


def r_speed(rows) -> str:
    return f"{_SPEED['v']:g}"


def write_markdown(rows: list, path: Path, *, scene, command: str, tol: dict, shortened: str,
                   notes: list) -> str:
    lines = [f"# pdem sweep: {scene.name}", "", f"Command: `{command}`", "",
             f"Scene: `{scene.source}` ({len(rows)} settings). Micro-benchmarks at "
             f"{_SPEED['v']:g} m/s (scene.simulation.max_impact_speed)."]
    if shortened:
        lines += ["", f"**Scene part{shortened}**: wall times, speed-ups, the angle of repose and "
                      "the scene's stability refer to that only, not to a full run."]
    lines += ["", "Tolerances: " + ", ".join(f"{k} <= {v:g}{' deg' if k == 'angle' else ''}"
                                             for k, v in tol.items()) + ".", ""]
    best = recommend(rows)
    lines.append("## Recommendation")
    lines.append("")
    if best is not None:
        lines.append(f"Fastest setting within the tolerances: **reduction {best['reduction']:g}, "
                     f"dt = {best['dt']:.3g} s ({best['dt_fraction']:.3g} t_R)**: "
                     f"{best['wall_seconds']:.1f} s, {_fmt(best['speedup'], '.1f')}x the full "
                     f"model; restitution error {_fmt(best['restitution_error'], pct=True)}, "
                     f"overlap {_fmt(best['max_overlap_ratio'], pct=True)}, "
                     f"{_fmt(best['steps_per_contact'], '.0f')} steps per contact.")
    else:
        lines.append("No setting of this sweep meets every tolerance; see the failures below.")
    lines += ["", "## Paper's configuration (for the README)", "",
              paper_paragraph(rows, scene.name, shortened), "", "## All settings", "",
              "| reduction | dt [s] | dt/t_R | steps/contact | e error pp | e error pw | "
              "overlap | elastic energy err | tang. e (err) | wall [s] | speed-up | "
              "particle-steps/s | angle [deg] | stable | within tol. |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(
            f"| {r['reduction']:g} | {r['dt']:.3g} | {r['dt_fraction']:.3g} | "
            f"{_fmt(r['steps_per_contact'], '.0f')} | {_fmt(r['restitution_error_pp'], pct=True)} | "
            f"{_fmt(r['restitution_error_pw'], pct=True)} | {_fmt(r['max_overlap_ratio'], pct=True)} | "
            f"{_fmt(r['elastic_energy_error'], pct=True)} | {_fmt(r['tangential_restitution'])} "
            f"({_fmt(r['tangential_restitution_error'])}) | {_fmt(r['wall_seconds'], '.2f')} | "
            f"{_fmt(r['speedup'], '.2f')} | {_fmt(r['particle_steps_per_second'], '.3g')} | "
            f"{_fmt(r['angle_of_repose'], '.1f')} | "
            f"{'refused' if r.get('refused') else _fmt(r['stable'])} | "
            f"{'yes' if r['within_tolerance'] else 'no: ' + ', '.join(r['_failed'])} |")
    lines += ["", "## What each coarser step costs", ""]
    for red in sorted({r["reduction"] for r in rows}):
        sel = sorted((r for r in rows if r["reduction"] == red), key=lambda r: r["dt"])
        for a, b in zip(sel, sel[1:]):
            gain = (a["wall_seconds"] / b["wall_seconds"]
                    if not _nan(a["wall_seconds"]) and not _nan(b["wall_seconds"])
                    and b["wall_seconds"] > 0 and b["stable"] else math.nan)
            text = (f"- reduction {red:g}, {a['dt_fraction']:.3g} -> {b['dt_fraction']:.3g} t_R "
                    f"(dt {a['dt']:.3g} -> {b['dt']:.3g} s): "
                    + (f"{gain:.2f}x faster; " if not _nan(gain) else "")
                    + f"restitution error {_fmt(a['restitution_error'], pct=True)} -> "
                    f"{_fmt(b['restitution_error'], pct=True)}, overlap "
                    f"{_fmt(a['max_overlap_ratio'], pct=True)} -> "
                    f"{_fmt(b['max_overlap_ratio'], pct=True)}, elastic energy error "
                    f"{_fmt(a['elastic_energy_error'], pct=True)} -> "
                    f"{_fmt(b['elastic_energy_error'], pct=True)}, tangential restitution "
                    f"{_fmt(a['tangential_restitution'])} -> {_fmt(b['tangential_restitution'])}, "
                    f"steps per contact {_fmt(a['steps_per_contact'], '.0f')} -> "
                    f"{_fmt(b['steps_per_contact'], '.0f')}")
            if not b["impacts_stable"]:
                text += (f"; pdem's stability monitor stops the impacts at the coarser step "
                         f"({_short(b['_micro_reason'])}; their values above are measured with "
                         "the monitor relaxed)")
            if b.get("refused"):
                text += (f"; pdem refuses the coarser step at start-up "
                         f"({_short(b['refusal'])})")
            if not b["stable"]:
                text += f"; the scene run is stopped as unstable ({_short(b['reason_scene'])})"
            lines.append(text + ".")
    lines += ["", "## Notes", "",
              "- restitution error: |e_measured - e_requested| / e_requested, worst of three "
              "phases of contact onset within a step, head-on.",
              f"- tangential restitution: -u_t'/u_t of the contact point, wall impact at "
              f"{OBLIQUE_ANGLE_DEG:g} deg from the normal; error against the finest setting "
              "(smallest reduction, smallest step).",
              "- speed-up: wall time of the full-model reference (smallest reduction, at the "
              "paper's 1e-6 s when swept, else its smallest step) over the setting's.",
              "- impacts_stable = no: pdem's stability monitor stops the impact benchmark at that "
              "step; its columns then hold what the step produces with the monitor relaxed. "
              "stable = no: the monitor stopped the scene run (reason column).",
              "- refused: pdem's start-up check of the time step (pdem.engine.startcheck: every "
              "contact pair's impact at max_impact_speed, and the max_dt_ratio ceiling) refuses "
              "the step, so the scene part is not run; the micro-benchmark columns still show "
              "what the step does."]
    lines += [f"- {n}" for n in notes]
    text = "\n".join(lines) + "\n"
    path.write_text(text, encoding="utf-8")
    return text


# ------------------------------------------------------------------------------------------
# driver
# ------------------------------------------------------------------------------------------

def sweep(scene_source: str, reductions, steps, *, duration=None, ranks=1, tol=None,
          out_dir: Path, run_scene=True, log=print) -> list:
    from pdem.scene import load_scene
    scene = load_scene(scene_source)
    tol = parse_tolerance(DEFAULT_TOLERANCE) if tol is None else tol
    setup = benchmark_setup(scene)
    _SPEED["v"] = setup["speed"]
    out_dir.mkdir(parents=True, exist_ok=True)
    T = duration if duration is not None else scene.simulation.duration
    rows = []
    notes = []
    for red in reductions:
        t_r = rayleigh_time(scene, red)
        for kind, value in steps:
            dt = value * t_r if kind == "fraction" else value
            row = {"reduction": float(red), "dt": float(dt), "dt_fraction": dt / t_r,
                   "t_rayleigh": t_r}
            tag = f"r{red:g}_dt{dt:.3g}".replace("+", "")
            log(f"sweep: reduction {red:g}, dt = {dt:.3g} s ({dt / t_r:.3g} t_R): impacts ...")
            row.update(micro_benchmarks(setup, red, dt))
            n_steps = max(1, int(round(T / dt)))
            refusal = start_up_refusal(scene, red, dt)
            if refusal:
                log(f"  refused at start-up: {_short(refusal)}")
                col = dict(_not_run(REFUSED_NOTE), refused_scene=refusal)
            elif run_scene:
                log(f"  scene {scene.name}: {n_steps} steps to t = {n_steps * dt:.4g} s ...")
                if ranks > 1:
                    col = run_scene_mpi(scene_source, scene, red, dt, n_steps,
                                        out_dir / "runs" / tag, ranks)
                else:
                    col = run_scene_inprocess(scene, red, dt, n_steps, out_dir / "runs" / tag)
            else:
                col = _not_run("scene not run (--no-scene)")
            refused = col.pop("refused_scene", "")
            row.update(col)
            row["stable"] = bool(col["stable_scene"])
            row["refused"] = bool(refused)
            row["refusal"] = refused
            micro = row.pop("_micro_reason", "")
            reasons = [x for x in (f"refused at start-up: {refused}" if refused else "", micro,
                                   col.get("reason_scene", "")) if x]
            row["reason"] = "; ".join(reasons)
            row["reason_scene"] = col.get("reason_scene", "")
            row["_micro_reason"] = micro if not row["impacts_stable"] else ""
            if col.get("angle_note") and col["angle_note"] not in notes:
                notes.append(col["angle_note"])
            log(f"  e error {_fmt(row['restitution_error'], pct=True)}, overlap "
                f"{_fmt(row['max_overlap_ratio_impact'], pct=True)}, "
                f"{_fmt(row['steps_per_contact'], '.0f')} steps/contact, scene "
                f"{_fmt(row['wall_seconds'], '.2f')} s, stable {row['stable']}"
                + (f" ({row['reason'][:120]})" if row["reason"] else ""))
            rows.append(row)
    rows.sort(key=lambda r: (r["reduction"], r["dt"]))
    finalize(rows, tol)
    return rows, scene, notes


def main(args, out, comm_factory) -> int:
    from pdem.app.cli import UsageError
    try:
        reductions = parse_list(args.reduction, "reduction", 1.0)
        steps = parse_steps(args.dt_fraction)
        tol = parse_tolerance(args.tolerance)
        if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
            raise SweepError(f"--duration = {args.duration}: must be a positive number")
        if args.ranks < 1:
            raise SweepError(f"--ranks = {args.ranks}: must be >= 1")
    except SweepError as exc:
        raise UsageError(str(exc)) from None
    out_dir = args.out if args.out is not None else Path("pdem-out") / f"sweep-{Path(args.scene).stem}"
    try:
        rows, scene, notes = sweep(args.scene, reductions, steps, duration=args.duration,
                                   ranks=args.ranks, tol=tol, out_dir=out_dir,
                                   run_scene=not args.no_scene, log=out)
    except SweepError as exc:
        raise UsageError(str(exc)) from None
    shortened = ""
    if args.no_scene:
        shortened = " (skipped with --no-scene)"
    elif args.duration is not None and args.duration < scene.simulation.duration:
        shortened = (f" (shortened with --duration to the first {args.duration:g} s of its "
                     f"{scene.simulation.duration:g} s)")
    command = "python -m pdem sweep " + " ".join(
        [args.scene, "--reduction", args.reduction, "--dt-fraction", args.dt_fraction]
        + (["--duration", f"{args.duration:g}"] if args.duration is not None else [])
        + (["--ranks", str(args.ranks)] if args.ranks != 1 else [])
        + (["--no-scene"] if args.no_scene else [])
        + ["--tolerance", args.tolerance, "--out", str(out_dir)])
    write_csv(rows, out_dir / "sweep.csv")
    try:
        plot(rows, out_dir / "sweep.png")
    except Exception as exc:  # noqa: BLE001 - the chart is a convenience
        notes.append(f"sweep.png not written: {type(exc).__name__}: {exc}")
    write_markdown(rows, out_dir / "sweep.md", scene=scene, command=command, tol=tol,
                   shortened=shortened, notes=notes)
    out(f"wrote {out_dir / 'sweep.csv'}, {out_dir / 'sweep.png'}, {out_dir / 'sweep.md'}")
    out(paper_paragraph(rows, scene.name, shortened))
    return 0
