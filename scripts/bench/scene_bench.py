"""``--scene NAME_OR_FILE [--vs liggghts]``: a whole scene, pouring included, timed phase by
phase in pdem and in LIGGGHTS (on the input ``bench.scene_input`` writes from the scene).

Phases (step ranges on the diagnostics grid, the same for both codes):

* **pouring**: from step 0 to the end of the last insertion batch plus the fall time of a
  sphere from the top of the inlet to the floor (``scene_input.pour_end_time``), rounded up
  to a diagnostics row;
* **settling**: from there to the first diagnostics row whose largest particle kinetic
  energy is below ``--rest-ke`` (J) in pdem's first launch (pdem's runs are bitwise equal on
  any rank count, so every pdem launch finds the same row; a launch that does not is flagged);
* **at rest**: from that row to the end.

A scene without inlets has no pouring phase; ``--duration`` shortens the run, and phases
past its end are cut. pdem runs what ``python -m pdem run`` runs (``run_simulation`` with the
scene's diagnostics rows, frames and final checkpoint), its ``Simulation.timers`` and wall
time read at each phase boundary from the driver's ``on_row`` hook; LIGGGHTS runs one
``run STEP upto`` per phase and is timed by its ``Loop time`` lines. Launches alternate pdem,
LIGGGHTS, pdem, ... (``--rounds`` pairs) per rank count (``--ranks``); the ratios are taken
per pair (the same minutes) and their median reported (``bench.scene_report``).
"""
from __future__ import annotations

import json
import math
import shutil
import subprocess
import sys
import time
from pathlib import Path

from bench.beds import CACHE
from bench.workers import launch_worker

SCENE_DIR = CACHE / "scene"
# "steps": the quiet steps that one rank runs in one compiled call (pdem.engine.stepping), whose
# integrate/pairs/walls/accumulate are not split (Simulation(fused_steps=False) splits them)
PDEM_TIMERS = ("integrate", "rebuild", "insertion", "ghosts", "pairs", "walls", "accumulate",
               "steps", "diagnostics", "output")
STEP_TIMERS = tuple(k for k in PDEM_TIMERS if k != "insertion")   # "insertion" is in "rebuild"


# ------------------------------------------------------------------------------ the phases
def run_steps(scene, dt: float, duration: float | None) -> int:
    """Steps of the run: the scene's duration, or ``duration`` [s] when given."""
    return int(round((duration if duration is not None else scene.simulation.duration) / dt))


def pour_end_step(scene, dt: float, steps: int) -> int | None:
    """Last step of the pouring phase: ``pour_end_time`` rounded up to a diagnostics row, at
    most ``steps``; None without inlets."""
    from pdem.model import Model
    from bench.scene_input import pour_end_time
    t = pour_end_time(Model.from_scene(scene), dt)
    if t is None:
        return None
    every = int(scene.output.diagnostics_every)
    return min(steps, int(math.ceil(t / dt / every - 1e-9)) * every)


def phases_from(steps: int, pour_end: int | None, rest: int | None) -> list[tuple[str, int, int]]:
    """(name, first step, last step) of the phases; empty phases are left out."""
    out = []
    start = 0
    if pour_end is not None:
        out.append(("pouring", 0, pour_end))
        start = pour_end
    if rest is not None and start < rest < steps:
        out += [("settling", start, rest), ("at rest", rest, steps)]
    elif start < steps:
        out.append(("settling", start, steps))
    return [p for p in out if p[2] > p[1]]


# ------------------------------------------------------------------------------ pdem worker
def scene_worker_args(scene_arg: str, sets, steps: int, pour_end: int | None, rest_ke: float,
                      out: Path) -> list[str]:
    """The options of a ``--worker scene`` launch."""
    return (["--worker", "scene", "--scene", scene_arg, "--steps", str(steps),
             "--pour-end", str(-1 if pour_end is None else pour_end), "--rest-ke", repr(rest_ke),
             "--out", str(out)] + [a for s in sets for a in ("--set", s)])


def worker_scene(args) -> int:
    """pdem on the scene as ``python -m pdem run`` runs it, with the timers, the CPU and wall
    time and the rebuild count read at each phase boundary (collective rows: every rank takes
    the same decisions). Rank 0 prints ``BENCH_JSON {...}``."""
    from decomposition import world_comm
    from pdem.engine.driver import run_simulation
    from pdem.engine.simulation import Simulation
    from pdem.scene import load_scene

    comm = world_comm()
    scene = load_scene(args.scene, overrides=args.set or ())
    t0 = time.perf_counter()
    sim = Simulation(scene, comm)          # the start-up time-step check included, as `pdem run`
    setup = time.perf_counter() - t0
    steps = args.steps
    pour_end = args.pour_end if args.pour_end >= 0 else None
    after = pour_end or 0
    marks, state = [], {"rest": None, "rows": 0}

    def mark(row):
        marks.append({"step": sim.step, "wall": time.perf_counter(), "cpu": time.process_time(),
                      "timers": dict(sim.timers), "rebuilds": sim.rebuilds, "row": row,
                      "row_particles": state["rows"]})

    def on_row(row):
        s = row["step"]
        if s > 0:
            state["rows"] += row["particles"]
        if s >= steps:
            return
        if s == pour_end:
            mark(row)
        elif (state["rest"] is None and s > after
              and row["max_kinetic_energy"] < args.rest_ke):
            state["rest"] = s
            mark(row)

    mark(None)
    summary = run_simulation(sim, steps, Path(args.out), log=lambda *a, **k: None,
                             on_row=on_row)
    mark(summary.last_diagnostics)
    per_rank = comm.gather(marks, root=0) if comm.size > 1 else [marks]
    if comm.rank != 0:
        return 0
    every = int(scene.output.diagnostics_every)
    phases = phases_from(steps, pour_end, state["rest"])
    out = []
    for k, (name, a, b) in enumerate(phases):
        ranks = [(m[k], m[k + 1]) for m in per_rank]
        timers = [{t: m1["timers"][t] - m0["timers"][t] for t in PDEM_TIMERS} for m0, m1 in ranks]
        walls = [m1["wall"] - m0["wall"] for m0, m1 in ranks]
        python = [w - sum(t[x] for x in STEP_TIMERS) for w, t in zip(walls, timers)]
        m0, m1 = ranks[0]
        out.append({"name": name, "start": a, "end": b, "wall_s": walls[0],
                    "cpu_s": sum(n1["cpu"] - n0["cpu"] for n0, n1 in ranks) / len(ranks),
                    "timers": {t: sum(x[t] for x in timers) / len(timers) for t in PDEM_TIMERS},
                    "python_s": sum(python) / len(python), "timers_per_rank": timers,
                    "rebuilds": m1["rebuilds"] - m0["rebuilds"], "row_end": m1["row"],
                    "particle_steps_rows": every * (m1["row_particles"] - m0["row_particles"])})
    print("BENCH_JSON " + json.dumps({
        "code": "pdem", "ranks": comm.size, "scene": scene.name, "steps": steps, "dt": sim.dt,
        "setup_s": setup, "pour_end": pour_end, "rest_step": state["rest"],
        "rest_ke": args.rest_ke, "phases": out, "wall_s": summary.wall_seconds,
        "particle_steps": summary.particle_steps,
        "particle_steps_per_s": summary.particle_steps_per_second,
        "rebuilds": sim.rebuilds, "final": summary.last_diagnostics}), flush=True)
    return 0


# ------------------------------------------------------------------------------ LIGGGHTS
def liggghts_scene_run(scene, phases, ranks: int, work: Path, timeout: float,
                       keep_frames: bool = False) -> dict:
    """One LIGGGHTS launch of ``scene`` in ``work`` with a ``run STEP upto`` per phase: per
    phase its Loop time, atoms, time breakdown, neighbour builds and the thermo row at its end."""
    from bench.other_codes import launch_other, parse_loop_times, parse_run_details, parse_thermo
    from bench.scene_input import liggghts_scene_input

    inp = liggghts_scene_input(scene, [b for _, _, b in phases])
    shutil.rmtree(work, ignore_errors=True)
    (work / "frames").mkdir(parents=True)
    (work / "in.liggghts").write_text(inp.text)
    for name, text in inp.files.items():
        (work / name).write_text(text)
    proc, log, total, cmd = launch_other("liggghts", work, ranks, "in.liggghts", timeout,
                                         screen="screen.txt")
    loops = parse_loop_times(log)
    if proc.returncode != 0 or len(loops) < len(phases):
        err = [s for s in log.splitlines() if "ERROR" in s][:3]
        raise RuntimeError(f"{' '.join(cmd)} in {work} failed (exit {proc.returncode}): "
                           f"{' | '.join(err) or proc.stderr[-500:]}")
    details = parse_run_details(log)
    thermo = parse_thermo(log, ("step", "atoms", "ke", "rke", "cns"))
    if not keep_frames:
        shutil.rmtree(work / "frames", ignore_errors=True)
    out = []
    for (name, a, b), lp, d in zip(phases, loops, details):
        th = thermo.get(b, {})
        out.append({"name": name, "start": a, "end": b, "wall_s": lp["wall_s"], "steps": lp["steps"],
                    "atoms": lp["atoms"], "breakdown": d["breakdown"],
                    "neighbour_builds": d["neighbour_builds"], "thermo_end": th})
    return {"code": "liggghts", "ranks": ranks, "phases": out, "launch_s": total,
            "wall_s": sum(p["wall_s"] for p in out), "dt": inp.dt, "skin": inp.skin,
            "notes": inp.notes, "workdir": str(work), "command": " ".join(cmd)}


# ------------------------------------------------------------------------------ the driver
def _logged(name: str, ranks: int, k: int, launch):
    """``launch()`` with its per-phase times printed; None (and the error printed) on failure."""
    try:
        r = launch()
    except (RuntimeError, subprocess.TimeoutExpired, OSError) as exc:
        print(f"ranks {ranks} round {k + 1}: {name} failed: {exc}", flush=True)
        return None
    print(f"ranks {ranks} round {k + 1}: {name} " + ", ".join(
        f"{p['name']} {p['wall_s']:.1f} s" for p in r["phases"])
        + f"; whole {sum(p['wall_s'] for p in r['phases']):.1f} s", flush=True)
    return r


def _drop_frames(folder: Path, keep: bool) -> None:
    """Delete a pdem launch's frames (read by nobody; tens of MB per launch) unless ``keep``."""
    if not keep:
        for f in ("particles.h5", "particles.xmf", "particles.pvd"):
            (folder / f).unlink(missing_ok=True)


def driver_scene(args) -> int:
    from pdem.scene import SceneError, load_scene
    from bench.other_codes import ensure_codes, package_version
    from bench.report import command_line, machine_info
    from bench.scene_input import UnsupportedScene, liggghts_scene_input
    from bench.scene_report import render_scene, update_scene_section, write_outputs

    codes = [c.strip() for c in (args.vs or "").split(",") if c.strip()]
    if codes not in ([], ["liggghts"], ["lammps"]):
        raise SystemExit(f"--scene --vs: liggghts or lammps (one of them), not {args.vs!r}")
    try:
        scene = load_scene(args.scene, overrides=args.set or ())
        if codes == ["lammps"]:
            from bench.scene_lammps import driver_scene_lammps
            return driver_scene_lammps(args, scene)    # refuses what it cannot express
        probe = liggghts_scene_input(scene, [1]) if codes else None
    except (SceneError, UnsupportedScene) as exc:
        print(f"--scene: {exc}", file=sys.stderr)
        return 2
    if codes:
        still = ensure_codes(codes, args.install, input if sys.stdin.isatty() else None)
        if still:
            raise SystemExit("--scene --vs liggghts: liggghts not found; install with "
                             "`apt-get install -y liggghts` or rerun with --install")
    from pdem.engine.generate import build_particles
    from pdem.model import Model
    dt = float(Model.from_scene(scene).time_step(build_particles(scene)).dt)
    steps = run_steps(scene, dt, args.duration)
    pour_end = pour_end_step(scene, dt, steps)
    out = Path(args.out) if args.out else SCENE_DIR / scene.name
    out.mkdir(parents=True, exist_ok=True)
    ranks_list = [int(r) for r in args.ranks.split(",")]
    cut = " (cut by --duration)" if pour_end == steps else ""
    print(f"scene {scene.name} ({scene.source}): {steps} steps of dt = {dt:g} s; pouring ends "
          f"at step {pour_end}{cut} (last batch + fall time), at rest from the first row after it "
          f"with max particle KE < {args.rest_ke:g} J (pdem's first launch)", flush=True)
    if probe is not None:
        print("LIGGGHTS input differs from pdem in: " + "; ".join(probe.notes), flush=True)
    # one short untimed launch first: the first run on a machine (or after a kernel change)
    # compiles or loads the Numba kernels inside its first steps, which no phase should hold
    t0 = time.perf_counter()
    warm = min(steps, 2 * int(scene.output.diagnostics_every))
    try:
        launch_worker(1, scene_worker_args(args.scene, args.set or (), warm, None, args.rest_ke,
                                           out / "pdem-warmup"), timeout=args.timeout)
        _drop_frames(out / "pdem-warmup", args.keep_frames)
        print(f"warm-up launch ({warm} steps, fills Numba's cache): "
              f"{time.perf_counter() - t0:.1f} s", flush=True)
    except (RuntimeError, subprocess.TimeoutExpired) as exc:
        print(f"warm-up launch failed: {exc}", flush=True)
    series, phases, rest = {}, None, None
    for ranks in ranks_list:
        for k in range(args.rounds):
            tag = f"r{ranks}-{k + 1}"
            wa = scene_worker_args(args.scene, args.set or (), steps, pour_end, args.rest_ke,
                                   out / f"pdem-{tag}")
            pd = _logged("pdem", ranks, k, lambda: launch_worker(ranks, wa, timeout=args.timeout))
            if pd is not None:
                _drop_frames(out / f"pdem-{tag}", args.keep_frames)
            if pd is not None and phases is None:
                rest = pd["rest_step"]
                phases = phases_from(steps, pour_end, rest)
                print("phases: " + ", ".join(f"{n} steps {a}-{b} (t = {a * dt:.4g}-{b * dt:.4g} s)"
                                             for n, a, b in phases), flush=True)
            elif pd is not None and pd["rest_step"] != rest:
                print(f"warning: this pdem launch came to rest at step {pd['rest_step']}, the "
                      f"first at {rest}: the phases differ", flush=True)
            other = None
            if codes:
                plan = phases or phases_from(steps, pour_end, None)
                other = _logged("liggghts", ranks, k, lambda: liggghts_scene_run(
                    scene, plan, ranks, out / f"liggghts-{tag}", args.timeout, args.keep_frames))
            series.setdefault(ranks, []).append({"pdem": pd, "liggghts": other})
    info = machine_info()
    versions = {"liggghts": package_version("liggghts")} if codes else {}
    command = command_line()
    text = render_scene(series, scene, dt, steps, phases or [], args, info, versions, command,
                        probe.notes if probe is not None else [])
    write_outputs(out, series, text, {"command": command, "machine": info,
                                      "versions": versions, "scene": scene.name, "dt": dt,
                                      "steps": steps, "phases": phases, "rest_ke": args.rest_ke})
    print()
    print(text)
    print(f"wrote {out / 'scene.md'}, {out / 'scene.csv'}, {out / 'scene.json'}")
    if args.update_benchmarks:
        update_scene_section(text)
        print("updated BENCHMARKS.md")
    return 0 if any(r["pdem"] for rs in series.values() for r in rs) else 1
