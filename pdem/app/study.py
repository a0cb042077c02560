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
                                     unstable in this scene, see
                                     pdem/scene/embedded/sandpile.toml)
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
from pdem.analysis.piles import final_state_summary, first_landing_time, frame_index, measure_piles
from pdem.app.errors import EXIT_ERROR, EXIT_OK, UsageError, positive
from pdem.app.launch import mpiexec_path
from pdem.app.study_report import (SETTLED_COORDINATION, SETTLED_SPEED, SNAPSHOT_TIMES, write_chart,
                                   write_csv, write_report, write_snapshots)

__all__ = ["StudyCase", "paper_cases", "run_study", "add_arguments", "main"]

PAPER_REDUCED_DT = 1e-5              # s: the paper's time step for "reduction 1"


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
    from decomposition import launcher_size

    if (launcher_size() or 1) > 1:
        raise UsageError("run `pdem study` without mpiexec; --ranks N runs each case on N ranks")
    positive("duration", args.duration)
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
    if args.ranks > 1 and mpiexec_path(on_path=False) is None:
        raise UsageError(f"--ranks {args.ranks}: no mpiexec next to {sys.executable}")
    out_dir = args.out if args.out is not None else Path("pdem-out") / "study-paper"
    result = run_study(out_dir, duration=args.duration, ranks=args.ranks, cases=cases, log=out)
    return EXIT_OK if result["ok"] else EXIT_ERROR


# ------------------------------------------------------------------------------------------
# running one case
# ------------------------------------------------------------------------------------------

# The run's log is the only record of its time step against t_Rayleigh and of why it stopped;
# everything else comes from its diagnostics.csv and particles.h5.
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
        launcher = mpiexec_path(on_path=False)
        if launcher is None:
            raise FileNotFoundError(f"no mpiexec next to {sys.executable}")
        cmd = [launcher, "-n", str(ranks)] + cmd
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
# the study
# ------------------------------------------------------------------------------------------

def run_study(out_dir: Path, duration: Optional[float] = None, ranks: int = 1, cases=None,
              log=print) -> dict:
    """Run ``cases`` (default :func:`paper_cases`) and write the report folder ``out_dir``.

    Returns the study record (also written to ``study.json``); ``ok`` is False when a case
    failed for a reason other than numerical instability or the report could not be written."""
    from pdem.scene import load_scene

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    cases = list(cases) if cases is not None else paper_cases()
    t_start = time.perf_counter()
    results = [run_case(c, out_dir, duration, ranks, log=log) for c in cases]
    by_key = {r["key"]: r for r in results}
    files = write_chart(out_dir, results)
    scene = None  # the box and walls the snapshots draw: every case's scene has the same
    for c in cases:
        try:
            scene = load_scene(c.scene)
            break
        except Exception:  # noqa: BLE001 - its case's summary already says why (scene_error)
            continue
    snapshots = write_snapshots(out_dir, results, scene) if scene is not None else []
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
    write_csv(out_dir / "study.csv", results)
    (out_dir / "report.md").write_text(write_report(record, results))
    log(f"wrote {out_dir / 'report.md'} ({'all cases ran' if ok else 'a case FAILED, see report'})")
    return record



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
