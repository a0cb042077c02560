"""``python -m pdem plot DIR [DIR ...] [--out PNG] [--labels ...]``: redraw kinetic_energy.png.

Reads ``DIR/diagnostics.csv`` of each run folder (a CSV file may be given instead of a folder)
and draws the calibration monitor (maximum particle kinetic energy, log scale, above the total
kinetic energy, both against simulated time) with one colour per run, so several runs (other
stiffness reductions, time steps, a restarted run next to the original) can be compared in
one picture. Output: ``--out``, or ``DIR/kinetic_energy.png`` for a single folder, or
``kinetic_energy.png`` in the current folder for several. Serial; no MPI.
"""
from __future__ import annotations

import argparse
from pathlib import Path

MAX_COL = "max_kinetic_energy"
TOTAL_COL = "total_kinetic_energy"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("runs", nargs="+", type=Path, metavar="DIR",
                        help="run folder(s) holding diagnostics.csv (or the CSV files)")
    parser.add_argument("--out", type=Path, default=None,
                        help="PNG to write (default DIR/kinetic_energy.png for one run, "
                             "./kinetic_energy.png for several)")
    parser.add_argument("--labels", nargs="+", default=None, metavar="LABEL",
                        help="legend label per run (default: the folder names)")
    parser.add_argument("--title", default="Kinetic energy vs time", help="plot title")


def _csv_of(path: Path) -> Path:
    return path if path.suffix.lower() == ".csv" else path / "diagnostics.csv"


def _default_labels(runs: list[Path]) -> list[str]:
    names = [(r.parent if r.suffix.lower() == ".csv" else r).resolve().name or str(r) for r in runs]
    if len(set(names)) == len(names):
        return names
    return [str(r) for r in runs]  # folder names clash: show the paths as given


def main(args, out, comm_factory) -> int:
    from pdem.app.errors import EXIT_OK, UsageError
    from pdem.io import plot_kinetic_energy, read_diagnostics

    runs = list(args.runs)
    labels = args.labels if args.labels is not None else _default_labels(runs)
    if len(labels) != len(runs):
        raise UsageError(f"--labels: {len(labels)} label(s) for {len(runs)} run(s); give one "
                         "label per run folder")
    entries = []
    for label, run in zip(labels, runs):
        csv = _csv_of(run)
        if not csv.is_file():
            raise UsageError(f"{run}: no {csv.name} there (give a pdem run folder, the --out of "
                             "`python -m pdem run`, or its diagnostics.csv)")
        cols = read_diagnostics(csv)
        for col in ("time", MAX_COL):
            if col not in cols:
                raise UsageError(f"{csv}: not a pdem diagnostics log (no column {col!r})")
        entries.append((label, csv))
    if args.out is not None:
        png = args.out
    elif len(runs) == 1:
        png = _csv_of(runs[0]).parent / "kinetic_energy.png"
    else:
        png = Path("kinetic_energy.png")
    if png.suffix.lower() != ".png":
        raise UsageError(f"--out {png}: must be a .png file")
    plot_kinetic_energy(entries, png, max_col=MAX_COL, total_col=TOTAL_COL, title=args.title)
    out(f"wrote {png} ({len(entries)} run(s): {', '.join(labels)})")
    return EXIT_OK
