"""The worker processes (``python scripts/bench --worker settle|time|probe``) and their launch.

A worker runs on 1 rank as a plain process and on R > 1 ranks under the ``mpiexec`` next to the
Python executable (the ``mpich`` wheel's); rank 0 prints one line ``BENCH_JSON {...}`` on
stdout, the result the driver reads back.
"""
from __future__ import annotations

import json
import os
import resource
import shlex
import subprocess
import sys
import time
from pathlib import Path

from bench.beds import CACHE, POUR_DT, RADIUS, REPO, bed_path, scene_text, settled_simulation

MPIEXEC = Path(sys.executable).parent / "mpiexec"
PACKAGE = Path(__file__).resolve().parent       # `python PACKAGE` runs its __main__
PHASES = ("integrate", "rebuild", "ghosts", "pairs", "walls", "accumulate", "diagnostics",
          "output")


# ------------------------------------------------------------------------------------ launch
def worker_command(ranks: int, worker_args: list[str]) -> list[str]:
    """The command line of a worker on ``ranks`` ranks."""
    script = [sys.executable, str(PACKAGE)] + worker_args
    return script if ranks == 1 else [str(MPIEXEC), "-n", str(ranks)] + script


def bench_json(stdout: str) -> dict | None:
    """The last ``BENCH_JSON`` line of a worker's stdout, decoded; None when there is none."""
    for line in stdout.splitlines()[::-1]:
        if line.startswith("BENCH_JSON "):
            return json.loads(line[len("BENCH_JSON "):])
    return None


def launch_worker(ranks: int, worker_args: list[str], timeout: float) -> dict:
    cmd = worker_command(ranks, worker_args)
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, cwd=REPO)
    result = bench_json(proc.stdout)
    if result is not None:
        return result
    raise RuntimeError(f"{shlex.join(cmd)} failed (exit {proc.returncode}):\n"
                       f"{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}")


def time_worker_args(n: int, steps: int, repeats: int, warmup: int, dt: float,
                     layout: str) -> list[str]:
    """The options of a ``--worker time`` launch."""
    return ["--worker", "time", "--size", str(n), "--steps", str(steps),
            "--repeats", str(repeats), "--warmup", str(warmup),
            "--dt", repr(dt), "--layout", layout]


# ------------------------------------------------------------------------------------ workers
def _quiet(*args, **kwargs) -> None:
    """A run's log function that prints nothing."""


def _rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0   # Linux: KiB


def worker_settle(args) -> int:
    import numpy as np
    from decomposition import world_comm
    from pdem.scene import parse_scene
    from pdem.engine.monitor import InstabilityError
    from pdem.engine.simulation import Simulation

    comm = world_comm()
    root = comm.rank == 0
    n = args.size
    scene = parse_scene(scene_text(n, POUR_DT), source=f"<bench pour {n}>", name=f"pour{n}")
    t0 = time.perf_counter()
    sim = Simulation(scene, comm, dt=POUR_DT)
    check = max(1, int(round(args.settle_check / POUR_DT)))
    max_steps = int(round(args.settle_max / POUR_DT))
    min_steps = int(round(args.settle_min / POUR_DT))
    row = sim.diagnostics()
    sim.check_energy()
    status = "max_time"
    try:
        while sim.step < max_steps:
            for _ in range(check):
                sim.advance()
            row = sim.diagnostics()
            sim.check_energy()
            if root:
                el = time.perf_counter() - t0
                print(f"pour {n}: t = {sim.time:.3f} s  max KE {row['max_kinetic_energy']:.3e} J  "
                      f"total KE {row['total_kinetic_energy']:.3e} J  contacts {row['contacts']}  "
                      f"wall {row['wall_contacts']}  removed {row['removed']}  "
                      f"{el:.0f} s wall ({n * sim.step / el:,.0f} p-steps/s)",
                      file=sys.stderr, flush=True)
            if sim.step >= min_steps and row["max_kinetic_energy"] < args.settle_ke:
                status = "settled"
                break
    except InstabilityError as exc:
        if root:
            print(f"pour {n}: unstable: {exc}", file=sys.stderr, flush=True)
        return 3
    wall = time.perf_counter() - t0
    state = sim.global_state()
    if root:
        CACHE.mkdir(exist_ok=True)
        meta = {"n": n, "ranks": comm.size, "dt": POUR_DT, "steps": sim.step, "time": sim.time,
                "status": status, "max_kinetic_energy": row["max_kinetic_energy"],
                "total_kinetic_energy": row["total_kinetic_energy"],
                "contacts": row["contacts"], "wall_contacts": row["wall_contacts"],
                "removed": row["removed"], "wall_seconds": wall,
                "bed_height": float(state["position"][:, 2].max() + RADIUS),
                "ke_threshold": args.settle_ke}
        tmp = bed_path(n).with_suffix(".tmp.npz")
        np.savez(tmp, position=state["position"], v=state["v"], omega=state["omega"],
                 id=state["id"], meta=json.dumps(meta))
        os.replace(tmp, bed_path(n))
        print("BENCH_JSON " + json.dumps(meta), flush=True)
    return 0


def worker_time(args) -> int:
    from decomposition import world_comm
    from pdem.engine.monitor import InstabilityError
    from pdem.engine.driver import run_simulation

    comm = world_comm()
    root = comm.rank == 0
    rss_base = _rss_mb()
    n = args.size
    load0 = os.getloadavg()[0]
    t0 = time.perf_counter()
    sim = settled_simulation(n, args.dt, comm, layout=args.layout)
    setup = time.perf_counter() - t0
    result = {"size": n, "particles": sim.next_id, "ranks": comm.size, "dt": args.dt,
              "layout": args.layout, "dt_used": sim.dt,
              "steps": args.steps, "repeats": args.repeats, "warmup": args.warmup,
              "setup_s": setup, "status": "ok", "windows": [], "loadavg_before": load0}
    try:
        comm.barrier()
        tw = time.perf_counter()
        s = run_simulation(sim, args.warmup, None, log=_quiet, write_frames=False)
        result["warmup_s"] = time.perf_counter() - tw
        result["after_warmup"] = s.last_diagnostics
        for _ in range(args.repeats):
            timers0 = dict(sim.timers)
            rebuilds0 = sim.rebuilds
            comm.barrier()
            ts = time.perf_counter()
            cs = time.process_time()
            s = run_simulation(sim, args.steps, None, log=_quiet, write_frames=False)
            cpu = time.process_time() - cs
            comm.barrier()
            wall = time.perf_counter() - ts
            phases = {k: sim.timers[k] - timers0[k] for k in PHASES}
            phases["cpu"] = cpu     # this rank's CPU time in the window (not a timer phase)
            all_phases = comm.gather(phases, root=0) if comm.size > 1 else [phases]
            d = s.last_diagnostics
            if root:
                result["windows"].append({
                    "wall_s": wall, "particle_steps_per_s": s.particles * args.steps / wall,
                    "particles": s.particles, "contacts": d["contacts"],
                    "wall_contacts": d["wall_contacts"], "max_kinetic_energy": d["max_kinetic_energy"],
                    "total_kinetic_energy": d["total_kinetic_energy"],
                    "max_overlap_ratio": d["max_overlap_ratio"], "imbalance": d["imbalance"],
                    "rebuilds": sim.rebuilds - rebuilds0, "rank_counts": s.rank_counts,
                    "phases_per_rank": all_phases})
    except InstabilityError as exc:
        result["status"] = f"unstable: {exc}"
    rss = comm.gather({"peak_mb": _rss_mb(), "base_mb": rss_base}, root=0) \
        if comm.size > 1 else [{"peak_mb": _rss_mb(), "base_mb": rss_base}]
    if root:
        result["rss_per_rank"] = rss
        result["loadavg_after"] = os.getloadavg()[0]
        print("BENCH_JSON " + json.dumps(result), flush=True)
    return 0


def worker_probe(args) -> int:
    """Stability probe: run the settled bed for --probe seconds of simulated time; record the
    largest particle kinetic energy every 0.005 s (energy monitor and overlap check active)."""
    from decomposition import world_comm
    from pdem.engine.monitor import InstabilityError
    from pdem.engine.driver import run_simulation

    comm = world_comm()
    sim = settled_simulation(args.size, args.dt, comm, layout=args.layout)
    chunk = max(1, int(round(0.005 / args.dt)))
    total = int(round(args.probe / args.dt))
    series, status = [], "ok"
    t0 = time.perf_counter()
    try:
        while sim.step < total:
            s = run_simulation(sim, min(chunk, total - sim.step), None, log=_quiet,
                               write_frames=False)
            d = s.last_diagnostics
            series.append([sim.time, d["max_kinetic_energy"], d["total_kinetic_energy"],
                           d["max_overlap_ratio"], d["contacts"]])
    except InstabilityError as exc:
        status = f"unstable: {exc}"
    if comm.rank == 0:
        print("BENCH_JSON " + json.dumps({"size": args.size, "dt": args.dt, "ranks": comm.size,
                                          "probe_s": args.probe, "status": status,
                                          "dt_used": sim.dt,
                                          "steps": sim.step, "rebuilds": sim.rebuilds,
                                          "wall_s": time.perf_counter() - t0,
                                          "series": series}), flush=True)
    return 0
