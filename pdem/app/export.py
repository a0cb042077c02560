"""``python -m pdem export RUN_DIR [--step N | --time T] --format lammps-data|csv FILE``: one
frame of a run (its ``particles.h5``) as a packing another code, or pdem itself
(``[[particles]] file = ...``), starts from.

``lammps-data``: a ``read_data`` file for ``atom_style sphere`` (LIGGGHTS: ``granular``):
atom ids = pdem ids + 1, atom types = material index + 1, diameter = 2 R, density = m /
(4/3 pi R^3), positions and the Velocities section (v, omega) exactly (``repr`` of every
double). The box is the run's domain when its ``checkpoint.h5`` gives it (with the material
names in the title line), else the particles' bounding box grown by the largest radius.
``csv``: the columns ``id, type, x, y, z, radius, vx, vy, vz, wx, wy, wz`` (pdem ids, material
indices). The frame: the one of ``--step``, else the one nearest ``--time``, else the last.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from pdem.app.errors import EXIT_OK, UsageError

FORMATS = ("lammps-data", "csv")


def add_arguments(p) -> None:
    p.add_argument("run_dir", type=Path, metavar="RUN_DIR",
                   help="a run's output folder (holding particles.h5) or the particles.h5")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--step", type=int, default=None, help="the frame of this step")
    g.add_argument("--time", type=float, default=None,
                   help="the frame nearest this simulated time [s] (default: the last frame)")
    p.add_argument("--format", required=True, choices=FORMATS,
                   help="lammps-data (LAMMPS/LIGGGHTS read_data, atom_style sphere/granular) "
                        "or csv (named columns)")
    p.add_argument("file", type=Path, metavar="FILE", help="the file to write")


def _run_scene(run_dir: Path):
    """(domain lo, hi, material names) from the run's checkpoint, or None."""
    from pdem.io import CheckpointError, read_checkpoint
    ck = run_dir / "checkpoint.h5" if run_dir.is_dir() else run_dir.parent / "checkpoint.h5"
    if not ck.is_file():
        return None
    try:
        resolved = read_checkpoint(ck).scene_resolved
        return (resolved["domain"]["lo"], resolved["domain"]["hi"],
                [m["name"] for m in resolved["materials"]])
    except (CheckpointError, KeyError, TypeError):
        return None


def main(args, out, comm_factory) -> int:
    """Write the chosen frame of ``args.run_dir`` to ``args.file``; returns the exit status."""
    from pdem.io.packing import (PackingError, read_pdem_frame, write_csv_packing,
                                 write_lammps_data)
    if args.step is not None and args.step < 0:
        raise UsageError(f"--step = {args.step}: must be >= 0")
    if args.time is not None and not (math.isfinite(args.time) and args.time >= 0):
        raise UsageError(f"--time = {args.time}: must be a finite time >= 0 [s]")
    try:
        frame = read_pdem_frame(args.run_dir, step=args.step, time=args.time)
    except PackingError as exc:
        raise UsageError(f"export: {exc}") from None
    n = len(frame["id"])
    try:
        if args.format == "csv":
            write_csv_packing(args.file, {k: frame[k] for k in
                                          ("id", "type", "position", "radius", "velocity",
                                           "omega")})
        else:
            known = _run_scene(args.run_dir)
            rad = frame["radius"]
            if known is not None:
                lo, hi, names = known
                ntypes = len(names)
                legend = "; atom types: " + ", ".join(f"{k + 1} = {m}" for k, m in
                                                      enumerate(names))
            else:
                pos = frame["position"]
                pad = float(rad.max(initial=0.0))
                lo = (pos.min(axis=0) - pad).tolist() if n else [0.0] * 3
                hi = (pos.max(axis=0) + pad).tolist() if n else [1.0] * 3
                ntypes, legend = int(frame["type"].max(initial=0)) + 1, ""
            write_lammps_data(
                args.file,
                {"id": frame["id"] + 1, "type": frame["type"] + 1, "radius": rad,
                 "density": frame["mass"] / (4.0 / 3.0 * np.pi * rad ** 3),
                 "position": frame["position"], "velocity": frame["velocity"],
                 "omega": frame["omega"]},
                lo, hi, atom_types=ntypes,
                title=f"pdem export of {args.run_dir}, step {frame['step']}, t = "
                      f"{frame['time']!r} s, SI units{legend}")
    except OSError as exc:
        raise UsageError(f"export: {args.file}: cannot write: {exc.strerror or exc}") from None
    out(f"wrote {args.file}: {n} particles of step {frame['step']} (t = {frame['time']:.6g} s) "
        f"as {args.format}")
    return EXIT_OK
