#!/usr/bin/env python
"""Throughput benchmark of pdem on a settled dense bed of 6 mm alumina spheres.

What it measures
----------------
Particle-steps per second (N x steps / wall seconds) of ``pdem.engine.driver.run_simulation`` (the
driver the CLI uses, without file output: diagnostics and the energy check every
``output.diagnostics_every`` = 100 steps, as in a normal run) on a SETTLED bed:

* alumina spheres, radius 3 mm, rho 4000, E 380 GPa, G 154 GPa, nu 0.23; glass walls (rho 2500,
  E 70 GPa, G 28 GPa, nu 0.25); E and G divided by 10 (``stiffness_reduction = 10``);
  Hertz-Mindlin with tangential history, restitution 0.9, friction 0.092, gravity;
* each bed is poured into its own open-topped glass box (floor + 4 side planes), never tiled:
  N = 4000 in 0.2 x 0.03 x 0.3 m, 32000 in 0.8 x 0.06 x 0.3 m, 128000 in 1.6 x 0.12 x 0.3 m
  (x longest, so the slabs are cut along x);
* pouring: a random block at packing fraction 0.25 filling the box up to ~0.3 m, run at
  dt = 5e-6 s until the largest particle kinetic energy is below ``--settle-ke`` (after at least
  ``--settle-min`` s) or ``--settle-max`` s of simulated time; the settled state is cached in
  ``bench-cache/bed_<N>.npz`` (pouring on 2 ranks gives the same bed bit for bit as on 1);
* timing: the cached positions are loaded with zero velocities and no springs, a warm-up of
  ``--warmup`` steps lets the bed relax and rebuild its springs, then ``--repeats`` windows of
  ``--steps`` steps are timed (barrier before and after each); the table gives the median,
  the contacts per particle seen in the timed windows (2 x pair contacts / N; wall contacts / N
  separately), the phase breakdown from ``Simulation.timers`` and peak RSS.

The settled positions overlap a little (they are in contact), so they cannot go through the
scene parser's explicit ``positions`` block (``build_particles`` refuses overlapping initial
particles and particles touching walls). The benchmark therefore builds the scene from a parsed
template with ``dataclasses.replace`` (an explicit ParticleBlock with the cached positions, for
the record) and hands the cached arrays to ``Simulation`` by substituting
``pdem.engine.simulation.build_particles`` for the duration of the constructor only.

Usage
-----
    python scripts/bench.py [--sizes 4000,32000] [--ranks 1,2] [--steps N] [--repeats R]
                            [--rounds K] [--dt 5e-6[,1e-5]] [--layout sorted[,id]]
                            [--probe SECONDS] [--json FILE] [--update-benchmarks]
    python scripts/bench.py --vs liggghts,lammps [--sizes 4000,32000] [--ranks 1,2] [--rounds 3]
                            [--json FILE] [--update-benchmarks]

``--rounds K`` launches each rank count K times, alternating (1, 2, 1, 2, ...), and pools the
windows, so that drifts of a shared machine's load hit every rank count alike. Each window also
records each rank's CPU time; "CPU share" (CPU s / wall s) below 1 flags windows in which other
processes took the cores. ``--probe S`` runs each bed S simulated seconds per dt afterwards
(energy monitor on) and reports the largest particle kinetic energy: a stability check of dt.

``--vs liggghts[,lammps]`` times LIGGGHTS and/or LAMMPS (Debian packages ``liggghts``, ``lammps``;
binaries ``liggghts``, ``lmp``; when one is missing the script asks whether to install it with
apt-get if it runs in a terminal, installs it without asking under ``--install``, and otherwise
stops with the command to run) on the same bed instead: the bed is written as a LAMMPS data file
(``bench-cache/vs/bed_<N>.data``, rows in pdem's sorted order) with an input script per code
(same box, walls, materials, dt, skin, warm-up and windows; LAMMPS' gran/hertz/history
coefficients from ``lammps_hertz_coefficients``), launches alternate pdem, LIGGGHTS, LAMMPS,
pdem, ... (``--rounds`` pairs) per rank count, the other codes are timed from their ``Loop time``
lines, and after the warm-up and at the last step their KE and contact counts are compared with
pdem's diagnostics (``--contact-tol``, ``--wall-tol``, ``--speed-tol``, ``--speed-floor``; see ``vs_check``). They link Open MPI, so they always run
under ``mpirun.openmpi -np R`` (never the venv's MPICH ``mpiexec``). ``--update-benchmarks``
then rewrites the "pdem vs LIGGGHTS and LAMMPS" block of BENCHMARKS.md.

Ranks > 1 run as ``mpiexec -n R python scripts/bench.py --worker time ...`` subprocesses (the
mpiexec next to the Python executable, from the ``mpich`` wheel); rank 0 prints one line
``BENCH_JSON {...}``. Parallel efficiency = throughput(R ranks) / (R x throughput(1 rank)) from
the same invocation.
"""
from __future__ import annotations

import argparse
import dataclasses
import datetime as _dt
import json
import math
import os
import platform
import re
import resource
import shlex
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
CACHE = REPO / "bench-cache"
BENCHMARKS_MD = REPO / "BENCHMARKS.md"
MPIEXEC = Path(sys.executable).parent / "mpiexec"

RADIUS = 0.003
BOX_HEIGHT = 0.3
POUR_DT = 5e-6
POUR_FRACTION = 0.25               # packing fraction of the random block that is poured
BEDS = {4000: (0.2, 0.03), 32000: (0.8, 0.06), 128000: (1.6, 0.12)}   # box length x, width y
DEFAULT_STEPS = {4000: 2000, 32000: 500, 128000: 150}
PHASES = ("integrate", "rebuild", "ghosts", "pairs", "walls", "accumulate", "diagnostics",
          "output")
BEGIN, END = "<!-- bench:results:begin -->", "<!-- bench:results:end -->"


# ------------------------------------------------------------------------------------ scenes
def _vec(v) -> str:
    return "[" + ", ".join(repr(float(x)) for x in v) + "]"


def scene_text(n: int, dt: float, lx: float | None = None, ly: float | None = None,
               seed: int = 1, diagnostics_every: int = 100) -> str:
    """TOML of the benchmark bed: n spheres as a random block over the box floor."""
    if lx is None or ly is None:
        lx, ly = BEDS[n]
    sphere = 4.0 / 3.0 * math.pi * RADIUS ** 3
    z0 = 0.001
    z1 = max(z0 + 4 * RADIUS, z0 + n * sphere / (lx * ly * POUR_FRACTION))
    top = max(BOX_HEIGHT + 0.1, z1 + 0.1)
    return f"""# pdem benchmark bed: {n} alumina spheres (6 mm) poured into a {lx} x {ly} x {BOX_HEIGHT} m glass box
[simulation]
dt = {dt!r}
duration = 1.0
gravity = [0.0, 0.0, -9.81]

[domain]
lo = [-0.01, -0.01, -0.01]
hi = {_vec((lx + 0.01, ly + 0.01, top))}

[contact]
normal = "hertz"
damping = "restitution"
tangential = "mindlin"
rolling = "none"
stiffness_reduction = 10

[materials.alumina]
density = 4000.0
youngs_modulus = 380e9
shear_modulus = 154e9
poisson_ratio = 0.23

[materials.glass]
density = 2500.0
youngs_modulus = 70e9
shear_modulus = 28e9
poisson_ratio = 0.25

[[interactions]]
materials = ["alumina", "alumina"]
restitution = 0.9
friction = 0.092

[[interactions]]
materials = ["alumina", "glass"]
restitution = 0.9
friction = 0.092

[[walls]]
name = "floor"
kind = "plane"
point = [0.0, 0.0, 0.0]
normal = [0.0, 0.0, 1.0]
material = "glass"

[[walls]]
name = "left"
kind = "plane"
point = [0.0, 0.0, 0.0]
normal = [1.0, 0.0, 0.0]
material = "glass"

[[walls]]
name = "right"
kind = "plane"
point = {_vec((lx, 0.0, 0.0))}
normal = [-1.0, 0.0, 0.0]
material = "glass"

[[walls]]
name = "front"
kind = "plane"
point = [0.0, 0.0, 0.0]
normal = [0.0, 1.0, 0.0]
material = "glass"

[[walls]]
name = "back"
kind = "plane"
point = {_vec((0.0, ly, 0.0))}
normal = [0.0, -1.0, 0.0]
material = "glass"

[[particles]]
material = "alumina"
radius = {RADIUS!r}
count = {n}
arrangement = "random"
region = {{ lo = {_vec((0.0, 0.0, z0))}, hi = {_vec((lx, ly, z1))} }}
seed = {seed}

[output]
interval = 1.0
diagnostics_every = {diagnostics_every}
progress_every = 1e9
"""


def bed_path(n: int) -> Path:
    return CACHE / f"bed_{n}.npz"


def locality_order(pos):
    """Row order of pdem's rebuild (Simulation._sort_for_locality): cells of the ghost width
    (2R + skin), x-major, stable within a cell."""
    import numpy as np
    cell = 2.0 * RADIUS + 0.3 * RADIUS
    c = np.clip(np.floor((pos - np.array([-0.01, -0.01, -0.01])) / cell).astype(np.int64), 0, None)
    dims = c.max(axis=0) + 1
    key = (c[:, 0] * dims[1] + c[:, 1]) * dims[2] + c[:, 2]
    return np.lexsort((np.arange(len(pos)), key))


def settled_simulation(n: int, dt: float, comm, keep_velocities: bool = False,
                       layout: str = "sorted"):
    """A Simulation of the cached settled bed of n particles (zero velocities unless asked).

    ``layout = "sorted"``: particles renumbered in spatial cell order (as pdem orders rows after
    a rebuild); ``"id"``: the cached order (pour ids, spatially random)."""
    import numpy as np
    import pdem.engine.simulation as simmod
    from pdem.scene import ParticleBlock, parse_scene

    data = np.load(bed_path(n))
    pos = np.ascontiguousarray(data["position"], dtype=np.float64)
    m = len(pos)
    # "sorted": the row order pdem itself gives after a rebuild; the constructor does not sort,
    # and a settled bed may go thousands of steps without a rebuild, so an id-ordered (spatially
    # random) bed would be timed with a random memory layout
    order = locality_order(pos) if layout == "sorted" else np.arange(m)
    pos = np.ascontiguousarray(pos[order])
    # template: the same scene with a one-particle generated block, then an explicit block
    lx, ly = BEDS[n]
    template = parse_scene(scene_text(1, dt, lx, ly), source=f"<bench bed {n}>", name=f"bed{n}")
    block = ParticleBlock(material="alumina", radius=RADIUS,
                          positions=tuple(map(tuple, pos.tolist())))
    scene = dataclasses.replace(template, particles=(block,))
    vel = np.ascontiguousarray(data["v"][order]) if keep_velocities else np.zeros((m, 3))
    omega = np.ascontiguousarray(data["omega"][order]) if keep_velocities else np.zeros((m, 3))
    arrays = {"position": pos, "velocity": vel, "angular_velocity": omega,
              "radius": np.full(m, RADIUS), "material": np.zeros(m, np.int32),
              "gid": np.arange(m, dtype=np.int64)}
    original = simmod.build_particles
    simmod.build_particles = lambda _scene: {k: v.copy() for k, v in arrays.items()}
    try:
        # no start-up impact check: its micro-impacts would be built by the patched
        # build_particles, and the bed is timed at the paper's step on purpose (a settled bed
        # has no 3 m/s impacts; the check refuses that step for them)
        sim = simmod.Simulation(scene, comm, dt=dt, check_impacts=False)
    finally:
        simmod.build_particles = original
    return sim


# ------------------------------------------------------------------------------------ workers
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
    import numpy as np
    from decomposition import world_comm
    from pdem.engine.driver import run_simulation
    from pdem.engine.monitor import InstabilityError

    comm = world_comm()
    root = comm.rank == 0
    rss_base = _rss_mb()
    n = args.size
    load0 = os.getloadavg()[0]
    t0 = time.perf_counter()
    sim = settled_simulation(n, args.dt, comm, layout=args.layout)
    setup = time.perf_counter() - t0
    quiet = lambda *a, **k: None   # noqa: E731
    result = {"size": n, "particles": sim.next_id, "ranks": comm.size, "dt": args.dt,
              "layout": args.layout, "dt_used": sim.dt,
              "steps": args.steps, "repeats": args.repeats, "warmup": args.warmup,
              "setup_s": setup, "status": "ok", "windows": [], "loadavg_before": load0}
    try:
        comm.barrier()
        tw = time.perf_counter()
        s = run_simulation(sim, args.warmup, None, log=quiet, write_frames=False)
        result["warmup_s"] = time.perf_counter() - tw
        result["after_warmup"] = s.last_diagnostics
        for _ in range(args.repeats):
            timers0 = dict(sim.timers)
            rebuilds0 = sim.rebuilds
            comm.barrier()
            ts = time.perf_counter()
            cs = time.process_time()
            s = run_simulation(sim, args.steps, None, log=quiet, write_frames=False)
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
    from pdem.engine.driver import run_simulation
    from pdem.engine.monitor import InstabilityError

    comm = world_comm()
    sim = settled_simulation(args.size, args.dt, comm, layout=args.layout)
    chunk = max(1, int(round(0.005 / args.dt)))
    total = int(round(args.probe / args.dt))
    series, status = [], "ok"
    t0 = time.perf_counter()
    try:
        while sim.step < total:
            s = run_simulation(sim, min(chunk, total - sim.step), None, log=lambda *a, **k: None,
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


# ------------------------------------------------------------------------------------ other codes
# ``--vs liggghts`` / ``--vs lammps``: the same settled bed, box, materials and time step, written
# as a LAMMPS-format data file plus an input script, run by the Debian packages' binaries
# (``liggghts``, ``lmp``; both link Open MPI, so more than one rank goes through
# ``mpirun.openmpi``, never through the venv's MPICH ``mpiexec``), timed from their own
# "Loop time" lines. See BENCHMARKS.md, "pdem vs LIGGGHTS and LAMMPS".
VS_CODES = ("liggghts", "lammps")
VS_BINARIES = {"liggghts": "liggghts", "lammps": "lmp"}
VS_PACKAGES = {"liggghts": "liggghts", "lammps": "lammps"}
MPIRUN_OPENMPI = "mpirun.openmpi"
VS_DIR = CACHE / "vs"
# the bench materials (scene_text): E, G, nu as given there, before the stiffness reduction
ALUMINA = {"density": 4000.0, "E": 380e9, "G": 154e9, "nu": 0.23}
GLASS = {"density": 2500.0, "E": 70e9, "G": 28e9, "nu": 0.25}
STIFFNESS_REDUCTION = 10.0
RESTITUTION = 0.9
FRICTION = 0.092
SKIN = 0.3 * RADIUS               # pdem's default neighbour skin (0.3 x largest radius)
DIAG_EVERY = 100                  # pdem's diagnostics_every in the bench scene = thermo interval
LOOP_RE = re.compile(r"Loop time of\s+([-+0-9.eE]+)\s+on\s+(\d+)\s+procs?\s+for\s+(\d+)\s+steps"
                     r"\s+with\s+(\d+)\s+atoms")
CPU_RE = re.compile(r"([0-9.]+)% CPU use with")


def box_bounds(n: int) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """(lo, hi) of the bench scene's domain for bed n (the same numbers scene_text writes)."""
    lx, ly = BEDS[n]
    sphere = 4.0 / 3.0 * math.pi * RADIUS ** 3
    z0 = 0.001
    z1 = max(z0 + 4 * RADIUS, z0 + n * sphere / (lx * ly * POUR_FRACTION))
    top = max(BOX_HEIGHT + 0.1, z1 + 0.1)
    return (-0.01, -0.01, -0.01), (lx + 0.01, ly + 0.01, top)


def write_lammps_data(path, positions, radius: float, density: float, lo, hi,
                      atom_types: int = 2, title: str = "pdem bench bed") -> None:
    """A LAMMPS/LIGGGHTS data file of equal spheres of type 1 (``atom_style sphere`` and LIGGGHTS
    ``atom_style granular`` share the Atoms line ``id type diameter density x y z``). Type 2 is
    declared for the walls' material (LIGGGHTS reads wall properties per atom type). No
    Velocities section: the codes start every atom at rest. Coordinates are written with
    ``repr(float)``, which round-trips float64 exactly."""
    lines = [f"# {title}", "", f"{len(positions)} atoms", f"{atom_types} atom types", "",
             f"{float(lo[0])!r} {float(hi[0])!r} xlo xhi",
             f"{float(lo[1])!r} {float(hi[1])!r} ylo yhi",
             f"{float(lo[2])!r} {float(hi[2])!r} zlo zhi", "", "Atoms", ""]
    d, rho = repr(2.0 * float(radius)), repr(float(density))
    for k, (x, y, z) in enumerate(map(tuple, positions.tolist() if hasattr(positions, "tolist")
                                      else positions)):
        lines.append(f"{k + 1} 1 {d} {rho} {float(x)!r} {float(y)!r} {float(z)!r}")
    Path(path).write_text("\n".join(lines) + "\n")


def read_lammps_data(path) -> dict:
    """Parse what write_lammps_data writes: ids, types, diameters, densities, positions (sorted
    by id), box lo/hi and the number of atom types."""
    import numpy as np
    text = Path(path).read_text().splitlines()
    lo, hi, natoms, ntypes = [0.0] * 3, [0.0] * 3, 0, 0
    rows, in_atoms = [], False
    for line in text:
        s = line.split("#", 1)[0].strip()
        if not s:
            continue
        f = s.split()
        if in_atoms:
            if len(f) == 7 and f[0].isdigit():
                rows.append(f)
                continue
            in_atoms = False
        if s == "Atoms":
            in_atoms = True
        elif f[-1] == "atoms" and len(f) == 2:
            natoms = int(f[0])
        elif f[-2:] == ["atom", "types"]:
            ntypes = int(f[0])
        elif len(f) == 4 and f[2].endswith("lo") and f[3].endswith("hi"):
            axis = "xyz".index(f[2][0])
            lo[axis], hi[axis] = float(f[0]), float(f[1])
    rows.sort(key=lambda r: int(r[0]))
    if len(rows) != natoms:
        raise ValueError(f"{path}: header says {natoms} atoms, Atoms section has {len(rows)}")
    return {"id": np.array([int(r[0]) for r in rows]), "type": np.array([int(r[1]) for r in rows]),
            "diameter": np.array([float(r[2]) for r in rows]),
            "density": np.array([float(r[3]) for r in rows]),
            "position": np.array([[float(v) for v in r[4:7]] for r in rows]).reshape(-1, 3),
            "lo": tuple(lo), "hi": tuple(hi), "atom_types": ntypes}


def parse_loop_times(log: str) -> list[dict]:
    """Every ``Loop time of T on P procs for S steps with N atoms`` line of a LAMMPS/LIGGGHTS
    log, in order: wall seconds, procs, steps, atoms."""
    return [{"wall_s": float(m.group(1)), "procs": int(m.group(2)), "steps": int(m.group(3)),
             "atoms": int(m.group(4))} for m in LOOP_RE.finditer(log)]


def parse_thermo(log: str, columns: tuple[str, ...]) -> dict[int, dict]:
    """Thermo rows of a LAMMPS/LIGGGHTS log whose header (after stripping ``c_``) is
    ``columns``: {step: {column: value}}; a step printed twice (end of one run, start of the
    next) keeps its first row (the values are the same)."""
    rows: dict[int, dict] = {}
    want = [c.lower() for c in columns]
    active = False
    for line in log.splitlines():
        f = line.split()
        if not f:
            active = False
            continue
        if [x.lower().removeprefix("c_") for x in f] == want:
            active = True
            continue
        if active:
            try:
                vals = [float(x) for x in f]
            except ValueError:
                active = False
                continue
            if len(vals) == len(want):
                rows.setdefault(int(vals[0]), dict(zip(want, vals)))
            else:
                active = False
    return rows


def contact_pairs(pos, contact_distance: float):
    """Index pairs (i < j) with |x_i - x_j| < contact_distance (equal spheres), by a cell list
    of cell size contact_distance, in NumPy; returns (i, j, distance)."""
    import numpy as np
    pos = np.asarray(pos, dtype=np.float64)
    if len(pos) < 2:
        e = np.zeros(0, np.int64)
        return e, e, np.zeros(0)
    c = np.floor(pos / contact_distance).astype(np.int64)
    c -= c.min(axis=0)
    dims = c.max(axis=0) + 1
    key = (c[:, 0] * dims[1] + c[:, 1]) * dims[2] + c[:, 2]
    order = np.argsort(key, kind="stable")
    ks = key[order]
    found_i, found_j = [], []
    for dx in (-1, 0, 1):
        for dy in (-1, 0, 1):
            for dz in (-1, 0, 1):
                nc = c + np.array([dx, dy, dz])
                ok = np.all((nc >= 0) & (nc < dims), axis=1)
                nk = (nc[:, 0] * dims[1] + nc[:, 1]) * dims[2] + nc[:, 2]
                lo = np.searchsorted(ks, nk, "left")
                cnt = np.where(ok, np.searchsorted(ks, nk, "right") - lo, 0)
                i = np.repeat(np.arange(len(pos)), cnt)
                offs = np.arange(int(cnt.sum())) - np.repeat(np.cumsum(cnt) - cnt, cnt)
                j = order[np.repeat(lo, cnt) + offs]
                keep = i < j
                found_i.append(i[keep])
                found_j.append(j[keep])
    i = np.concatenate(found_i)
    j = np.concatenate(found_j)
    d = np.sqrt(((pos[i] - pos[j]) ** 2).sum(axis=1))
    m = d < contact_distance
    return i[m], j[m], d[m]


def bed_contacts(pos, radius: float, lx: float, ly: float) -> dict:
    """pdem's contact definitions on equal spheres: pair contacts (distance < 2R), particle-wall
    contacts with the 5 planes of the box (distance to the plane < R); pair overlap stats."""
    import numpy as np
    pos = np.asarray(pos, dtype=np.float64)
    i, j, d = contact_pairs(pos, 2.0 * radius)
    walls = ((pos[:, 2] < radius).sum() + (pos[:, 0] < radius).sum()
             + (pos[:, 0] > lx - radius).sum() + (pos[:, 1] < radius).sum()
             + (pos[:, 1] > ly - radius).sum())
    ov = 2.0 * radius - d
    return {"contacts": int(len(d)), "wall_contacts": int(walls),
            "median_overlap": float(np.median(ov)) if len(ov) else 0.0,
            "max_overlap": float(ov.max()) if len(ov) else 0.0}


def read_dump(path) -> dict:
    """The last snapshot of a LAMMPS/LIGGGHTS ``dump custom`` text file as {column: array}."""
    import numpy as np
    lines = Path(path).read_text().splitlines()
    start = max(k for k, s in enumerate(lines) if s.startswith("ITEM: ATOMS"))
    cols = lines[start].split()[2:]
    head = max(k for k in range(start) if lines[k].startswith("ITEM: NUMBER OF ATOMS"))
    n = int(lines[head + 1])
    body = lines[start + 1:start + 1 + n]
    a = np.array([[float(v) for v in s.split()] for s in body if s.strip()]).reshape(-1, len(cols))
    a = a[np.argsort(a[:, cols.index("id")])] if "id" in cols else a
    return {c: a[:, k] for k, c in enumerate(cols)}


def model_constants() -> dict:
    """Per-pair constants of the bench model, from pdem's own mixing rules and damping ratio:
    E*, G* (after the stiffness reduction), R*, M* for alumina-alumina ("pp") and alumina-glass
    walls ("pw"), and zeta (pdem's 'restitution' damping ratio for e = 0.9, Hertz)."""
    from pdem.core.damping import damping_ratio, linear_damping_ratio
    from pdem.core.materials import effective_shear_modulus, effective_youngs_modulus, sphere_mass
    f = STIFFNESS_REDUCTION
    a, g = ALUMINA, GLASS
    m = sphere_mass(a["density"], RADIUS)
    out = {"mass": m, "zeta": damping_ratio("restitution", "hertz", RESTITUTION),
           "zeta_linear": linear_damping_ratio(RESTITUTION)}
    for key, (b, R_eff, M_eff) in {"pp": (a, RADIUS / 2, m / 2), "pw": (g, RADIUS, m)}.items():
        out[key] = {"E_eff": effective_youngs_modulus(a["E"] / f, a["nu"], b["E"] / f, b["nu"]),
                    "G_eff": effective_shear_modulus(a["G"] / f, a["nu"], b["G"] / f, b["nu"]),
                    "R_eff": R_eff, "M_eff": M_eff}
    return out


def lammps_hertz_coefficients(E_eff: float, G_eff: float, R_eff: float, M_eff: float,
                              zeta: float, delta_ref: float) -> dict:
    """Kn, Kt, gamma_n, gamma_t of LAMMPS ``pair_style gran/hertz/history`` (and ``fix
    wall/gran hertz/history``) that reproduce pdem's contact law for one material pair.

    LAMMPS (doc page pair_gran, https://docs.lammps.org/pair_gran.html; source
    GRANULAR/pair_gran_hertz_history.cpp) computes for Hertz
        Fn = sqrt(R* delta) (Kn delta - m_eff gamma_n v_n),
        Ft = -sqrt(R* delta) (Kt s_t + m_eff gamma_t v_t)   (capped at xmu |Fn|),
    with m_eff = M*. pdem: Fn = Kn_H delta - 2 zeta sqrt(Kn_H M*) v_n with
    Kn_H = 4/3 E* sqrt(R* delta), and Ft = -Kt_M s - 2 zeta sqrt(Kt_M M*) v_t with
    Kt_M = 8 G* sqrt(R* delta). The elastic parts match exactly for every overlap with
        Kn = 4/3 E*,   Kt = 8 G*
    (for one material E* = E / (2 (1 - nu^2)), so Kn = 2 E / (3 (1 - nu^2)) = 4 G / (3 (1 - nu)),
    Kt = 4 G / (2 - nu): the values the LAMMPS doc gives). The dashpots cannot match for every
    overlap (LAMMPS' grows as delta^(1/2), pdem's and LIGGGHTS' as delta^(1/4)); they are matched
    at the reference overlap delta_ref:
        gamma_n = 2 zeta sqrt(Kn_H(delta_ref) / M*) / sqrt(R* delta_ref), same for t with Kt_M.
    Units: Kn, Kt [Pa]; gamma_n, gamma_t [1/(m s)]."""
    s = math.sqrt(R_eff * delta_ref)
    kn_h = 4.0 / 3.0 * E_eff * s
    kt_m = 8.0 * G_eff * s
    return {"kn": 4.0 / 3.0 * E_eff, "kt": 8.0 * G_eff,
            "gamman": 2.0 * zeta * math.sqrt(kn_h / M_eff) / s,
            "gammat": 2.0 * zeta * math.sqrt(kt_m / M_eff) / s}


def liggghts_input(data_file: str, n: int, dt: float, warmup: int, steps: int, repeats: int,
                   dump_file: str) -> str:
    """LIGGGHTS input: the bench bed and model (see BENCHMARKS.md for what differs from pdem)."""
    lx, ly = BEDS[n]
    a, g = ALUMINA, GLASS
    f = STIFFNESS_REDUCTION
    e, mu = RESTITUTION, FRICTION
    walls = [("floor", "zplane", 0.0), ("left", "xplane", 0.0), ("right", "xplane", lx),
             ("front", "yplane", 0.0), ("back", "yplane", ly)]
    runs = [f"run {warmup}"] + [f"run {steps}"] * repeats
    return "\n".join([
        f"# pdem bench bed N = {n} (bench-cache/bed_{n}.npz) for LIGGGHTS; written by scripts/bench.py",
        "atom_style granular", "atom_modify map array", "boundary f f f",
        "newton off", "communicate single vel yes", "units si",
        "hard_particles yes       # E/10 = 3.8e10 Pa is above LIGGGHTS' 1e9 Pa guard",
        "processors * 1 1         # ranks split the box along x, like pdem's slabs",
        f"read_data {data_file}",
        f"neighbor {SKIN!r} bin", "neigh_modify delay 0",
        "# type 1 = alumina spheres, type 2 = glass (the walls' material)",
        f"fix m1 all property/global youngsModulus peratomtype {a['E'] / f!r} {g['E'] / f!r}",
        f"fix m2 all property/global poissonsRatio peratomtype {a['nu']!r} {g['nu']!r}",
        f"fix m3 all property/global coefficientRestitution peratomtypepair 2 {e} {e} {e} {e}",
        f"fix m4 all property/global coefficientFriction peratomtypepair 2 {mu} {mu} {mu} {mu}",
        "pair_style gran model hertz tangential history limitForce on",
        "pair_coeff * *", f"timestep {dt!r}",
        *[f"fix {name} all wall/gran model hertz tangential history primitive type 2 "
          f"{kind} {pos!r} limitForce on" for name, kind, pos in walls],
        "fix grav all gravity 9.81 vector 0.0 0.0 -1.0",
        "fix integr all nve/sphere",
        "compute ke all ke", "compute rke all erotate/sphere",
        "compute cn all contact/atom", "compute cns all reduce sum c_cn",
        "thermo_style custom step atoms c_ke c_rke c_cns",
        "thermo_modify norm no lost ignore format float %20.12g",
        f"thermo {DIAG_EVERY}",
        *runs,
        f"dump fin all custom 1 {dump_file} id x y z vx vy vz omegax omegay omegaz",
        # full precision: the default %g (6 digits) moves particles by up to 5e-7 m, more
        # than the contact overlaps (~1e-7 m), which would spoil the contact recount
        'dump_modify fin sort id format "%d' + " %.17g" * 9 + '"', "run 0", ""])


def lammps_input(data_file: str, n: int, dt: float, warmup: int, steps: int, repeats: int,
                 dump_file: str, delta_ref: float) -> tuple[str, dict]:
    """LAMMPS input (classic gran/hertz/history, coefficients from lammps_hertz_coefficients at
    delta_ref) and the coefficients used."""
    lx, ly = BEDS[n]
    k = model_constants()
    pp = lammps_hertz_coefficients(**k["pp"], zeta=k["zeta"], delta_ref=delta_ref)
    pw = lammps_hertz_coefficients(**k["pw"], zeta=k["zeta"], delta_ref=delta_ref)

    def coeffs(c):
        return f"{c['kn']!r} {c['kt']!r} {c['gamman']!r} {c['gammat']!r} {FRICTION!r} 1"

    runs = [f"run {warmup}"] + [f"run {steps}"] * repeats
    text = "\n".join([
        f"# pdem bench bed N = {n} (bench-cache/bed_{n}.npz) for LAMMPS; written by scripts/bench.py",
        f"# Kn = 4/3 E*, Kt = 8 G*; gamma matched to pdem's dashpot at overlap {delta_ref:.4g} m",
        "atom_style sphere", "atom_modify map array", "boundary f f f",
        "comm_modify vel yes", "units si",
        "processors * 1 1         # ranks split the box along x, like pdem's slabs (the default",
        "                         # grid would cut the tall, mostly empty box along z)",
        f"read_data {data_file}",
        f"neighbor {SKIN!r} bin", "neigh_modify delay 0",
        f"pair_style gran/hertz/history {coeffs(pp)} limit_damping",
        "pair_coeff * *", f"timestep {dt!r}",
        "# walls: glass (alumina-glass E*, G*; R* = R, M* = m); this LAMMPS has no limit_damping for walls",
        f"fix floor all wall/gran hertz/history {coeffs(pw)} zplane 0.0 NULL",
        f"fix xwalls all wall/gran hertz/history {coeffs(pw)} xplane 0.0 {lx!r}",
        f"fix ywalls all wall/gran hertz/history {coeffs(pw)} yplane 0.0 {ly!r}",
        "fix grav all gravity 9.81 vector 0.0 0.0 -1.0",
        "fix integr all nve/sphere",
        "compute ke all ke", "compute rke all erotate/sphere",
        "compute cn all contact/atom", "compute cns all reduce sum c_cn",
        "thermo_style custom step atoms c_ke c_rke c_cns",
        "thermo_modify norm no lost ignore format float %20.12g",
        f"thermo {DIAG_EVERY}",
        *runs,
        f"dump fin all custom 1 {dump_file} id x y z vx vy vz omegax omegay omegaz",
        "dump_modify fin sort id format float %.17g", "run 0", ""])
    return text, {"pp": pp, "pw": pw, "delta_ref": delta_ref}


def package_version(pkg: str) -> str:
    try:
        return subprocess.run(["dpkg-query", "-W", "-f=${Version}", pkg], capture_output=True,
                              text=True).stdout.strip() or "?"
    except OSError:
        return "?"


def ensure_codes(codes, install: bool, ask=None, which=shutil.which, run=subprocess.run) -> list[str]:
    """The codes whose binary is missing after an optional install; [] when all are there.

    Missing binaries are installed from Debian's packages (``apt-get install -y``, through
    ``sudo -n`` when not root) if ``install`` is set, or if ``ask`` (a prompt function, given
    when stdin is a terminal) gets "y"; otherwise nothing is installed and the caller says how.
    """
    missing = [c for c in codes if which(VS_BINARIES[c]) is None]
    if not missing:
        return []
    packages = [VS_PACKAGES[c] for c in missing]
    if not install and ask is not None:
        install = ask(f"{', '.join(VS_BINARIES[c] for c in missing)} not found; install the Debian "
                      f"package(s) {' '.join(packages)} with apt-get? [y/N] ").strip().lower() == "y"
    if install:
        sudo = [] if os.geteuid() == 0 else ["sudo", "-n"]
        env = dict(os.environ, DEBIAN_FRONTEND="noninteractive")
        run(sudo + ["apt-get", "update", "-q"], env=env)
        run(sudo + ["apt-get", "install", "-y", "-q"] + packages, env=env)
    return [c for c in missing if which(VS_BINARIES[c]) is None]


def vs_run(code: str, n: int, ranks: int, args, tag: str) -> dict:
    """One launch of LIGGGHTS or LAMMPS on bed n: warm-up, args.repeats windows of steps, then
    the final state dumped. Returns windows, thermo rows (KE, rotational KE, contacts from the
    code's contact/atom), and the dump's contacts recounted with pdem's definitions."""
    import numpy as np
    steps = args.steps or DEFAULT_STEPS[n]
    work = VS_DIR / f"{code}-{n}-r{ranks}-{tag}"
    work.mkdir(parents=True, exist_ok=True)
    data = VS_DIR / f"bed_{n}.data"
    if not data.exists():
        raw = np.asarray(np.load(bed_path(n))["position"], dtype=np.float64)
        lo, hi = box_bounds(n)
        # atoms in the same spatially sorted order as pdem's timed bed (--layout sorted), so
        # that no code starts with a random memory layout
        write_lammps_data(data, raw[locality_order(raw)], RADIUS, ALUMINA["density"], lo, hi,
                          title=f"pdem bench bed N = {n} from bench-cache/bed_{n}.npz, "
                                "rows in pdem's cell order")
    dump = work / "final.dump"
    dump.unlink(missing_ok=True)
    extra = {}
    if code == "liggghts":
        text = liggghts_input(str(data), n, args.dt_vs, args.warmup, steps, args.repeats, str(dump))
    else:
        text, extra = lammps_input(str(data), n, args.dt_vs, args.warmup, steps, args.repeats,
                                   str(dump), args.delta_ref[n])
    (work / "in.bench").write_text(text)
    exe = shutil.which(VS_BINARIES[code])
    if exe is None:
        raise RuntimeError(f"{VS_BINARIES[code]} not found: apt-get install -y {VS_PACKAGES[code]}")
    env = dict(os.environ, OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1",
               OMP_NUM_THREADS="1")
    # Open MPI even for 1 rank: a bare singleton start of these binaries failed intermittently
    # here (ORTE "Data unpack would read past end of buffer"); --bind-to none: the cores are shared
    cmd = [MPIRUN_OPENMPI, "-np", str(ranks), "--bind-to", "none", "--oversubscribe",
           exe, "-in", "in.bench", "-log", "log.txt", "-screen", "none"]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, cwd=work, capture_output=True, text=True, env=env,
                          timeout=args.timeout)
    total = time.perf_counter() - t0
    log = (work / "log.txt").read_text() if (work / "log.txt").exists() else ""
    loops = parse_loop_times(log)
    if proc.returncode != 0 or len(loops) < 1 + args.repeats:
        err = [s for s in log.splitlines() if "ERROR" in s][:3]
        raise RuntimeError(f"{shlex.join(cmd)} in {work} failed (exit {proc.returncode}): "
                           f"{' | '.join(err) or proc.stderr[-500:]}")
    # LAMMPS (not LIGGGHTS) prints "NN% CPU use with ..." after each Loop time line
    cpu = [float(x) / 100.0 for x in CPU_RE.findall(log)]
    windows = [{"wall_s": lp["wall_s"], "particle_steps_per_s": lp["atoms"] * lp["steps"] / lp["wall_s"],
                "steps": lp["steps"], "cpu_share": cpu[1 + k] if len(cpu) == len(loops) else None}
               for k, lp in enumerate(loops[1:1 + args.repeats])]
    thermo = parse_thermo(log, ("step", "atoms", "ke", "rke", "cns"))
    final = read_dump(dump)
    pos = np.stack([final["x"], final["y"], final["z"]], axis=1)
    lx, ly = BEDS[n]
    m = model_constants()["mass"]
    inertia = 0.4 * m * RADIUS ** 2
    ke_dump = float(0.5 * m * (final["vx"] ** 2 + final["vy"] ** 2 + final["vz"] ** 2).sum()
                    + 0.5 * inertia * (final["omegax"] ** 2 + final["omegay"] ** 2
                                       + final["omegaz"] ** 2).sum())
    return {"code": code, "size": n, "ranks": ranks, "steps": steps, "repeats": args.repeats,
            "warmup": args.warmup, "windows": windows, "warmup_s": loops[0]["wall_s"],
            "launch_s": total, "thermo": {str(k): v for k, v in thermo.items()},
            "final": {**bed_contacts(pos, RADIUS, lx, ly), "total_kinetic_energy": ke_dump,
                      "step": args.warmup + args.repeats * steps},
            "coefficients": extra, "workdir": str(work.relative_to(REPO)),
            "command": shlex.join([MPIRUN_OPENMPI, "-np", str(ranks), "--bind-to", "none",
                                   "--oversubscribe", VS_BINARIES[code], "-in", "in.bench"])}


def vs_ratio_rows(series: dict) -> list[dict]:
    """Per (code, N, ranks): median particle-steps/s of pdem and of the code over their
    launches (each launch: median of its windows), and the pdem/code ratio per interleaved pair
    (round), with its median."""
    rows = []
    for (code, n, ranks), rounds in series.items():
        pd_launch = [statistics.median(w["particle_steps_per_s"] for w in r["pdem"]["windows"])
                     for r in rounds if r.get("pdem") and r["pdem"]["windows"] and r.get("other")]
        ot_launch = [statistics.median(w["particle_steps_per_s"] for w in r["other"]["windows"])
                     for r in rounds if r.get("pdem") and r["pdem"]["windows"] and r.get("other")]
        if not pd_launch:
            continue
        ratios = [a / b for a, b in zip(pd_launch, ot_launch)]
        used = [r for r in rounds if r.get("pdem") and r["pdem"]["windows"] and r.get("other")]
        pd_cpu = statistics.median(statistics.mean(p["cpu"] for p in w["phases_per_rank"]) / w["wall_s"]
                                   for r in used for w in r["pdem"]["windows"])
        ot = [w["cpu_share"] for r in used for w in r["other"]["windows"] if w.get("cpu_share") is not None]
        rows.append({"code": code, "size": n, "ranks": ranks, "pairs": len(ratios),
                     "pdem_launch_pps": pd_launch, "other_launch_pps": ot_launch,
                     "pdem_median": statistics.median(pd_launch),
                     "other_median": statistics.median(ot_launch),
                     "ratios": ratios, "ratio_median": statistics.median(ratios),
                     "pdem_cpu_share": pd_cpu, "other_cpu_share": statistics.median(ot) if ot else None})
    return rows


def vs_table(rows: list[dict]) -> str:
    out = ["| N | ranks | other code | pairs | pdem median particle-steps/s | other median "
           "particle-steps/s | pdem/other per pair | median of ratios | CPU share pdem / other |",
           "|---:|---:|---|---:|---:|---:|---|---:|---|"]
    for r in rows:
        out.append(f"| {r['size']} | {r['ranks']} | {r['code']} | {r['pairs']} | "
                   f"{r['pdem_median']:,.0f} | {r['other_median']:,.0f} | "
                   + ", ".join(f"{x:.2f}" for x in r["ratios"]) + f" | **{r['ratio_median']:.2f}** | "
                   + f"{r['pdem_cpu_share']:.2f} / "
                   + (f"{r['other_cpu_share']:.2f}" if r["other_cpu_share"] is not None else "n/a")
                   + " |")
    return "\n".join(out)


def vs_physics_rows(series: dict) -> list[dict]:
    """Physics check per (code, N): pdem's diagnostics vs the other code's thermo (KE incl.
    rotation, contacts from contact/atom / 2) and the recount of its final dump, at the end of
    the warm-up and at the last step; from the first round on the smallest rank count."""
    rows = []
    seen = set()
    for (code, n, ranks), rounds in sorted(series.items(), key=lambda kv: kv[0][2]):
        if (code, n) in seen:
            continue
        r = next((x for x in rounds if x.get("pdem") and x.get("other")), None)
        if r is None:
            continue
        seen.add((code, n))
        p, o = r["pdem"], r["other"]
        w_end = p["warmup"]
        last = p["warmup"] + p["repeats"] * p["steps"]
        pd_last = p["windows"][-1]
        th = o["thermo"]
        rows.append({
            "code": code, "size": n, "ranks": ranks, "warmup_step": w_end, "last_step": last,
            "pdem_ke_warmup": p["after_warmup"]["total_kinetic_energy"],
            "pdem_contacts_warmup": p["after_warmup"]["contacts"],
            "pdem_wall_warmup": p["after_warmup"]["wall_contacts"],
            "pdem_ke_last": pd_last["total_kinetic_energy"], "pdem_contacts_last": pd_last["contacts"],
            "pdem_wall_last": pd_last["wall_contacts"],
            "other_ke_warmup": th[str(w_end)]["ke"] + th[str(w_end)]["rke"],
            "other_contacts_warmup": th[str(w_end)]["cns"] / 2.0,
            "other_ke_last": th[str(last)]["ke"] + th[str(last)]["rke"],
            "other_contacts_last": th[str(last)]["cns"] / 2.0,
            "other_dump": o["final"],
            "initial_contacts": th["0"]["cns"] / 2.0 if "0" in th else float("nan")})
    return rows


def vs_physics_table(rows: list[dict]) -> str:
    out = ["| N | other code | step | KE pdem [J] | KE other [J] | KE other/pdem | pair contacts "
           "pdem | pair contacts other | difference | wall contacts pdem / other |",
           "|---:|---|---:|---:|---:|---:|---:|---:|---:|---|"]
    for r in rows:
        for when in ("warmup", "last"):
            kp, ko = r[f"pdem_ke_{when}"], r[f"other_ke_{when}"]
            cp, co = r[f"pdem_contacts_{when}"], r[f"other_contacts_{when}"]
            wall = (f"{r['pdem_wall_last']} / {r['other_dump']['wall_contacts']}"
                    if when == "last" else "")
            out.append(f"| {r['size']} | {r['code']} | {r[f'{when}_step']} | {kp:.3e} | {ko:.3e} | "
                       f"{ko / kp:.2f} | {cp:.0f} | {co:.0f} | {100.0 * (co - cp) / cp:+.2f} % | {wall} |")
    return "\n".join(out)


def rms_speed(ke: float, n: int, mass: float) -> float:
    """Energy-equivalent rms speed sqrt(2 KE / (N m)) [m/s] of N spheres of mass m [kg] with
    total kinetic energy KE [J] (translation plus rotation)."""
    return math.sqrt(max(ke, 0.0) * 2.0 / (n * mass))


def vs_check(rows: list[dict], contact_tol: float, speed_tol: float, speed_floor: float,
             wall_tol: float, mass: float) -> list[str]:
    """The stated tolerances, at both compared steps; returns the failures.

    Pair contacts within ``contact_tol`` (fraction) of pdem's, and wall contacts of the final
    dump within ``wall_tol``: a wrong contact law, radius or wall position moves thousands of
    contacts, while the codes' round-off and neighbour-list differences in a bed at rest move a
    few (measured: pairs within 0.07 %, walls within 7 of 1436). Kinetic energy as the bed's
    rms speed sqrt(2 KE / (N m)) (``rms_speed``): within ``speed_tol`` (fraction) of pdem's
    plus ``speed_floor`` [m/s]. A bed in motion must agree in speed to a few per cent; a bed at
    rest carries only a residual jiggle (rms speeds 0.02-0.35 mm/s in the beds benchmarked)
    that the codes' different dashpots damp differently (the total KE of the N = 4000 bed
    differs by up to 5x, i.e. 0.07 mm/s), which the floor absorbs. A factor on the KE itself
    cannot tell the two apart."""
    bad = []
    for r in rows:
        n = r["size"]
        for when in ("warmup", "last"):
            where = f"N = {n} {r['code']} step {r[f'{when}_step']}"
            cp, co = r[f"pdem_contacts_{when}"], r[f"other_contacts_{when}"]
            if abs(co - cp) > contact_tol * cp:
                bad.append(f"{where}: pair contacts {co:.0f} vs pdem {cp:.0f} "
                           f"(> {100 * contact_tol:g} %)")
            vp, vo = (rms_speed(r[f"{c}_ke_{when}"], n, mass) for c in ("pdem", "other"))
            if abs(vo - vp) > speed_tol * vp + speed_floor:
                bad.append(f"{where}: rms speed {vo:.3g} vs pdem {vp:.3g} m/s (KE "
                           f"{r[f'other_ke_{when}']:.3e} vs {r[f'pdem_ke_{when}']:.3e} J; more "
                           f"than {100 * speed_tol:g} % + {speed_floor:g} m/s apart)")
        wp, wo = r["pdem_wall_last"], r["other_dump"]["wall_contacts"]
        if abs(wo - wp) > wall_tol * wp:
            bad.append(f"N = {n} {r['code']} step {r['last_step']}: wall contacts {wo} vs pdem "
                       f"{wp} (> {100 * wall_tol:g} %)")
    return bad


def driver_vs(args) -> int:
    import numpy as np
    codes = [c.strip() for c in args.vs.split(",") if c.strip()]
    for c in codes:
        if c not in VS_CODES:
            raise SystemExit(f"--vs: {c!r} is not one of {VS_CODES}")
    sizes = [int(s) for s in args.sizes.split(",")]
    ranks_list = [int(r) for r in args.ranks.split(",")]
    for n in sizes:
        if not bed_path(n).exists():
            raise SystemExit(f"{bed_path(n)} missing: pour it first (--settle-only)")
    args.dt_vs = float(args.dt.split(",")[0])
    ask = input if sys.stdin.isatty() else None
    still = ensure_codes(codes, args.install, ask)
    if still:
        raise SystemExit("--vs: " + ", ".join(VS_BINARIES[c] for c in still) + " not found; install "
                         "with `apt-get install -y " + " ".join(VS_PACKAGES[c] for c in still)
                         + "` (Debian/Ubuntu) or rerun with --install")
    # reference overlap for the LAMMPS dashpot match: the median pair overlap of the settled bed
    args.delta_ref = {n: bed_contacts(np.load(bed_path(n))["position"], RADIUS, *BEDS[n])["median_overlap"]
                      for n in sizes}
    info = machine_info()
    versions = {c: package_version(VS_PACKAGES[c]) for c in codes}
    series: dict = {}
    for n in sizes:
        steps = args.steps or DEFAULT_STEPS[n]
        wargs = ["--worker", "time", "--size", str(n), "--steps", str(steps),
                 "--repeats", str(args.repeats), "--warmup", str(args.warmup),
                 "--dt", repr(args.dt_vs), "--layout", "sorted"]
        for ranks in ranks_list:
            for k in range(args.rounds):
                # A B (C) A B (C) ...: pdem, then each other code, in every round
                try:
                    pd = _launch(ranks, wargs, timeout=args.timeout)
                except (RuntimeError, subprocess.TimeoutExpired) as exc:
                    print(f"pdem N = {n} ranks {ranks}: failed: {exc}", flush=True)
                    pd = None
                if pd is not None:
                    print(f"N = {n} ranks {ranks} round {k + 1}: pdem "
                          f"{statistics.median(w['particle_steps_per_s'] for w in pd['windows']):,.0f}"
                          " particle-steps/s", flush=True)
                for code in codes:
                    try:
                        other = vs_run(code, n, ranks, args, tag=str(k + 1))
                    except (RuntimeError, subprocess.TimeoutExpired, OSError) as exc:
                        print(f"{code} N = {n} ranks {ranks}: failed: {exc}", flush=True)
                        other = None
                    if other is not None:
                        print(f"N = {n} ranks {ranks} round {k + 1}: {code} "
                              f"{statistics.median(w['particle_steps_per_s'] for w in other['windows']):,.0f}"
                              " particle-steps/s", flush=True)
                    series.setdefault((code, n, ranks), []).append({"pdem": pd, "other": other})
    rows = vs_ratio_rows(series)
    phys = vs_physics_rows(series)
    bad = vs_check(phys, args.contact_tol, args.speed_tol, args.speed_floor, args.wall_tol,
                   model_constants()["mass"])
    command = "python scripts/bench.py " + shlex.join(sys.argv[1:])
    print()
    print(vs_table(rows))
    print()
    print(vs_physics_table(phys))
    print("\nphysics check: " + ("all within tolerance" if not bad else "; ".join(bad)))
    if args.json:
        Path(args.json).write_text(json.dumps({
            "command": command, "machine": info, "versions": versions,
            "delta_ref": args.delta_ref, "rows": rows, "physics": phys, "failures": bad,
            "series": [{"code": c, "size": n, "ranks": r, "rounds": v}
                       for (c, n, r), v in series.items()]}, indent=1))
    if args.update_benchmarks:
        update_vs_section(render_vs(rows, phys, bad, info, versions, command, args))
        print(f"updated {BENCHMARKS_MD}")
    return 0 if rows else 1


VS_BEGIN, VS_END = "<!-- bench:vs:begin -->", "<!-- bench:vs:end -->"
VS_HEADING = "## pdem vs LIGGGHTS and LAMMPS"


def render_vs(rows, phys, bad, info, versions, command, args) -> str:
    date = _dt.datetime.now().astimezone().strftime("%Y-%m-%d %H:%M %Z")
    k = model_constants()
    lines = [VS_BEGIN, "", f"Produced by `{command}` on {date}.", "",
             f"Machine: {info['cpu']}, {info['cores']} cores (shared; load average at start "
             f"{info['loadavg'][0]:.2f}); pdem at git {info['git']}"
             + (" with uncommitted changes in pdem/ or decomposition/" if info["dirty"] else "")
             + f" (sources sha1 {info['source_sha1']}), Python {info['python']}, Numba "
             f"{info['numba']}; " + ", ".join(f"{c} {v} (Debian package `{VS_PACKAGES[c]}`)"
                                              for c, v in versions.items()) + ".", "",
             f"Each row: {max(r['pairs'] for r in rows) if rows else 0} interleaved pairs of "
             "launches (pdem, then the other code(s), repeated); per launch the median of its "
             "timed windows; the ratio is taken per pair and its median reported. pdem: "
             "`run_simulation` windows (diagnostics every 100 steps); LIGGGHTS/LAMMPS: their "
             "`Loop time` per `run` (thermo with KE, rotational KE and contact count every 100 "
             "steps). Same bed, zero initial velocities, same warm-up "
             f"({args.warmup} steps) and window lengths, dt = {args.dt_vs:g} s, skin {SKIN:g} m.", "",
             vs_table(rows), "",
             "CPU share: CPU seconds / wall seconds of a timed window per rank (median; pdem from "
             "`time.process_time`, LAMMPS from its `% CPU use` line, LIGGGHTS prints none): "
             "below 1 means the window shared its core with other processes.", "",
             "Physics check (the first pair of each row on the smallest rank count; KE includes "
             "rotation; pair contacts: pdem `sim.diagnostics()` vs the other code's "
             "`compute contact/atom` sum / 2; wall contacts of the other code recounted from its "
             "final dump, distance to a plane < R):", "",
             vs_physics_table(phys), "",
             f"Stated tolerance: pair contacts within {100 * args.contact_tol:g} % of pdem's, "
             f"wall contacts within {100 * args.wall_tol:g} %, and the rms speed sqrt(2 KE / "
             f"(N m)) within {100 * args.speed_tol:g} % + {args.speed_floor:g} m/s of pdem's, "
             "at both steps: "
             + ("**met**." if not bad else "**not met**: " + "; ".join(bad) + "."), "",
             "LAMMPS coefficients (`pair_style gran/hertz/history Kn Kt gamma_n gamma_t xmu 1 "
             "limit_damping`, `fix wall/gran hertz/history ...`): Kn = 4/3 E*, Kt = 8 G* (exact "
             "Hertz/Mindlin stiffness at every overlap); gamma_n, gamma_t matched to pdem's dashpot "
             f"(zeta = {k['zeta']:.4f}) at the bed's median pair overlap "
             + ", ".join(f"{d:.3g} m (N = {n})" for n, d in args.delta_ref.items()) + ".", ""]
    lines.append(VS_END)
    return "\n".join(lines)


def update_vs_section(section: str) -> None:
    text = BENCHMARKS_MD.read_text() if BENCHMARKS_MD.exists() else "# pdem benchmarks\n"
    if VS_BEGIN in text and VS_END in text:
        pre, rest = text.split(VS_BEGIN, 1)
        BENCHMARKS_MD.write_text(pre + section + rest.split(VS_END, 1)[1])
        return
    block = f"{VS_HEADING}\n\n{section}\n\n"
    anchor = "## Notes and caveats"
    if anchor in text:
        pre, post = text.split(anchor, 1)
        BENCHMARKS_MD.write_text(pre + block + anchor + post)
    else:
        BENCHMARKS_MD.write_text(text.rstrip() + "\n\n" + block)


# ------------------------------------------------------------------------------------ driver
def _launch(ranks: int, worker_args: list[str], timeout: float) -> dict:
    script = [sys.executable, str(Path(__file__).resolve())] + worker_args
    cmd = script if ranks == 1 else [str(MPIEXEC), "-n", str(ranks)] + script
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, cwd=REPO)
    for line in proc.stdout.splitlines()[::-1]:
        if line.startswith("BENCH_JSON "):
            return json.loads(line[len("BENCH_JSON "):])
    raise RuntimeError(f"{shlex.join(cmd)} failed (exit {proc.returncode}):\n"
                       f"{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}")


def ensure_bed(n: int, args) -> dict:
    import numpy as np
    if bed_path(n).exists() and not args.resettle:
        return json.loads(str(np.load(bed_path(n))["meta"]))
    ranks = args.settle_ranks
    print(f"pouring bed N = {n} on {ranks} rank(s) at dt = {POUR_DT:g} s ...", flush=True)
    wargs = ["--worker", "settle", "--size", str(n), "--settle-ke", repr(args.settle_ke),
             "--settle-min", repr(args.settle_min), "--settle-max", repr(args.settle_max),
             "--settle-check", repr(args.settle_check)]
    script = [sys.executable, str(Path(__file__).resolve())] + wargs
    cmd = script if ranks == 1 else [str(MPIEXEC), "-n", str(ranks)] + script
    proc = subprocess.run(cmd, stdout=subprocess.PIPE, text=True, cwd=REPO)  # progress on stderr
    for line in proc.stdout.splitlines()[::-1]:
        if line.startswith("BENCH_JSON "):
            meta = json.loads(line[len("BENCH_JSON "):])
            print(f"  settled: {meta['status']} at t = {meta['time']:.3f} s, max KE "
                  f"{meta['max_kinetic_energy']:.2e} J, bed height {meta['bed_height']:.3f} m, "
                  f"{meta['wall_seconds']:.0f} s wall", flush=True)
            return meta
    raise RuntimeError(f"pouring N = {n} failed (exit {proc.returncode})")


_COMPILE_CODE = r"""
import sys
sys.path.insert(0, {scripts!r})
from bench import scene_text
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
    code = _COMPILE_CODE.format(scripts=str(Path(__file__).resolve().parent))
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


def summarize(r: dict) -> dict:
    w = r["windows"]
    if not w:
        return {"median_pps": float("nan")}
    pps = [x["particle_steps_per_s"] for x in w]
    walls = [x["wall_s"] for x in w]
    n = w[-1]["particles"]
    # phases: mean over ranks, then median over windows, as % of the window wall time
    share = {}
    for k in PHASES:
        vals = [statistics.mean(p[k] for p in x["phases_per_rank"]) / x["wall_s"] for x in w]
        share[k] = 100.0 * statistics.median(vals)
    share["other"] = 100.0 - sum(share.values())
    # CPU share: this process's CPU seconds / window wall seconds (mean over ranks): 1.0 when
    # every rank had its core for the whole window (MPICH busy-polls while waiting, so a rank
    # waiting for a peer still counts as busy); well below 1 means other processes took cores
    cpu_share = statistics.median(statistics.mean(p.get("cpu", float("nan")) for p in x["phases_per_rank"])
                                  / x["wall_s"] for x in w)
    pps_cpu = statistics.median(x["particles"] * r["steps"] / max(p.get("cpu", float("nan")) for p in x["phases_per_rank"])
                                for x in w)
    peak = [x["peak_mb"] for x in r["rss_per_rank"]]
    base = [x["base_mb"] for x in r["rss_per_rank"]]
    return {"median_pps": statistics.median(pps), "min_pps": min(pps), "max_pps": max(pps),
            "median_step_ms": 1e3 * statistics.median(walls) / r["steps"],
            "contacts_per_particle": statistics.median(2.0 * x["contacts"] / n for x in w),
            "wall_contacts_per_particle": statistics.median(x["wall_contacts"] / n for x in w),
            "rebuilds_per_1000": 1000.0 * statistics.median(x["rebuilds"] for x in w) / r["steps"],
            "max_ke": max(x["max_kinetic_energy"] for x in w),
            "imbalance": statistics.median(x["imbalance"] for x in w),
            "phases_pct": share, "cpu_share": cpu_share, "pps_per_cpu_s": pps_cpu, "peak_rss_mb_max": max(peak), "peak_rss_mb_sum": sum(peak),
            "rss_bytes_per_particle": (sum(peak) - sum(base)) * 1024 * 1024 / n}


def machine_info() -> dict:
    model = platform.processor()
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True).stdout
        for line in out.splitlines():
            if line.startswith("Model name:"):
                model = line.split(":", 1)[1].strip()
    except OSError:
        pass
    try:
        head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                              text=True, cwd=REPO).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--", "pdem", "decomposition"],
                               capture_output=True, text=True, cwd=REPO).stdout.strip()
    except OSError:
        head, dirty = "?", ""
    import hashlib
    digest = hashlib.sha1()
    for f in sorted(list((REPO / "pdem").rglob("*.py")) + list((REPO / "decomposition").rglob("*.py"))):
        digest.update(str(f.relative_to(REPO)).encode() + b"\0" + f.read_bytes())
    import numba, numpy
    return {"source_sha1": digest.hexdigest()[:12],"cpu": model, "cores": os.cpu_count(), "python": platform.python_version(),
            "numpy": numpy.__version__, "numba": numba.__version__, "git": head,
            "dirty": bool(dirty), "dirty_files": dirty.splitlines()[:10],
            "loadavg": os.getloadavg()}


def table(results: list[dict]) -> str:
    rows = ["| N | ranks | dt [s] | layout | steps x windows | median particle-steps/s (min-max) | "
            "ms/step | parallel eff. | contacts/particle (pair) | wall contacts/particle | "
            "rebuilds/1000 steps | CPU share | peak RSS/rank [MB] | RSS/particle [B] |",
            "|---:|---:|---:|---|---|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in results:
        s = r["summary"]
        if not r["windows"]:
            rows.append(f"| {r['size']} | {r['ranks']} | {r['dt']:g} | {r['layout']} | "
                        f"{r['steps']} x 0 | {r['status'][:80]} | | | | | | | | |")
            continue
        eff = f"{r['efficiency']:.2f}" if r.get("efficiency") is not None else "-"
        note = "" if r["status"] == "ok" else f" ({r['status'][:60]}...)"
        rows.append(
            f"| {r['size']} | {r['ranks']} | {r['dt']:g} | {r['layout']} | {r['steps']} x {len(r['windows'])} | "
            f"{s['median_pps']:,.0f} ({s['min_pps']:,.0f}-{s['max_pps']:,.0f}){note} | "
            f"{s['median_step_ms']:.2f} | {eff} | {s['contacts_per_particle']:.2f} | "
            f"{s['wall_contacts_per_particle']:.3f} | {s['rebuilds_per_1000']:.0f} | "
            f"{s['cpu_share']:.2f} | "
            f"{s['peak_rss_mb_max']:.0f} | {s['rss_bytes_per_particle']:,.0f} |")
    return "\n".join(rows)


def phase_table(results: list[dict]) -> str:
    cols = PHASES + ("other",)
    rows = ["| N | ranks | dt [s] | layout | " + " | ".join(cols) + " |",
            "|---:|---:|---:|---|" + "---:|" * len(cols)]
    for r in results:
        if not r["windows"]:
            continue
        p = r["summary"]["phases_pct"]
        rows.append(f"| {r['size']} | {r['ranks']} | {r['dt']:g} | {r['layout']} | "
                    + " | ".join(f"{p[c]:.1f}" for c in cols) + " |")
    return "\n".join(rows)


def render(results, compile_info, beds, info, command, probes=()) -> str:
    date = _dt.datetime.now().astimezone().strftime("%Y-%m-%d %H:%M %Z")
    lines = [BEGIN, "", f"Produced by `{command}` on {date}.", "",
             f"Machine: {info['cpu']}, {info['cores']} cores (shared; load average at start "
             f"{info['loadavg'][0]:.2f}); Python {info['python']}, NumPy {info['numpy']}, "
             f"Numba {info['numba']}; pdem at git {info['git']}"
             + (" with uncommitted changes in pdem/ or decomposition/" if info["dirty"] else "")
             + f" (sha1 of pdem/ and decomposition/ sources: {info['source_sha1']}).", "",
             "Method: settled bed loaded from `bench-cache/bed_<N>.npz` (zero velocities, no "
             "springs), warm-up, then timed windows of `run_simulation` (no file output; "
             "diagnostics every 100 steps); median over windows; efficiency = throughput(R ranks) "
             "/ (R x throughput(1 rank)) from this same invocation.", "",
             table(results), "",
             "Share of the window wall time per `Simulation.timers` phase [%] (mean over ranks, "
             "median over windows; `ghosts` includes the per-step rebuild/overlap allreduce, so "
             "on 2 ranks it also holds the wait for the slower rank; `other` is loop overhead "
             "outside the timers):", "",
             phase_table(results), ""]
    # marginal memory: RSS difference between two bed sizes on 1 rank (removes the ~150 MB of
    # Python, NumPy, Numba/LLVM that the per-particle column above includes)
    one = {}
    for r in results:
        if r["ranks"] == 1 and r["windows"]:
            one.setdefault(r["size"], r["summary"]["peak_rss_mb_max"])
    if len(one) >= 2:
        (n0, m0), (n1, m1) = sorted(one.items())[0], sorted(one.items())[-1]
        lines += [f"Marginal peak RSS on 1 rank between N = {n0} and N = {n1}: "
                  f"{(m1 - m0) * 1024 * 1024 / (n1 - n0):,.0f} bytes per particle "
                  f"({m0:.0f} MB -> {m1:.0f} MB).", ""]
    if beds:
        lines += ["Beds (poured at dt = 5e-6 s, cached):", "",
                  "| N | box [m] | poured on ranks | settled at t [s] | status | max KE [J] | "
                  "bed height [m] | pour wall time [s] |", "|---:|---|---:|---:|---|---:|---:|---:|"]
        for n, m in sorted(beds.items()):
            lx, ly = BEDS[n]
            lines.append(f"| {n} | {lx} x {ly} x {BOX_HEIGHT} | {m['ranks']} | {m['time']:.3f} | "
                         f"{m['status']} | {m['max_kinetic_energy']:.2e} | {m['bed_height']:.3f} | "
                         f"{m['wall_seconds']:.0f} |")
        lines.append("")
    if probes:
        lines += ["Stability probes (settled bed, zero initial velocities, energy monitor and "
                  "overlap check on; largest particle kinetic energy sampled every 0.005 s):", "",
                  "| N | dt [s] | simulated [s] | ranks | result | max particle KE: first / "
                  "largest / last [J] | rebuilds |", "|---:|---:|---:|---:|---|---|---:|"]
        for pr in probes:
            ke = [x[1] for x in pr["series"]] or [float("nan")]
            lines.append(f"| {pr['size']} | {pr['dt']:g} | {pr['probe_s']:g} | {pr['ranks']} | "
                         f"{pr['status'][:120]} | {ke[0]:.2e} / {max(ke):.2e} / {ke[-1]:.2e} | "
                         f"{pr['rebuilds']} |")
        lines.append("")
    if compile_info:
        c = compile_info
        lines += ["Whole-process times of a tiny run (200 spheres, build + 2 steps + gather): "
                  f"imports only {c['import_s']:.2f} s; cold Numba compile (empty "
                  f"`NUMBA_CACHE_DIR`) {c['cold_s']:.1f} s; warm cache load {c['warm_s']:.2f} s "
                  "(min of 2).", ""]
    lines.append(END)
    return "\n".join(lines)


def update_benchmarks(section: str) -> None:
    if BENCHMARKS_MD.exists():
        text = BENCHMARKS_MD.read_text()
        if BEGIN in text and END in text:
            pre, rest = text.split(BEGIN, 1)
            post = rest.split(END, 1)[1]
            BENCHMARKS_MD.write_text(pre + section + post)
            return
        BENCHMARKS_MD.write_text(text.rstrip() + "\n\n## Results\n\n" + section + "\n")
    else:
        BENCHMARKS_MD.write_text("# pdem benchmarks\n\n## Results\n\n" + section + "\n")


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
        wargs = ["--worker", "time", "--size", str(n), "--steps", str(steps),
                 "--repeats", str(args.repeats), "--warmup", str(args.warmup),
                 "--dt", repr(dt), "--layout", layout]
        # rounds: the rank counts alternate (1, 2, 1, 2, ...) so that slow drifts of the
        # machine's load hit both alike; windows of all rounds are pooled
        runs = {ranks: [] for ranks in ranks_list}
        for _ in range(args.rounds):
            for ranks in ranks_list:
                try:
                    runs[ranks].append(_launch(ranks, wargs, timeout=args.timeout))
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
                pr = _launch(max(ranks_list), ["--worker", "probe", "--size", str(n), "--dt", repr(dt),
                                               "--probe", repr(args.probe), "--layout", layouts[0]],
                             timeout=args.timeout)
                probes.append(pr)
                ke = [x[1] for x in pr["series"]]
                print(f"probe N = {n} dt {dt:g}: {pr['status'][:200]}; {pr['steps']} steps, "
                      f"max particle KE first/max/last {ke[0]:.2e}/{max(ke):.2e}/{ke[-1]:.2e} J"
                      if ke else f"probe N = {n} dt {dt:g}: {pr['status'][:300]}", flush=True)
    compile_info = None if args.no_compile else compile_times()
    command = "python scripts/bench.py " + shlex.join(sys.argv[1:])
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


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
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
    p.add_argument("--worker", choices=("settle", "time", "probe"), help=argparse.SUPPRESS)
    p.add_argument("--size", type=int, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    # per core: no helper threads in any code or worker (inherited by the launched workers and
    # by LIGGGHTS/LAMMPS; set here, the driver's own NumPy has already started its pool, but it
    # does no linear algebra)
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
        os.environ[var] = "1"
    if args.worker == "settle":
        return worker_settle(args)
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


if __name__ == "__main__":
    sys.exit(main())
