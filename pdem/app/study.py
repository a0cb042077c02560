"""``python -m pdem study paper``: reproduce the paper's comparison and measure what it did not.

The reference study (Gemeli, Casarin & Trentin 2023) runs the sandpile twice, "initial" (real
moduli, dt = 1e-6 s) and "reduction 1" (E and G / 10, dt = 1e-5 s), and judges them by the
curve of the largest particle kinetic energy (its Figure 2) and by snapshots at 0.5, 1.0 and
5.0 s. This command runs three cases, each as its own ``pdem run`` subprocess
(``[mpiexec -n N] python -m pdem run SCENE --out DIR/<case> [--duration T] [--dt DT]``, the
``mpiexec`` next to ``sys.executable``):

==================  ===============  ======================================================
case                scene            what
==================  ===============  ======================================================
initial             sandpile-full    real moduli, the scene's dt (1e-6 s, the paper's)
reduction1          sandpile         E/10, the scene's dt (5e-6 s: the paper's 1e-5 s is
                                     unstable in this scene, see pdem/scenes/sandpile.toml)
reduction1-paper-dt sandpile         E/10 at the paper's dt = 1e-5 s (``--dt 1e-5``)
==================  ===============  ======================================================

and writes a report folder ``DIR``:

* ``report.md``: setup, stability (was the paper's dt stable, and if not when and why it was
  stopped), wall time and speed-up, maximum kinetic energy numbers, snapshots, angle of repose
  per case and its difference from "initial", and what the paper did not have;
* ``max_kinetic_energy.png``: all cases on one chart (the paper's Figure 2, plus total KE);
* ``snapshot_t0.50.png`` etc. (the snapshot times within the simulated duration) and
  ``snapshot_final.png`` (the last frame of every case, with the measured free surface and the
  fitted flanks drawn): side views (x-z) with every sphere drawn to scale, coloured by speed;
* ``study.json`` (every number) and ``study.csv`` (one row per case);
* ``<case>/``: the run folder (diagnostics.csv, particles.h5/.xmf, ...), ``run.log`` (the
  run's output) and ``pile-<compartment>.json`` (:mod:`pdem.analysis.pile` measurement).

A case stopped as numerically unstable (exit 3) is a finding, not a failure: it is reported
with the time and the reason. Exit status: 0 when the report was written and no case failed
for another reason, 1 otherwise.

Cost: the full study runs 5 s of simulated time, i.e. 5e6 steps of 4000 particles for
"initial" (about 1.5 h on 2 cores); ``--duration`` gives a shorter look (the sandpile's inlet
releases its first batch 0.22 m above the floor at 1 m/s downwards, so the first spheres land at
about t = 0.13 s (:func:`first_landing_time`) and shorter durations show free fall only).
"""
from __future__ import annotations

import argparse
import csv
import datetime as _dt
import json
import math
import os
import re
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import numpy as np

from pdem import __version__
from pdem.analysis.piles import (final_state_summary, first_landing_time, frame_index, measure_piles,
                                 nearest_frame, particle_speeds, pile_geometry, read_frame)

__all__ = ["StudyCase", "paper_cases", "run_study", "add_arguments", "main"]

SNAPSHOT_TIMES = (0.5, 1.0, 5.0)     # s: the paper's snapshots
PAPER_REDUCED_DT = 1e-5              # s: the paper's time step for "reduction 1"
SETTLED_SPEED = 0.05                 # m/s: 95th-percentile speed below which a state is "settled"
SETTLED_COORDINATION = 2.0           # contacts per particle (walls included) needed as well
EXIT_OK, EXIT_ERROR = 0, 1


@dataclass(frozen=True)
class StudyCase:
    key: str                 # folder name
    label: str               # legend / table label
    scene: str               # embedded scene name or TOML path
    dt: Optional[float]      # --dt override (None: the scene's)
    paper: str               # the paper's configuration it corresponds to
    note: str = ""


def paper_cases() -> list:
    return [
        StudyCase("initial", "initial", "sandpile-full", None, "initial (E, G real; dt 1e-6 s)",
                  "the paper's dt"),
        StudyCase("reduction1", "reduction 1", "sandpile", None, "reduction 1 (E, G / 10)",
                  "half the paper's dt (the paper's 1e-5 s is unstable in this scene)"),
        StudyCase("reduction1-paper-dt", "reduction 1 at the paper's dt", "sandpile",
                  PAPER_REDUCED_DT, "reduction 1 (E, G / 10; dt 1e-5 s)", "the paper's dt"),
    ]


# ------------------------------------------------------------------------------------------
# command line
# ------------------------------------------------------------------------------------------

def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.description = ("Run the paper's sandpile cases (initial, reduction 1, reduction 1 at the "
                          "paper's dt) as `pdem run` subprocesses and write a report folder: "
                          "report.md, the max kinetic energy chart (the paper's Figure 2), "
                          "snapshots, angle of repose, wall time and speed-up. The full study "
                          "(5 s) takes about 1.5 h on 2 cores for 'initial' alone.")
    parser.add_argument("which", choices=["paper"], help="the study to run (paper: the reference study)")
    parser.add_argument("--duration", type=float, default=None,
                        help="simulated seconds per case (default: the scenes' 5 s)")
    parser.add_argument("--ranks", type=int, default=1,
                        help="MPI ranks per case (mpiexec -n N; default 1 = serial)")
    parser.add_argument("--out", type=Path, default=None,
                        help="report folder (default pdem-out/study-paper)")
    parser.add_argument("--cases", default=None,
                        help="comma-separated subset of the cases initial, reduction1, "
                             "reduction1-paper-dt (default all three)")


def main(args, out, comm_factory) -> int:
    """``python -m pdem study paper``; ``comm_factory`` is not used: the cases run as
    subprocesses (``--ranks``), so the study itself must not be started under mpiexec."""
    from pdem.app.errors import UsageError

    if _mpi_world_size() > 1:
        raise UsageError("run `pdem study` without mpiexec; --ranks N runs each case on N ranks")
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        raise UsageError(f"--duration = {args.duration}: must be a positive number")
    if args.ranks < 1:
        raise UsageError(f"--ranks = {args.ranks}: must be >= 1")
    cases = paper_cases()
    if args.cases:
        wanted = [c.strip() for c in args.cases.split(",") if c.strip()]
        known = {c.key for c in cases}
        bad = [w for w in wanted if w not in known]
        if bad or not wanted:
            raise UsageError(f"--cases {args.cases!r}: unknown case(s) {', '.join(bad) or '(none)'}; "
                             f"choose from {', '.join(c.key for c in cases)}")
        cases = [c for c in cases if c.key in wanted]
    if args.ranks > 1 and not _mpiexec().exists():
        raise UsageError(f"--ranks {args.ranks}: no mpiexec next to {sys.executable}")
    out_dir = args.out if args.out is not None else Path("pdem-out") / "study-paper"
    result = run_study(out_dir, duration=args.duration, ranks=args.ranks, cases=cases, log=out)
    return EXIT_OK if result["ok"] else EXIT_ERROR


def _mpi_world_size() -> int:
    for var in ("PMI_SIZE", "OMPI_COMM_WORLD_SIZE", "PMIX_SIZE", "MPI_LOCALNRANKS"):
        v = os.environ.get(var)
        if v and v.isdigit():
            return int(v)
    return 1


def _mpiexec() -> Path:
    return Path(sys.executable).parent / "mpiexec"


# ------------------------------------------------------------------------------------------
# running one case
# ------------------------------------------------------------------------------------------

_RE_DONE = re.compile(r"^done: (\d+) steps in ([0-9.eE+-]+) s", re.M)
_RE_DT = re.compile(r"dt = ([0-9.eE+-]+) s \((?:auto|given)\) = ([0-9.eE+-]+) t_Rayleigh "
                    r"\(([0-9.eE+-]+) s\)")
_RE_TIME = re.compile(r"t = ([0-9.eE+-]+) s")


def case_command(case: StudyCase, run_dir: Path, duration: Optional[float], ranks: int) -> list:
    cmd = [sys.executable, "-m", "pdem", "run", case.scene, "--out", str(run_dir)]
    if duration is not None:
        cmd += ["--duration", repr(float(duration))]
    if case.dt is not None:
        # the paper's own step: the start-up impact check would refuse it (that refusal is
        # itself printed in run.log); --force lets the run show what the step does
        cmd += ["--dt", repr(float(case.dt)), "--force"]
    if ranks > 1:
        cmd = [str(_mpiexec()), "-n", str(ranks)] + cmd
    return cmd


def run_case(case: StudyCase, out_dir: Path, duration: Optional[float], ranks: int, log=print) -> dict:
    """Run one case as a subprocess; its combined output goes to ``<case>/run.log`` (and its
    progress lines to ``log``). Returns the summary of :func:`summarize_case`."""
    run_dir = out_dir / case.key
    run_dir.mkdir(parents=True, exist_ok=True)
    cmd = case_command(case, run_dir, duration, ranks)
    log(f"[{case.key}] {' '.join(cmd)}")
    t0 = time.perf_counter()
    lines = []
    with open(run_dir / "run.log", "w", encoding="utf-8") as fh:
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                bufsize=1)
        for line in proc.stdout:
            fh.write(line)
            fh.flush()
            lines.append(line)
            text = line.rstrip()
            if text.startswith(("step", "done:", "unstable:", "error:")) or "warning" in text:
                log(f"[{case.key}] {text}")
        rc = proc.wait()
    elapsed = time.perf_counter() - t0
    return summarize_case(case, run_dir, "".join(lines), rc, elapsed, duration)


def summarize_case(case: StudyCase, run_dir: Path, log_text: str, rc: int, elapsed: float,
                   duration: Optional[float]) -> dict:
    """The numbers of one finished (or stopped) run, from its output folder and its log."""
    from pdem.io import read_diagnostics
    from pdem.scene import load_scene

    run_dir = Path(run_dir)
    res = {"key": case.key, "label": case.label, "scene": case.scene, "paper": case.paper,
           "note": case.note, "dt_override": case.dt, "exit_code": rc,
           "process_seconds": elapsed, "run_dir": str(run_dir)}
    try:
        scene = load_scene(case.scene)
        res["stiffness_reduction"] = scene.contact.stiffness_reduction
        res["dt"] = case.dt if case.dt is not None else scene.simulation.dt
        res["requested_duration"] = duration if duration is not None else scene.simulation.duration
        res["scene_duration"] = scene.simulation.duration
        res["particles_initial"] = sum(b.count if b.positions is None else len(b.positions)
                                       for b in scene.particles)
    except Exception as exc:  # noqa: BLE001 - the log below says what went wrong
        scene = None
        res["scene_error"] = str(exc)
    m = _RE_DT.search(log_text)
    if m:
        res["dt"] = float(m.group(1))
        res["dt_over_rayleigh"] = float(m.group(2))
        res["rayleigh_time"] = float(m.group(3))
    unstable = [ln for ln in log_text.splitlines() if ln.startswith("unstable:")]
    errors = [ln for ln in log_text.splitlines() if ln.startswith("error:") or "error:" in ln[:40]]
    if rc == 0:
        res["status"], res["reason"] = "completed", ""
    elif rc == 3 and unstable:
        res["status"], res["reason"] = "unstable", unstable[-1][len("unstable:"):].strip()
        t = _RE_TIME.search(res["reason"])
        res["stopped_at"] = float(t.group(1)) if t else None
    else:
        res["status"] = "failed"
        tail = [ln for ln in log_text.splitlines() if ln.strip()][-3:]
        res["reason"] = (errors[-1] if errors else " / ".join(tail)) or f"exit status {rc}"
    done = _RE_DONE.search(log_text)
    diag_path = run_dir / "diagnostics.csv"
    diag = read_diagnostics(diag_path) if diag_path.exists() else {}
    if diag and len(diag.get("time", [])):
        t, kmax = diag["time"], diag["max_kinetic_energy"]
        res["simulated_time"] = float(t[-1])
        res["steps"] = int(diag["step"][-1])
        res["wall_seconds"] = float(diag["wall_seconds"][-1])
        i = int(np.nanargmax(kmax)) if np.any(np.isfinite(kmax)) else 0
        res["max_ke_peak"] = float(kmax[i])
        res["max_ke_peak_time"] = float(t[i])
        res["max_ke_final"] = float(kmax[-1])
        res["total_ke_final"] = float(diag["total_kinetic_energy"][-1])
        res["max_overlap_ratio_final"] = float(diag["max_overlap_ratio"][-1])
        res["removed"] = int(diag["removed"][-1])
        npart = float(diag["particles"][-1])
        # contacts per particle: each pair contact touches two particles, a wall contact one
        res["coordination_final"] = ((2.0 * diag["contacts"][-1] + diag["wall_contacts"][-1]) / npart
                                     if npart > 0 else 0.0)
        res["max_ke_at"] = {}
        for ts in SNAPSHOT_TIMES:
            if ts <= t[-1] + 1e-9:
                j = int(np.argmin(np.abs(t - ts)))
                res["max_ke_at"][f"{ts:g}"] = {"time": float(t[j]), "max_ke": float(kmax[j])}
    if done and "wall_seconds" not in res:
        res["steps"] = int(done.group(1))
        res["wall_seconds"] = float(done.group(2))
    if res.get("wall_seconds") and res.get("steps"):
        res["steps_per_second"] = res["steps"] / res["wall_seconds"]
        if res.get("dt") and res.get("scene_duration"):
            full_steps = res["scene_duration"] / res["dt"]
            res["estimated_full_seconds"] = full_steps / res["steps_per_second"]
    if res.get("simulated_time"):
        res["wall_per_simulated_second"] = res.get("wall_seconds", math.nan) / res["simulated_time"]
    res["frames"] = frame_index(run_dir / "particles.h5")
    res["final_state"] = fs = final_state_summary(run_dir / "particles.h5", res["frames"])
    if "p95_speed" in fs:
        # at rest AND supported: free fall is slow at first, so speed alone does not tell
        fs["coordination"] = res.get("coordination_final")
        fs["settled"] = bool(fs["p95_speed"] < SETTLED_SPEED
                             and (res.get("coordination_final") or 0.0) >= SETTLED_COORDINATION)
    res["angle_of_repose"] = measure_piles(run_dir, scene, res["frames"])
    return res


# ------------------------------------------------------------------------------------------
# pictures
# ------------------------------------------------------------------------------------------

def _figure(w, h):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    fig = Figure(figsize=(w, h), layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _draw_walls(ax, scene, long_axis, up_axis, zlim):
    for w in scene.walls:
        if w.kind == "plane":
            n = np.asarray(w.normal, float)
            if abs(abs(n[long_axis]) - 1) < 1e-9:
                ax.plot([w.point[long_axis]] * 2, zlim, color="0.3", lw=2)
            elif abs(abs(n[up_axis]) - 1) < 1e-9:
                ax.axhline(w.point[up_axis], color="0.3", lw=2)
        elif w.kind == "rectangle":
            c, e1, e2 = (np.asarray(v, float) for v in (w.corner, w.edge1, w.edge2))
            pts = np.array([c, c + e1, c + e1 + e2, c + e2, c])
            ax.plot(pts[:, long_axis], pts[:, up_axis], color="0.3", lw=3)


def render_snapshot(path: Path, panels: list, scene, title: str, vmax: Optional[float] = None) -> Path:
    """Side view: one panel per case, spheres drawn to scale (radius in data units), coloured by
    speed; front-most spheres (smallest coordinate across the thickness) drawn last.

    ``panels``: ``[(label, frame dict or None, message, measurement or None)]``; a panel without a
    frame shows ``message``; a measurement overlays the surface points and the fitted flanks."""
    from matplotlib.collections import EllipseCollection
    from matplotlib.colors import Normalize

    geo = pile_geometry(scene)
    la, ua = geo["long_axis"], geo["up_axis"]
    depth = [k for k in range(3) if k not in (la, ua)][0]
    lo, hi = np.asarray(scene.domain.lo, float), np.asarray(scene.domain.hi, float)
    tops = [float(np.max(f["position"][:, ua] + f["radius"])) for _, f, _, _ in panels
            if f is not None and len(f["position"])]
    zmax = min(hi[ua], max(tops) + 0.02) if tops else hi[ua]
    zlim = (lo[ua], zmax)
    xlim = (lo[la], hi[la])
    aspect = (zlim[1] - zlim[0]) / (xlim[1] - xlim[0])
    n = len(panels)
    # tall scenes (feed still in the air) side by side, flat ones (a settled pile) stacked
    if aspect > 0.8:
        pw = min(4.5, 13.0 / n)
        fig = _figure(pw * n, pw * aspect + 1.6)
        axes = fig.subplots(1, n, squeeze=False)[0, :]
    else:
        pw = 9.0
        fig = _figure(pw, (pw * aspect + 0.6) * n + 1.4)
        axes = fig.subplots(n, 1, squeeze=False)[:, 0]
    speeds = [particle_speeds(f) for _, f, _, _ in panels if f is not None]
    if vmax is None:
        allv = np.concatenate(speeds) if speeds else np.zeros(1)
        vmax = max(float(np.percentile(allv, 99)) if allv.size else 0.0, 1e-3)
    norm = Normalize(0.0, vmax)
    coll = None
    for ax, (label, fr, msg, meas) in zip(axes, panels):
        ax.set_xlim(*xlim)
        ax.set_ylim(*zlim)
        ax.set_aspect("equal")
        _draw_walls(ax, scene, la, ua, zlim)
        if fr is None or not len(fr["position"]):
            ax.text(0.5, 0.5, msg or "no frame", transform=ax.transAxes, ha="center", va="center")
            ax.set_title(label, fontsize=9)
            continue
        p, r, s = fr["position"], fr["radius"], particle_speeds(fr)
        order = np.argsort(-p[:, depth], kind="stable")
        coll = EllipseCollection(2 * r[order], 2 * r[order], np.zeros(len(order)), units="xy",
                                 offsets=np.stack([p[order, la], p[order, ua]], 1),
                                 offset_transform=ax.transData, cmap="viridis", norm=norm,
                                 edgecolors="k", linewidths=0.15)
        coll.set_array(s[order] if len(s) else np.zeros(len(order)))
        ax.add_collection(coll)
        if meas is not None:
            ax.plot(meas.surface[:, 0], meas.surface[:, 1], ".", color="tab:red", ms=3)
            for f in (meas.left, meas.right):
                if f is None:
                    continue
                xs = np.array([f.points[:, 0].min(), f.points[:, 0].max()])
                ax.plot(xs, f.intercept + f.slope * xs, "-", color="tab:red", lw=1.5)
                ax.text(xs.mean(), f.intercept + f.slope * xs.mean() + 0.01,
                        f"{f.angle_deg:.1f}°", color="tab:red", fontsize=8, ha="center")
        ax.set_title(f"{label}\nt = {fr['time']:.3f} s, {len(p)} particles" + (f" ({msg})" if msg else ""),
                     fontsize=9)
        ax.set_ylabel("z [m]" if ua == 2 else f"axis {ua} [m]")
        ax.set_xlabel("x [m]" if la == 0 else f"axis {la} [m]")
    fig.suptitle(title, fontsize=10)
    if coll is not None:
        cb = fig.colorbar(coll, ax=list(axes), orientation="horizontal", shrink=0.5, aspect=40)
        cb.set_label("speed [m/s]")
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=130)
    return path


# ------------------------------------------------------------------------------------------
# the study
# ------------------------------------------------------------------------------------------

def run_study(out_dir: Path, duration: Optional[float] = None, ranks: int = 1, cases=None,
              log=print) -> dict:
    """Run ``cases`` (default :func:`paper_cases`) and write the report folder ``out_dir``.

    Returns the study record (also written to ``study.json``); ``ok`` is False when a case
    failed for a reason other than numerical instability or the report could not be written."""
    from pdem.io import plot_kinetic_energy
    from pdem.scene import load_scene

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    cases = list(cases) if cases is not None else paper_cases()
    t_start = time.perf_counter()
    results = [run_case(c, out_dir, duration, ranks, log=log) for c in cases]
    by_key = {r["key"]: r for r in results}
    files = {}
    runs = [(_legend(r), Path(r["run_dir"]) / "diagnostics.csv") for r in results
            if (Path(r["run_dir"]) / "diagnostics.csv").exists()]
    if runs:
        try:
            plot_kinetic_energy(runs, out_dir / "max_kinetic_energy.png", max_col="max_kinetic_energy",
                                total_col="total_kinetic_energy",
                                title="Maximum particle kinetic energy (the paper's Figure 2)")
            files["chart"] = "max_kinetic_energy.png"
        except Exception as exc:  # noqa: BLE001 - reported, not fatal
            files["chart_error"] = str(exc)
    scene = None
    for c in cases:
        try:
            scene = load_scene(c.scene)
            break
        except Exception:  # noqa: BLE001
            continue
    snapshots = []
    if scene is not None:
        end = max((r.get("simulated_time", 0.0) for r in results), default=0.0)
        targets = [t for t in SNAPSHOT_TIMES if t <= end + 0.5 * scene.output.interval]
        for t in targets:
            panels = []
            for r in results:
                fr_info = nearest_frame(r["frames"], t)
                if fr_info is None or (r.get("simulated_time", 0) < t - 0.5 * scene.output.interval):
                    msg = (f"stopped at t = {r.get('simulated_time', 0):.3f} s ({r['status']})"
                           if r["status"] != "completed" else "not simulated this far")
                    panels.append((_legend(r), None, msg, None))
                else:
                    panels.append((_legend(r), read_frame(Path(r["run_dir"]) / "particles.h5", fr_info[0]),
                                   "", None))
            name = f"snapshot_t{t:.2f}.png"
            render_snapshot(out_dir / name, panels, scene, f"Snapshot at t = {t:g} s (side view)")
            snapshots.append({"time": t, "file": name})
        panels = []
        for r in results:
            if not r["frames"]:
                panels.append((_legend(r), None, "no frames", None))
                continue
            fr = read_frame(Path(r["run_dir"]) / "particles.h5", r["frames"][-1][0])
            tag = r["status"] if r["status"] != "completed" else ""
            panels.append((_legend(r), fr, tag, _main_measurement(r)))
        render_snapshot(out_dir / "snapshot_final.png", panels, scene,
                        "Final state of every case (red: free surface and fitted flanks)")
        snapshots.append({"time": "final", "file": "snapshot_final.png"})
    files["snapshots"] = [s["file"] for s in snapshots]

    comparison = compare(by_key)
    record = {
        "study": "paper", "pdem_version": __version__,
        "date": _dt.datetime.now().isoformat(timespec="seconds"),
        "command": " ".join([Path(sys.executable).name, "-m", "pdem", "study", "paper"]
                            + ([f"--duration {duration:g}"] if duration is not None else [])
                            + [f"--ranks {ranks}", f"--out {out_dir}"]
                            + ([f"--cases {','.join(c.key for c in cases)}"]
                               if [c.key for c in cases] != [c.key for c in paper_cases()] else [])),
        "duration": duration, "ranks": ranks, "cpu_count": os.cpu_count(),
        "study_seconds": time.perf_counter() - t_start,
        "cases": [_jsonable(r) for r in results], "comparison": comparison, "files": files,
        "snapshots": snapshots,
        "first_landing_time": first_landing_time(scene) if scene is not None else None,
    }
    ok = all(r["status"] in ("completed", "unstable") for r in results)
    record["ok"] = ok
    (out_dir / "study.json").write_text(json.dumps(record, indent=2, default=_json_default) + "\n")
    _write_csv(out_dir / "study.csv", results)
    (out_dir / "report.md").write_text(write_report(record, results))
    log(f"wrote {out_dir / 'report.md'} ({'all cases ran' if ok else 'a case FAILED, see report'})")
    return record


def _legend(r: dict) -> str:
    dt = r.get("dt")
    red = r.get("stiffness_reduction")
    parts = [r["label"]]
    if red is not None:
        parts.append("E" if red == 1 else f"E/{red:g}")
    if dt:
        parts.append(f"dt {dt:.0e} s")
    return f"{parts[0]} ({', '.join(parts[1:])})" if len(parts) > 1 else parts[0]


def _main_measurement(r: dict):
    """The measurement of the compartment holding the most particles (the pile itself)."""
    comps = r.get("angle_of_repose", {}).get("compartments", {})
    best = None
    for e in comps.values():
        m = e.get("_measurement")
        if m is not None and (best is None or m.n_particles > best.n_particles):
            best = m
    return best


def compare(by_key: dict) -> dict:
    """Speed-up and angle differences of every case against "initial"."""
    ref = by_key.get("initial")
    out = {}
    for key, r in by_key.items():
        if key == "initial" or ref is None:
            continue
        c = {}
        a, b = ref.get("wall_per_simulated_second"), r.get("wall_per_simulated_second")
        if a and b and math.isfinite(a) and math.isfinite(b) and b > 0:
            c["speedup_wall_per_simulated_second"] = a / b
        a, b = ref.get("process_seconds"), r.get("process_seconds")
        same_span = abs(ref.get("simulated_time", -1) - r.get("simulated_time", -2)) < 1e-9
        if a and b and same_span:
            c["speedup_process"] = a / b
        a, b = ref.get("steps"), r.get("steps")
        if a and b and same_span:
            c["step_ratio"] = a / b
        angles = {}
        rc = ref.get("angle_of_repose", {}).get("compartments", {})
        for ck, e in r.get("angle_of_repose", {}).get("compartments", {}).items():
            e0 = rc.get(ck, {})
            d = {}
            for side in ("left_angle_deg", "right_angle_deg", "mean_angle_deg"):
                if e.get(side) is not None and e0.get(side) is not None:
                    d[side.replace("_angle_deg", "")] = e[side] - e0[side]
            if d:
                angles[ck] = d
        c["angle_difference_deg"] = angles
        kr, kc = ref.get("max_ke_at", {}), r.get("max_ke_at", {})
        c["max_ke_ratio_at"] = {t: kc[t]["max_ke"] / kr[t]["max_ke"] for t in kc
                                if t in kr and kr[t]["max_ke"] > 0}
        if ref.get("max_ke_final") and r.get("max_ke_final") is not None and same_span:
            c["max_ke_final_ratio"] = r["max_ke_final"] / ref["max_ke_final"]
        out[key] = c
    return out


def _json_default(o):
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, tuple):
        return list(o)
    return str(o)


def _jsonable(r: dict) -> dict:
    r = dict(r)
    aor = r.get("angle_of_repose")
    if isinstance(aor, dict) and "compartments" in aor:
        aor = dict(aor)
        aor["compartments"] = {k: {kk: vv for kk, vv in v.items() if not kk.startswith("_")}
                               for k, v in aor["compartments"].items()}
        r["angle_of_repose"] = aor
    r["frames"] = [{"group": g, "time": t, "n": n} for g, t, n in r.get("frames", [])]
    return r


CSV_COLUMNS = ["key", "scene", "stiffness_reduction", "dt", "dt_over_rayleigh", "status",
               "stopped_at", "simulated_time", "steps", "wall_seconds", "process_seconds",
               "steps_per_second", "wall_per_simulated_second", "estimated_full_seconds",
               "max_ke_peak", "max_ke_peak_time", "max_ke_final", "total_ke_final", "removed",
               "settled", "p95_speed", "angle_left_compartment_mean_deg",
               "angle_left_compartment_left_deg", "angle_left_compartment_right_deg",
               "angle_right_compartment_mean_deg"]


def _write_csv(path: Path, results: list) -> None:
    with open(path, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(CSV_COLUMNS)
        for r in results:
            comps = r.get("angle_of_repose", {}).get("compartments", {})
            first = next(iter(comps.values()), {}) if comps else {}
            second = list(comps.values())[1] if len(comps) > 1 else {}
            fs = r.get("final_state", {})
            row = dict(r, settled=fs.get("settled"), p95_speed=fs.get("p95_speed"),
                       angle_left_compartment_mean_deg=first.get("mean_angle_deg"),
                       angle_left_compartment_left_deg=first.get("left_angle_deg"),
                       angle_left_compartment_right_deg=first.get("right_angle_deg"),
                       angle_right_compartment_mean_deg=second.get("mean_angle_deg"))
            w.writerow(["" if row.get(c) is None else row.get(c) for c in CSV_COLUMNS])


# ------------------------------------------------------------------------------------------
# report.md
# ------------------------------------------------------------------------------------------

def _f(x, fmt=".3g", none="-"):
    if x is None:
        return none
    try:
        if isinstance(x, float) and not math.isfinite(x):
            return none
        return format(x, fmt)
    except (TypeError, ValueError):
        return str(x)


def _hms(seconds):
    if seconds is None or not math.isfinite(seconds):
        return "-"
    if seconds < 120:
        return f"{seconds:.1f} s"
    if seconds < 7200:
        return f"{seconds / 60:.1f} min"
    return f"{seconds / 3600:.2f} h"


def write_report(record: dict, results: list) -> str:
    by_key = {r["key"]: r for r in results}
    comp = record["comparison"]
    L = []
    L.append("# pdem study: the paper's sandpile, initial vs reduction 1\n")
    L.append(f"pdem {record['pdem_version']}, {record['date']}; `{record['command']}`; "
             f"{record['ranks']} rank(s) per case on a machine with {record['cpu_count']} CPU(s); "
             f"the whole study took {_hms(record['study_seconds'])}.\n")
    dur = record["duration"]
    scene_dur = next((r.get("scene_duration") for r in results if r.get("scene_duration")), None)
    if dur is not None and scene_dur and dur < scene_dur:
        landing = record.get("first_landing_time")
        when = (f"the first spheres poured from the inlet land at about t = {landing:.2f} s"
                if landing is not None else "the first spheres land some time after the start")
        L.append(f"**Short look**: {dur:g} s of simulated time per case instead of the paper's "
                 f"{scene_dur:g} s. The pile builds up while the inlet pours: {when}, so a run "
                 "shorter than that shows free fall only (identical in all cases, no contacts, no "
                 "pile), and a run that stops while the pour goes on measures a growing heap, not "
                 "the settled pile's angle of repose.\n")

    L.append("## Setup\n")
    L.append("Reference: Gemeli, Casarin & Trentin (2023): 4000 alumina spheres (6 mm) settle in a "
             "glass box with a baffle (the sandpile of Zhou et al. 1999). Each case is a "
             "`pdem run` subprocess; its folder holds diagnostics.csv, particles.h5/.xmf and run.log.\n")
    L.append("| case | paper's configuration | scene | E, G divided by | dt [s] | dt / t_Rayleigh | note |")
    L.append("|---|---|---|---|---|---|---|")
    for r in results:
        L.append(f"| {r['key']} | {r['paper']} | {r['scene']} | {_f(r.get('stiffness_reduction'), 'g')} | "
                 f"{_f(r.get('dt'), '.0e')} | {_f(r.get('dt_over_rayleigh'), '.2f')} | {r['note']} |")
    L.append("")

    L.append("## Stability\n")
    L.append("| case | status | simulated [s] | steps | max overlap / radius at the end | removed particles |")
    L.append("|---|---|---|---|---|---|")
    for r in results:
        st = r["status"] + (f" at t = {_f(r.get('stopped_at'), '.4g')} s" if r["status"] == "unstable" else "")
        L.append(f"| {r['key']} | {st} | {_f(r.get('simulated_time'), '.4g')} | {_f(r.get('steps'), 'd')} | "
                 f"{_f(r.get('max_overlap_ratio_final'), '.3g')} | {_f(r.get('removed'), 'd')} |")
    L.append("")
    pd = by_key.get("reduction1-paper-dt")
    if pd is not None:
        if pd["status"] == "unstable":
            L.append(f"**Finding: \"reduction 1\" at the paper's dt ({_f(pd.get('dt'), '.0e')} s = "
                     f"{_f(pd.get('dt_over_rayleigh'), '.2f')} t_Rayleigh) is unstable.** pdem's "
                     f"stability monitor stopped it at t = {_f(pd.get('stopped_at'), '.4g')} s: "
                     f"{pd['reason']}\n")
        elif pd["status"] == "completed":
            end = pd.get("simulated_time") or 0.0
            L.append(f"\"reduction 1\" at the paper's dt ({_f(pd.get('dt'), '.0e')} s) ran to t = "
                     f"{end:.4g} s without being stopped."
                     + (" That is too short to judge: the particles are still in free fall, "
                        "there have been no contacts yet. pdem's scene notes (pdem/scenes/"
                        "sandpile.toml) record that at this dt head-on impacts gain energy and "
                        "that the stability monitor stops the run at about t = 0.14 s, just after "
                        "the first spheres land; run with `--duration 0.2` or more to see it."
                        if end < 0.14 else
                        " At this dt the paper's choice held up over the simulated span.") + "\n")
        else:
            L.append(f"\"reduction 1\" at the paper's dt did not run: {pd['reason']}\n")
    for r in results:
        if r["status"] == "failed":
            L.append(f"**{r['key']} FAILED** (exit status {r['exit_code']}): {r['reason']} "
                     f"(see {r['key']}/run.log)\n")
        elif r["status"] == "unstable" and r["key"] != "reduction1-paper-dt":
            L.append(f"**{r['key']} was stopped as unstable** at t = {_f(r.get('stopped_at'), '.4g')} s: "
                     f"{r['reason']}\n")

    L.append("## Cost: wall time and speed-up\n")
    L.append("Wall time of the time loop (from the run's own clock; the process time adds start-up, "
             "Numba cache loading and particle placement). The estimate for the scene's full "
             "duration extrapolates this run's step rate; the early free fall (no contacts) is "
             "faster than the settled pile, so the estimate is a lower bound.\n")
    L.append("| case | steps | loop wall time | process time | steps/s | wall s per simulated s | "
             f"estimated for {_f(scene_dur, 'g')} s |")
    L.append("|---|---|---|---|---|---|---|")
    for r in results:
        L.append(f"| {r['key']} | {_f(r.get('steps'), 'd')} | {_hms(r.get('wall_seconds'))} | "
                 f"{_hms(r.get('process_seconds'))} | {_f(r.get('steps_per_second'), ',.0f')} | "
                 f"{_f(r.get('wall_per_simulated_second'), '.3g')} | "
                 f"{_hms(r.get('estimated_full_seconds'))} |")
    L.append("")
    for key, c in comp.items():
        s = c.get("speedup_wall_per_simulated_second")
        if s is not None:
            L.append(f"- Speed-up of {key} over initial (wall time per simulated second): "
                     f"**{s:.2f}x**" + (f" ({c['step_ratio']:.1f}x fewer steps)" if c.get("step_ratio") else "")
                     + (f"; whole process: {c['speedup_process']:.2f}x" if c.get("speedup_process") else "")
                     + ".")
    if "initial" not in by_key:
        L.append("- (no \"initial\" case in this study: no speed-up)")
    L.append("")

    L.append("## Maximum kinetic energy (the paper's Figure 2)\n")
    if record["files"].get("chart"):
        L.append(f"![max kinetic energy]({record['files']['chart']})\n")
    else:
        L.append(f"(chart not written: {record['files'].get('chart_error', 'no diagnostics')})\n")
    times = [f"{t:g}" for t in SNAPSHOT_TIMES]
    L.append("| case | peak max KE [J] | at t [s] | final max KE [J] | final total KE [J] | "
             + " | ".join(f"max KE at {t} s [J]" for t in times) + " |")
    L.append("|---|---|---|---|---|" + "---|" * len(times))
    for r in results:
        at = r.get("max_ke_at", {})
        L.append(f"| {r['key']} | {_f(r.get('max_ke_peak'))} | {_f(r.get('max_ke_peak_time'), '.4g')} | "
                 f"{_f(r.get('max_ke_final'))} | {_f(r.get('total_ke_final'))} | "
                 + " | ".join(_f(at[t]["max_ke"]) if t in at else "-" for t in times) + " |")
    L.append("")
    for key, c in comp.items():
        if c.get("max_ke_ratio_at") or c.get("max_ke_final_ratio"):
            parts = [f"{v:.3g} at {t} s" for t, v in c.get("max_ke_ratio_at", {}).items()]
            if c.get("max_ke_final_ratio") is not None:
                parts.append(f"{c['max_ke_final_ratio']:.3g} at the end")
            L.append(f"- max KE of {key} / initial: " + ", ".join(parts) + ".")
    L.append("")

    L.append("## Snapshots\n")
    L.append("Side views (x-z), every sphere drawn to scale, coloured by speed; the frame nearest "
             "to each time is used (frames every output.interval of the scene). Grey: the walls "
             "and the baffle. The paper shows 0.5, 1.0 and 5.0 s; those beyond the simulated "
             "duration are left out.\n")
    for s in record["snapshots"]:
        label = f"t = {s['time']:g} s" if s["time"] != "final" else "final state"
        L.append(f"### {label}\n\n![{label}]({s['file']})\n")

    L.append("## Angle of repose\n")
    L.append("Measured on the last frame of every case with `pdem.analysis.pile.angle_of_repose` in each "
             "compartment of the box (split by the baffle): free surface = highest particle top in "
             "columns of 2 particle diameters along x; peak = highest 3-column mean; each flank "
             "fitted by least squares between 15 % and 85 % of its toe-to-peak height (crest and toe "
             "excluded). A flank missing (-) means the pile leans on a wall or the baffle on that "
             "side. +- is the standard error of the fitted slope. \"settled\": 95 % of the particles "
             f"slower than {SETTLED_SPEED} m/s and at least {SETTLED_COORDINATION:g} contacts per "
             "particle (walls included); an unsettled state gives the shape of a moving heap (or of "
             "spheres still in flight from the inlet), not an angle of repose.\n")
    L.append("| case | t [s] | settled (95th pct speed, contacts) | compartment | left flank [deg] | right flank [deg] | "
             "mean [deg] | peak x, height [m] | note |")
    L.append("|---|---|---|---|---|---|---|---|---|")
    for r in results:
        aor = r.get("angle_of_repose", {})
        fs = r.get("final_state", {})
        settled = (("yes" if fs.get("settled") else "**no**")
                   + f" ({_f(fs.get('p95_speed'), '.2g')} m/s, {_f(fs.get('coordination'), '.2g')} contacts/particle)"
                   if fs else "-")
        if "compartments" not in aor:
            L.append(f"| {r['key']} | - | {settled} | - | - | - | - | - | {aor.get('error', '')} |")
            continue
        for ck, e in aor["compartments"].items():
            if "error" in e:
                L.append(f"| {r['key']} | {_f(aor['time'], '.4g')} | {settled} | {e['name']} | - | - | - | - | "
                         f"not measurable: {e['error']} |")
                continue

            def ang(side):
                a = e.get(f"{side}_angle_deg")
                sd = e.get(f"{side}_stderr_deg")
                return "-" if a is None else f"{a:.1f}" + (f" +- {sd:.1f}" if sd is not None and math.isfinite(sd) else "")
            L.append(f"| {r['key']} | {_f(aor['time'], '.4g')} | {settled} | {e['name']} | {ang('left')} | "
                     f"{ang('right')} | {_f(e.get('mean_angle_deg'), '.1f')} | "
                     f"{_f(e.get('peak_position'), '.3f')}, {_f(e.get('peak_height'), '.3f')} | "
                     f"{'; '.join(e.get('notes', []))} |")
    L.append("")
    for key, c in comp.items():
        for ck, d in c.get("angle_difference_deg", {}).items():
            parts = [f"{side} {v:+.1f} deg" for side, v in d.items()]
            L.append(f"- angle of repose, {key} minus initial, compartment {ck}: " + ", ".join(parts) + ".")
    L.append("")

    L.append("## What the paper did not have\n")
    bullets = []
    for key, c in comp.items():
        if c.get("speedup_wall_per_simulated_second"):
            bullets.append(f"Speed-up of {key}: {c['speedup_wall_per_simulated_second']:.2f}x wall time "
                           "per simulated second against initial (the paper gives none).")
        for ck, d in c.get("angle_difference_deg", {}).items():
            if "mean" in d:
                bullets.append(f"Angle of repose difference {key} - initial ({ck} compartment): "
                               f"{d['mean']:+.1f} deg.")
    if pd is not None:
        bullets.append("Stability of the paper's own dt for reduction 1: "
                       + (f"unstable, stopped at t = {_f(pd.get('stopped_at'), '.4g')} s."
                          if pd["status"] == "unstable" else
                          f"{pd['status']} over {_f(pd.get('simulated_time'), '.4g')} s."))
    bullets.append("Max kinetic energy curves of all cases as numbers (study.csv, study.json) and "
                   "on one chart.")
    init = by_key.get("initial")
    if init and init.get("estimated_full_seconds"):
        bullets.append(f"Cost of the initial case for the full {_f(scene_dur, 'g')} s on "
                       f"{record['ranks']} rank(s): about {_hms(init['estimated_full_seconds'])} "
                       "(extrapolated).")
    L.extend(f"- {b}" for b in bullets)
    L.append("")
    L.append("## Files\n")
    L.append("- `study.json`: every number above; `study.csv`: one row per case")
    L.append(f"- `{record['files'].get('chart', 'max_kinetic_energy.png')}`; "
             + ", ".join(f"`{s['file']}`" for s in record["snapshots"]))
    L.append("- `<case>/`: diagnostics.csv, particles.h5 + particles.xmf (ParaView), run.log, "
             "pile-<compartment>.json (surface points, fits, residuals)")
    L.append("")
    return "\n".join(L)
