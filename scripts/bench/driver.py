"""The pdem benchmark: pour (or load) the beds, launch the timing workers per size, time step,
layout and rank count, interleaved over rounds, and report (stdout, ``--json``,
``--update-benchmarks``). Also the whole-process compile and cache-load times.
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bench.beds import BEDS, DEFAULT_STEPS, POUR_DT, REPO, bed_path
from bench.report import (BENCHMARKS_MD, command_line, machine_info, phase_table, render,
                          summarize, table, update_benchmarks)
from bench.workers import PACKAGE, bench_json, launch_worker, time_worker_args, worker_command


def ensure_bed(n: int, args) -> dict:
    import numpy as np
    if bed_path(n).exists() and not args.resettle:
        return json.loads(str(np.load(bed_path(n))["meta"]))
    ranks = args.settle_ranks
    print(f"pouring bed N = {n} on {ranks} rank(s) at dt = {POUR_DT:g} s ...", flush=True)
    wargs = ["--worker", "settle", "--size", str(n), "--settle-ke", repr(args.settle_ke),
             "--settle-min", repr(args.settle_min), "--settle-max", repr(args.settle_max),
             "--settle-check", repr(args.settle_check)]
    cmd = worker_command(ranks, wargs)
    proc = subprocess.run(cmd, stdout=subprocess.PIPE, text=True, cwd=REPO)  # progress on stderr
    meta = bench_json(proc.stdout)
    if meta is not None:
        print(f"  settled: {meta['status']} at t = {meta['time']:.3f} s, max KE "
              f"{meta['max_kinetic_energy']:.2e} J, bed height {meta['bed_height']:.3f} m, "
              f"{meta['wall_seconds']:.0f} s wall", flush=True)
        return meta
    raise RuntimeError(f"pouring N = {n} failed (exit {proc.returncode})")


_COMPILE_CODE = r"""
import sys
sys.path.insert(0, {scripts!r})
from bench.beds import scene_text
from decomposition import world_comm
from pdem.scene import parse_scene
from pdem.engine.driver import run_simulation
from pdem.engine.simulation import Simulation
scene = parse_scene(scene_text(200, 5e-6, 0.04, 0.03))
sim = Simulation(scene, world_comm(), dt=5e-6)
run_simulation(sim, 2, None, log=lambda *a, **k: None, write_frames=False)
sim.global_state()
"""


def compile_times(repeats: int = 2) -> dict:
    """Whole-process wall times: bare imports; first run with an empty NUMBA_CACHE_DIR (cold
    compile); the same with the cache it populated (warm cache load)."""
    code = _COMPILE_CODE.format(scripts=str(PACKAGE.parent))
    tmp = Path(tempfile.mkdtemp(prefix="pdem-numba-cache-"))
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp))

    def timed(src, e):
        t = time.perf_counter()
        subprocess.run([sys.executable, "-c", src], env=e, check=True, cwd=REPO,
                       capture_output=True)
        return time.perf_counter() - t

    try:
        imports = [timed("import numpy, numba, mpi4py, decomposition, pdem.engine.simulation", env)
                   for _ in range(repeats)]
        cold = timed(code, env)
        warm = [timed(code, env) for _ in range(repeats)]
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return {"import_s": min(imports), "cold_s": cold, "warm_s": min(warm),
            "warm_all_s": warm, "import_all_s": imports}



def driver(args) -> int:
    sizes = [int(s) for s in args.sizes.split(",")]
    ranks_list = [int(r) for r in args.ranks.split(",")]
    dts = [float(d) for d in args.dt.split(",")]
    for n in sizes:
        if n not in BEDS:
            raise SystemExit(f"--sizes: {n} is not one of {sorted(BEDS)}")
    info = machine_info()
    beds = {n: ensure_bed(n, args) for n in sizes}
    if args.settle_only:
        return 0
    results = []
    layouts = args.layout.split(",")
    for n, dt, layout in [(n, dt, lay) for n in sizes for dt in dts for lay in layouts]:
        base = None
        steps = args.steps or DEFAULT_STEPS[n]
        wargs = time_worker_args(n, steps, args.repeats, args.warmup, dt, layout)
        # rounds: the rank counts alternate (1, 2, 1, 2, ...) so that slow drifts of the
        # machine's load hit both alike; windows of all rounds are pooled
        runs = {ranks: [] for ranks in ranks_list}
        for _ in range(args.rounds):
            for ranks in ranks_list:
                try:
                    runs[ranks].append(launch_worker(ranks, wargs, timeout=args.timeout))
                except (RuntimeError, subprocess.TimeoutExpired) as exc:
                    print(f"N = {n} ranks {ranks} dt {dt:g}: worker failed: {exc}", flush=True)
                    runs[ranks].append({"size": n, "ranks": ranks, "dt": dt, "steps": steps,
                                        "repeats": args.repeats, "layout": layout, "windows": [],
                                        "status": f"failed: {str(exc).splitlines()[0][:150]}",
                                        "rss_per_rank": [{"peak_mb": 0.0, "base_mb": 0.0}]})
        for ranks in ranks_list:
            parts = runs[ranks]
            r = dict(parts[0])
            r["windows"] = [w for p in parts for w in p["windows"]]
            r["status"] = next((p["status"] for p in parts if p["status"] != "ok"), "ok")
            # the launch with the lowest peak: a launch that had to compile the kernels (empty
            # Numba cache) peaks ~100 MB higher with LLVM, which is not the run's footprint
            r["rss_per_rank"] = min((p["rss_per_rank"] for p in parts),
                                    key=lambda x: max(y["peak_mb"] for y in x))
            r["rounds"] = len(parts)
            r["summary"] = summarize(r) if r["windows"] else {}
            if ranks == 1:
                base = r["summary"]["median_pps"] if r["windows"] else None
            r["efficiency"] = (r["summary"]["median_pps"] / (ranks * base)
                               if base and r["windows"] and ranks > 1 else None)
            results.append(r)
            s = r["summary"]
            print(f"N = {n:>6d}  ranks {ranks}  dt {dt:g}  layout {layout}: "
                  + (f"{s['median_pps']:,.0f} particle-steps/s (median of "
                     f"{len(r['windows'])}; {s['min_pps']:,.0f}-{s['max_pps']:,.0f}), "
                     f"contacts/particle {s['contacts_per_particle']:.2f}, CPU share "
                     f"{s['cpu_share']:.2f}"
                     + (f", efficiency {r['efficiency']:.2f}" if r["efficiency"] else "")
                     if r["windows"] else "")
                  + ("" if r["status"] == "ok" else f"  [{r['status'][:200]}]"),
                  flush=True)
    probes = []
    if args.probe_from and not args.probe:
        probes = json.loads(Path(args.probe_from).read_text()).get("probes", [])
    if args.probe:
        for n in sizes:
            for dt in dts:
                pr = launch_worker(max(ranks_list), ["--worker", "probe", "--size", str(n), "--dt", repr(dt),
                                               "--probe", repr(args.probe), "--layout", layouts[0]],
                             timeout=args.timeout)
                probes.append(pr)
                ke = [x[1] for x in pr["series"]]
                print(f"probe N = {n} dt {dt:g}: {pr['status'][:200]}; {pr['steps']} steps, "
                      f"max particle KE first/max/last {ke[0]:.2e}/{max(ke):.2e}/{ke[-1]:.2e} J"
                      if ke else f"probe N = {n} dt {dt:g}: {pr['status'][:300]}", flush=True)
    compile_info = None if args.no_compile else compile_times()
    command = command_line()
    print()
    print(table(results))
    print()
    print(phase_table(results))
    if compile_info:
        print(f"\ncompile: imports {compile_info['import_s']:.2f} s, cold {compile_info['cold_s']:.1f} s, "
              f"warm {compile_info['warm_s']:.2f} s")
    if args.json:
        Path(args.json).write_text(json.dumps({"command": command, "machine": info, "beds": beds,
                                               "compile": compile_info, "results": results,
                                               "probes": probes},
                                              indent=1))
    if args.update_benchmarks:
        update_benchmarks(render(results, compile_info, beds, info, command, probes))
        print(f"updated {BENCHMARKS_MD}")
    return 0
