"""The options of ``python scripts/bench`` and the dispatch to the driver, ``--vs`` or a worker."""
from __future__ import annotations

import argparse
import os

import bench
from bench.beds import POUR_DT
from bench.compare import driver_vs
from bench.driver import driver
from bench.scene_bench import driver_scene, worker_scene
from bench.workers import worker_probe, worker_settle, worker_time


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=bench.__doc__.split("\n\n")[0])
    p.add_argument("--sizes", default="4000", help="comma list of bed sizes (4000, 32000, 128000)")
    p.add_argument("--ranks", default="1,2", help="comma list of rank counts (first should be 1)")
    p.add_argument("--steps", type=int, default=None,
                   help="steps per timed window (default 2000 / 500 / 150 by size)")
    p.add_argument("--repeats", type=int, default=3, help="timed windows (median reported)")
    p.add_argument("--warmup", type=int, default=500, help="steps before timing")
    p.add_argument("--dt", default=repr(POUR_DT), help="comma list of time steps to time")
    p.add_argument("--json", default=None, help="write all raw results to this file")
    p.add_argument("--update-benchmarks", action="store_true",
                   help="rewrite the results section of BENCHMARKS.md")
    p.add_argument("--no-compile", action="store_true", help="skip the compile/cache timings")
    p.add_argument("--settle-only", action="store_true", help="only pour (and cache) the beds")
    p.add_argument("--resettle", action="store_true", help="pour again even if cached")
    p.add_argument("--settle-ranks", type=int, default=2)
    p.add_argument("--settle-ke", type=float, default=1e-7, help="max particle KE [J] to stop")
    p.add_argument("--settle-min", type=float, default=0.3, help="min simulated pour time [s]")
    p.add_argument("--settle-max", type=float, default=0.6, help="max simulated pour time [s]")
    p.add_argument("--settle-check", type=float, default=0.01, help="check every [s]")
    p.add_argument("--timeout", type=float, default=3600.0, help="per worker launch [s]")
    p.add_argument("--rounds", type=int, default=1,
                   help="launch each rank count this many times, alternating (windows pooled)")
    p.add_argument("--layout", default="sorted",
                   help="comma list: particle order of the loaded bed, 'sorted' (spatial cells, as "
                        "after a pdem rebuild; default) or 'id' (the cached id order)")
    p.add_argument("--probe", type=float, default=0.0,
                   help="after timing, run each bed this many simulated seconds per dt on the "
                        "largest rank count and report the kinetic energy (stability)")
    p.add_argument("--probe-from", default=None,
                   help="without --probe: report the probes stored in this earlier --json file")
    p.add_argument("--vs", default=None,
                   help="comma list of liggghts, lammps: time pdem and these codes on the same bed, "
                        "interleaved per --rounds (>= 3 advised), per --ranks, and compare KE and "
                        "contacts (Debian packages liggghts / lammps; see BENCHMARKS.md)")
    p.add_argument("--install", action="store_true",
                   help="--vs: install missing LIGGGHTS/LAMMPS from Debian's packages (apt-get) "
                        "without asking")
    p.add_argument("--contact-tol", type=float, default=0.005,
                   help="--vs: pair contacts must agree with pdem's within this fraction")
    p.add_argument("--wall-tol", type=float, default=0.01,
                   help="--vs: wall contacts must agree with pdem's within this fraction")
    p.add_argument("--speed-tol", type=float, default=0.05,
                   help="--vs: the rms speed sqrt(2 KE / (N m)) must agree with pdem's within "
                        "this fraction plus --speed-floor")
    p.add_argument("--speed-floor", type=float, default=1e-4,
                   help="--vs: m/s; residual motion of a bed at rest that the codes' dashpots "
                        "damp differently")
    p.add_argument("--scene", default=None,
                   help="a pdem scene (file or embedded name, e.g. sandpile): run it whole, pouring "
                        "included, timed per phase (pouring / settling / at rest); with --vs "
                        "liggghts against the LIGGGHTS input written from it, interleaved per "
                        "--rounds and --ranks (see BENCHMARKS.md, 'Whole scene'); with --vs "
                        "lammps (e.g. the chute) against LAMMPS's gran/hooke/history from "
                        "pdem's initial state for --steps steps")
    p.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="--scene: change the scene as `pdem run --set` does (repeatable)")
    p.add_argument("--duration", type=float, default=None,
                   help="--scene: simulated seconds to run instead of the scene's duration "
                        "(phases past the end are cut)")
    p.add_argument("--rest-ke", type=float, default=1e-7,
                   help="--scene: J; 'at rest' begins at the first diagnostics row after the pour "
                        "whose largest particle kinetic energy is below this")
    p.add_argument("--out", default=None,
                   help="--scene: output folder (default bench-cache/scene/<scene name>)")
    p.add_argument("--keep-frames", action="store_true",
                   help="--scene: keep the frames of every launch (deleted once read otherwise)")
    p.add_argument("--worker", choices=("settle", "time", "probe", "scene"), help=argparse.SUPPRESS)
    p.add_argument("--size", type=int, help=argparse.SUPPRESS)
    p.add_argument("--pour-end", type=int, default=-1, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    # per core: no helper threads in any code or worker (inherited by the launched workers and
    # by LIGGGHTS/LAMMPS; set here, the driver's own NumPy has already started its pool, but it
    # does no linear algebra)
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
        os.environ[var] = "1"
    if args.worker == "settle":
        return worker_settle(args)
    if args.worker == "scene":
        return worker_scene(args)
    if args.scene:
        return driver_scene(args)
    if args.worker and args.layout not in ("sorted", "id"):
        p.error("--layout: sorted or id")
    if args.worker == "time":
        args.dt = float(args.dt)
        return worker_time(args)
    if args.worker == "probe":
        args.dt = float(args.dt)
        return worker_probe(args)
    if args.vs:
        return driver_vs(args)
    return driver(args)
