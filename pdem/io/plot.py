"""Kinetic-energy calibration plot from diagnostics CSV logs (matplotlib, Agg backend)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pdem.io.csvlog import read_diagnostics

__all__ = ["plot_kinetic_energy"]


def _import_pyplot():
    try:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
    except ImportError as exc:
        raise RuntimeError(
            "plot_kinetic_energy needs matplotlib (pip install matplotlib)"
        ) from exc

    return Figure, FigureCanvasAgg


def plot_kinetic_energy(
    runs: list[tuple[str, Path]],
    out_png: Path,
    time_col: str = "time",
    max_col: str = "ke_max",
    total_col: str | None = "ke_total",
    title: str = "Kinetic energy vs time",
    dpi: int = 150,
) -> Path:
    """Plot maximum particle kinetic energy [J] vs time [s] (log y) for several runs; save a PNG.

    The settling/calibration monitor of Gemeli et al. (2023), Fig. 2: the top
    panel shows ``max_col`` (largest single-particle kinetic energy) on a log
    axis, the bottom panel ``total_col`` (total kinetic energy), both against
    ``time_col``; one colour per run, with a legend. ``runs`` is a list of
    ``(label, diagnostics_csv_path)``; the CSVs are read with
    :func:`pdem.io.csvlog.read_diagnostics`. ``total_col=None`` (or a run
    lacking that column) drops that curve; if no run has it, only one panel is
    drawn. Non-positive energies are not shown on the log axes. Uses a
    stand-alone Agg canvas (no display, global pyplot state untouched).
    Raises RuntimeError if matplotlib is not installed, KeyError if a CSV has
    no ``time_col``/``max_col``. Returns ``out_png``.
    """
    Figure, FigureCanvasAgg = _import_pyplot()
    out_png = Path(out_png)
    data = []
    for label, path in runs:
        d = read_diagnostics(Path(path))
        for col in (time_col, max_col):
            if col not in d:
                raise KeyError(f"{path}: no column {col!r} (has {sorted(d)})")
        data.append((str(label), d))
    has_total = total_col is not None and any(total_col in d for _, d in data)

    fig = Figure(figsize=(7.0, 6.5 if has_total else 4.0))
    FigureCanvasAgg(fig)
    if has_total:
        ax_max, ax_tot = fig.subplots(2, 1, sharex=True)
    else:
        ax_max, ax_tot = fig.subplots(1, 1), None

    def _pos(y):
        y = np.asarray(y, dtype=float)
        return np.where(y > 0, y, np.nan)

    for i, (label, d) in enumerate(data):
        colour = f"C{i % 10}"
        ax_max.plot(d[time_col], _pos(d[max_col]), color=colour, label=label)
        if ax_tot is not None and total_col in d:
            ax_tot.plot(d[time_col], _pos(d[total_col]), color=colour, linestyle="--", label=label)

    ax_max.set_yscale("log")
    ax_max.set_ylabel("max particle kinetic energy [J]")
    ax_max.set_title(title)
    ax_max.grid(True, which="both", alpha=0.3)
    if data:
        ax_max.legend(loc="best", fontsize="small")
    if ax_tot is not None:
        ax_tot.set_yscale("log")
        ax_tot.set_ylabel("total kinetic energy [J]")
        ax_tot.grid(True, which="both", alpha=0.3)
        ax_tot.set_xlabel("time [s]")
        if data:
            ax_tot.legend(loc="best", fontsize="small")
    else:
        ax_max.set_xlabel("time [s]")
    fig.tight_layout()
    out_png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_png, dpi=dpi)
    return out_png
