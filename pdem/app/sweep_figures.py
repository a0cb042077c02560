"""The sweep's pictures (PNG, matplotlib's Agg canvas, no display needed).

* ``sweep.png``: cost (scene wall time) against the restitution error of the impacts, the
  Pareto front dashed (:func:`plot`);
* ``angle.png``: the angle of repose of every setting, mean with its 95 % interval over the
  seeds as error bars, against the wall time of one member (:func:`plot_angle`);
* ``pareto.png``: the cost-accuracy front of the pile: wall time against |angle - reference|
  with the Welch 95 % half-width as error bars (:func:`plot_pareto`);
* ``kinetic_energy.png``: the paper's Figure 2 (largest particle kinetic energy against time) of
  every setting overlaid: the median over the seeds as a line and the band from the smallest
  to the largest seed's value at each diagnostics time (:func:`plot_kinetic_energy`);
* ``piles.png``: a side view (long axis against height) of seed 0's last frame of every
  setting, every sphere to scale (:func:`plot_piles`).

Log axes get plain tick labels (``3``, ``30``, not ``3x10^0``), and on an axis spanning less
than about 1.5 decades only the 2 and 5 minor ticks are labelled, so labels never touch.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from pdem.analysis.piles import frame_index, pile_geometry, read_frame
from pdem.analysis.tradeoff import is_nan, pareto_front
from pdem.io import read_diagnostics

__all__ = ["legible_log_axis", "plot", "plot_angle", "plot_pareto", "kinetic_energy_bands",
           "plot_kinetic_energy", "plot_piles"]

MARKERS = "osD^v<>p*h"


def figure(width: float, height: float, layout=None):
    """A matplotlib Figure of ``width`` x ``height`` inches on the Agg canvas (no display)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    fig = Figure(figsize=(width, height), layout=layout)
    FigureCanvasAgg(fig)
    return fig


def _axes(width: float, height: float):
    """A figure of ``width`` x ``height`` inches with one axes: ``(fig, ax)``."""
    fig = figure(width, height)
    return fig, fig.add_subplot(1, 1, 1)


def _save(fig, path: Path) -> bool:
    fig.tight_layout()
    fig.savefig(str(path), dpi=120)
    return True


def _finish(fig, ax, path: Path, *, log: str, xlabel: str, ylabel: str, title: str,
            legend_size: int = 8) -> bool:
    """Log scale on the axes named in ``log`` ("x", "y" or "xy"), labels, title, grid and
    legend, legible log ticks, then save ``fig`` as ``path`` (PNG, 120 dpi)."""
    for name in log:
        getattr(ax, f"set_{name}scale")("log")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=legend_size)
    for name in log:
        legible_log_axis(getattr(ax, f"{name}axis"))
    return _save(fig, path)


def _plain(value, _pos=None) -> str:
    return f"{value:g}"


def legible_log_axis(axis) -> None:
    """Plain labels on a log axis; minor labels only at 2 and 5, and only on a short axis."""
    from matplotlib.ticker import FuncFormatter, LogLocator, NullFormatter
    lo, hi = sorted(abs(v) for v in axis.get_view_interval())
    axis.set_major_locator(LogLocator(base=10.0))
    axis.set_major_formatter(FuncFormatter(_plain))
    if lo > 0 and hi / lo < 10 ** 1.5:
        axis.set_minor_locator(LogLocator(base=10.0, subs=(2.0, 5.0)))
        axis.set_minor_formatter(FuncFormatter(_plain))
    else:
        axis.set_minor_formatter(NullFormatter())


def _label(r) -> str:
    return f"R {r['reduction']:g}, dt {r['dt']:.3g} s"


def _run(rows):
    return [r for r in rows if r.get("_members")]


def plot(rows: list, path: Path) -> bool:
    """``sweep.png``: scene wall time (or steps per simulated second) against the restitution
    error, one marker per reduction, the Pareto front dashed."""
    fig, ax = _axes(7.5, 5.0)
    floor = 1e-5
    timed = any(not is_nan(r["wall_seconds"]) for r in rows)
    rows = [dict(r, _cost=(r["wall_seconds"] if timed else 1.0 / r["dt"])) for r in rows]
    ok = [r for r in rows if r["stable"] and not is_nan(r["_cost"])
          and not is_nan(r["restitution_error"])]
    top = max([max(r["restitution_error"], floor) for r in ok] + [1e-2]) * 3
    for k, red in enumerate(sorted({r["reduction"] for r in rows})):
        sel = [r for r in ok if r["reduction"] == red]
        ax.scatter([r["_cost"] for r in sel], [max(r["restitution_error"], floor) for r in sel],
                   marker=MARKERS[k % len(MARKERS)], label=f"reduction {red:g}", zorder=3)
        for r in sel:
            ax.annotate(f"{r['dt_fraction']:.2g} t_R", (r["_cost"],
                        max(r["restitution_error"], floor)), textcoords="offset points",
                        xytext=(4, 4), fontsize=7)
    stopped = [r for r in ok if not r["impacts_stable"]]
    if stopped:
        ax.scatter([r["_cost"] for r in stopped],
                   [max(r["restitution_error"], floor) for r in stopped], s=120,
                   facecolors="none", edgecolors="red", label="impacts stopped by monitor", zorder=4)
    bad = [r for r in rows if not r["stable"] and not is_nan(r["_cost"])]
    if bad:
        ax.scatter([max(r["_cost"], 1e-3) for r in bad], [top] * len(bad), marker="x",
                   color="red", label="unstable (stopped)", zorder=3)
    good = [r for r in ok if r["impacts_stable"]]
    if good:
        pts = [(r["_cost"], max(r["restitution_error"], floor)) for r in good]
        front = pareto_front(pts)
        fx = [pts[i][0] for i in front]
        fy = [pts[i][1] for i in front]
        ax.step(fx, fy, where="post", color="k", lw=1, ls="--", label="Pareto front", zorder=2)
    return _finish(fig, ax, path, log="xy",
                   xlabel=("cost: wall time of the scene run [s]" if timed
                           else "cost: steps per simulated second (scene not run)"),
                   ylabel="restitution error (worst of pp / pw impacts)",
                   title="pdem sweep: cost against error")


def plot_angle(rows: list, path: Path) -> bool:
    """``angle.png`` (see the module docstring); False when no setting measured an angle."""
    sel = [r for r in _run(rows) if not is_nan(r.get("angle_of_repose_mean"))
           and not is_nan(r.get("wall_seconds_mean"))]
    if not sel:
        return False
    fig, ax = _axes(7.5, 5.0)
    for k, red in enumerate(sorted({r["reduction"] for r in sel})):
        sub = [r for r in sel if r["reduction"] == red]
        err = [0.0 if is_nan(r["angle_of_repose_ci95"]) else r["angle_of_repose_ci95"] for r in sub]
        ax.errorbar([r["wall_seconds_mean"] for r in sub], [r["angle_of_repose_mean"] for r in sub],
                    yerr=err, fmt=MARKERS[k % len(MARKERS)], capsize=4, label=f"reduction {red:g}")
        for r in sub:
            ax.annotate(f"{r['dt_fraction']:.2g} t_R", (r["wall_seconds_mean"],
                        r["angle_of_repose_mean"]), textcoords="offset points", xytext=(5, 5),
                        fontsize=7)
    return _finish(fig, ax, path, log="x",
                   xlabel="wall time of one member [s] (mean over the seeds)",
                   ylabel="angle of repose [deg] (mean, 95 % t-interval over the seeds)",
                   title=f"angle of repose against cost ({sel[0]['seeds']} seed(s) per setting)")


def plot_pareto(rows: list, path: Path) -> bool:
    """``pareto.png`` (see the module docstring); False when nothing can be compared."""
    sel = [r for r in _run(rows) if not is_nan(r.get("angle_difference"))
           and not is_nan(r.get("wall_seconds_mean")) and r["stable"]]
    if not sel:
        return False
    fig, ax = _axes(7.5, 5.0)
    pts = [(r["wall_seconds_mean"], abs(r["angle_difference"])) for r in sel]
    err = [0.0 if is_nan(r["angle_difference_ci95"]) else r["angle_difference_ci95"] for r in sel]
    ax.errorbar([p[0] for p in pts], [p[1] for p in pts], yerr=err, fmt="o", capsize=4,
                color="tab:blue", label="setting (Welch 95 % half-width)")
    for r, p in zip(sel, pts):
        ax.annotate(_label(r), p, textcoords="offset points", xytext=(5, 5), fontsize=7)
    front = pareto_front(pts)
    ax.step([pts[i][0] for i in front], [pts[i][1] for i in front], where="post", color="k",
            lw=1, ls="--", label="Pareto front")
    mdd = [r["angle_detectable_difference"] for r in sel
           if not is_nan(r.get("angle_detectable_difference"))]
    if mdd:
        ax.axhline(max(mdd), color="tab:red", lw=0.8, ls=":",
                   label=f"detectable with 80 % power: {max(mdd):.2g} deg")
    return _finish(fig, ax, path, log="x", xlabel="wall time of one member [s]",
                   ylabel="|angle of repose - reference| [deg]",
                   title="cost against accuracy of the pile")


def kinetic_energy_bands(groups: list, path: Path, title: str) -> bool:
    """The paper's Figure 2 of several groups of runs overlaid: ``groups`` is ``[(label,
    [diagnostics.csv paths])]``; per group the median over its runs of the largest particle
    kinetic energy at the first run's diagnostics times (a line) and, for two runs or more, the
    band from the smallest to the largest. Files that do not exist are left out; False when no
    group has any."""
    fig, ax = _axes(8.0, 5.0)
    drawn = False
    for k, (label, paths) in enumerate(groups):
        series = []
        for csv_path in paths:
            if csv_path.is_file():
                d = read_diagnostics(csv_path)
                series.append((np.asarray(d["time"]), np.asarray(d["max_kinetic_energy"])))
        if not series:
            continue
        t = series[0][0]
        ke = np.array([np.interp(t, s[0], s[1]) for s in series])
        ke = np.where(ke > 0, ke, np.nan)      # no particle yet: nothing to draw on a log axis
        color = f"C{k % 10}"
        ax.plot(t, np.median(ke, axis=0), color=color, lw=1, label=label)
        if len(series) > 1:
            ax.fill_between(t, ke.min(axis=0), ke.max(axis=0), color=color, alpha=0.2, lw=0)
        drawn = True
    if not drawn:
        return False
    return _finish(fig, ax, path, log="y", xlabel="time [s]",
                   ylabel="largest particle kinetic energy [J]", title=title, legend_size=7)


def plot_kinetic_energy(rows: list, path: Path) -> bool:
    """``kinetic_energy.png`` (see the module docstring); False without any diagnostics."""
    groups = [(_label(r), [r["_folder"] / f"seed{seed}" / "diagnostics.csv"
                           for seed in range(r["seeds"])]) for r in _run(rows)]
    return kinetic_energy_bands(groups, path, "maximum kinetic energy (line: median over the "
                                              "seeds; band: min to max)")


def plot_piles(rows: list, scene, path: Path) -> bool:
    """``piles.png`` (see the module docstring); False without any frame."""
    from matplotlib.collections import EllipseCollection
    shown = []
    for r in _run(rows):
        h5 = r["_folder"] / "seed0" / "particles.h5"
        frames = frame_index(h5)
        if frames and frames[-1][2] > 0:
            shown.append((r, read_frame(h5, frames[-1][0])))
    if not shown:
        return False
    geo = pile_geometry(scene)
    long_, up = geo["long_axis"], geo["up_axis"]
    cols = min(3, len(shown))
    nrow = math.ceil(len(shown) / cols)
    fig = figure(4.5 * cols, 2.6 * nrow)
    top = max(float(np.max(fr["position"][:, up] + fr["radius"])) for _, fr in shown)
    lo = min(c["bounds"][0] for c in geo["compartments"])
    hi = max(c["bounds"][1] for c in geo["compartments"])
    for i, (r, fr) in enumerate(shown):
        ax = fig.add_subplot(nrow, cols, i + 1)
        xy = np.stack([fr["position"][:, long_], fr["position"][:, up]], axis=1)
        d = 2 * fr["radius"]
        ax.add_collection(EllipseCollection(d, d, np.zeros(len(d)), units="xy", offsets=xy,
                                            offset_transform=ax.transData, facecolor="tab:orange",
                                            edgecolor="k", linewidths=0.2))
        for c in geo["compartments"][1:]:
            ax.axvline(c["bounds"][0], color="0.4", lw=1)
        ax.set_xlim(lo, hi)
        ax.set_ylim(0, top * 1.05)
        ax.set_aspect("equal")
        angle = r.get("angle_of_repose_mean")
        ax.set_title(f"{_label(r)}, seed 0: t = {fr['time']:.3g} s"
                     + ("" if is_nan(angle) else f", mean angle {angle:.1f} deg"), fontsize=8)
        ax.tick_params(labelsize=7)
    return _save(fig, path)
