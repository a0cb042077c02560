"""The pictures of ``python -m pdem study paper`` (:mod:`pdem.app.study`), PNG on matplotlib's
Agg canvas:

* ``max_kinetic_energy.png``: the paper's Figure 2, the largest particle kinetic energy against
  time, every case overlaid: the median over its finished members and the band from the
  smallest to the largest (:func:`write_kinetic_energy`, drawn by
  :func:`pdem.app.sweep_figures.kinetic_energy_bands`);
* ``snapshot_t0.50.png``, ``snapshot_t1.00.png``, ``snapshot_t5.00.png`` (the paper's times,
  those within the simulated span) and ``snapshot_final.png`` (the last frame, with the measured
  free surface and the fitted flanks in red): side views (long axis against height) of the
  first stable finished member of every case (else its first finished one), every sphere to scale, coloured by speed
  (:func:`write_snapshots`, :func:`render_snapshot`).
"""
from __future__ import annotations

from pathlib import Path
from typing import Optional

import numpy as np

from pdem.analysis.piles import (frame_index, measure_piles, nearest_frame, particle_speeds,
                                 pile_geometry, read_frame)
from pdem.app.sweep_figures import figure, kinetic_energy_bands

__all__ = ["SNAPSHOT_TIMES", "legend", "write_kinetic_energy", "write_snapshots", "render_snapshot"]

SNAPSHOT_TIMES = (0.5, 1.0, 5.0)     # s: the paper's snapshots


def legend(p: dict) -> str:
    """A case's label with its stiffness and step, e.g. ``reduction 2 (E/100, dt 1e-05 s)``."""
    stiff = "E" if p["reduction"] == 1 else f"E/{p['reduction']:g}"
    return p["label"] + f" ({stiff}" + (f", dt {p['dt']:.3g} s)" if p.get("dt") else ")")


def _finished(p: dict) -> list:
    return [Path(m["folder"]) for m in p.get("members", ()) if m["numbers"] is not None]


def _shown(p: dict):
    """The member a side view shows: the first stable finished one, else the first finished
    one; ``(folder, note)`` or ``(None, '')``."""
    done = [m for m in p.get("members", ()) if m["numbers"] is not None]
    stable = [m for m in done if m["state"] == "finished"]
    if stable:
        return Path(stable[0]["folder"]), ""
    if done:
        return Path(done[0]["folder"]), "stopped as unstable"
    return None, ""


def write_kinetic_energy(path: Path, plans: list) -> bool:
    """``max_kinetic_energy.png`` of the finished members; False when none has diagnostics."""
    groups = [(f"{legend(p)}, {len(_finished(p))} seed(s)",
               [f / "diagnostics.csv" for f in _finished(p)]) for p in plans]
    return kinetic_energy_bands(groups, path, "largest particle kinetic energy (the paper's "
                                              "Figure 2)")


def _main_measurement(piles: dict):
    """The pile measurement of the compartment holding the most particles."""
    best = None
    for e in piles.get("compartments", {}).values():
        m = e.get("_measurement")
        if m is not None and (best is None or m.n_particles > best.n_particles):
            best = m
    return best


def write_snapshots(out_dir: Path, plans: list, scene) -> list:
    """The side views of one finished member of every case (the first stable one, else the
    first; module docstring); returns
    the file names written (none when no case has a finished member)."""
    shown = []
    for p in plans:
        folder, note = _shown(p)
        if folder is None:
            why = ("refused at start-up, not run" if not p.get("run") else
                   "no finished member yet")
            shown.append((p, None, [], why))
            continue
        shown.append((p, folder, frame_index(folder / "particles.h5"), note))
    if not any(f for _, f, _, _ in shown):
        return []
    ends = [frames[-1][1] for _, f, frames, _ in shown if frames]
    end = max(ends) if ends else 0.0
    files = []
    half = 0.5 * scene.output.interval
    for t in [t for t in SNAPSHOT_TIMES if t <= end + half]:
        panels = []
        for p, folder, frames, why in shown:
            info = nearest_frame(frames, t) if frames else None
            if info is None or frames[-1][1] < t - half:
                panels.append((legend(p), None, why or "not simulated this far", None))
            else:
                panels.append((legend(p) + ", seed " + folder.name[4:],
                               read_frame(folder / "particles.h5", info[0]), why, None))
        name = f"snapshot_t{t:.2f}.png"
        render_snapshot(out_dir / name, panels, scene, f"t = {t:g} s (side view)")
        files.append(name)
    panels = []
    for p, folder, frames, why in shown:
        if not frames:
            panels.append((legend(p), None, why or "no frames", None))
            continue
        meas = _main_measurement(measure_piles(folder, scene, frames))
        panels.append((legend(p) + ", seed " + folder.name[4:],
                       read_frame(folder / "particles.h5", frames[-1][0]), why, meas))
    render_snapshot(out_dir / "snapshot_final.png", panels, scene,
                    "Final state of every case (red: free surface and fitted flanks)")
    return files + ["snapshot_final.png"]


def _draw_walls(ax, scene, long_axis, up_axis, zlim):
    for w in scene.walls:
        if w.kind == "plane":
            n = np.asarray(w.normal, float)
            if abs(abs(n[long_axis]) - 1) < 1e-9:
                ax.plot([w.point[long_axis]] * 2, zlim, color="0.3", lw=2)
            elif abs(abs(n[up_axis]) - 1) < 1e-9:
                ax.axhline(w.point[up_axis], color="0.3", lw=2)
        elif w.kind == "rectangle":
            c, e1, e2 = (np.asarray(v, float) for v in (w.corner, w.edge1, w.edge2))
            pts = np.array([c, c + e1, c + e1 + e2, c + e2, c])
            ax.plot(pts[:, long_axis], pts[:, up_axis], color="0.3", lw=3)


def render_snapshot(path: Path, panels: list, scene, title: str, vmax: Optional[float] = None) -> Path:
    """Side view: one panel per case, spheres drawn to scale (radius in data units), coloured by
    speed; front-most spheres (smallest coordinate across the thickness) drawn last.

    ``panels``: ``[(label, frame dict or None, message, measurement or None)]``; a panel without a
    frame shows ``message``; a measurement overlays the surface points and the fitted flanks."""
    from matplotlib.collections import EllipseCollection
    from matplotlib.colors import Normalize

    geo = pile_geometry(scene)
    la, ua = geo["long_axis"], geo["up_axis"]
    depth = [k for k in range(3) if k not in (la, ua)][0]
    lo, hi = np.asarray(scene.domain.lo, float), np.asarray(scene.domain.hi, float)
    tops = [float(np.max(f["position"][:, ua] + f["radius"])) for _, f, _, _ in panels
            if f is not None and len(f["position"])]
    zmax = min(hi[ua], max(tops) + 0.02) if tops else hi[ua]
    zlim = (lo[ua], zmax)
    xlim = (lo[la], hi[la])
    aspect = (zlim[1] - zlim[0]) / (xlim[1] - xlim[0])
    n = len(panels)
    # tall scenes (feed still in the air) side by side, flat ones (a settled pile) stacked
    if aspect > 0.8:
        pw = min(4.5, 13.0 / n)
        fig = figure(pw * n, pw * aspect + 1.6, layout="constrained")
        axes = fig.subplots(1, n, squeeze=False)[0, :]
    else:
        pw = 9.0
        fig = figure(pw, (pw * aspect + 0.6) * n + 1.4, layout="constrained")
        axes = fig.subplots(n, 1, squeeze=False)[:, 0]
    speeds = [particle_speeds(f) for _, f, _, _ in panels if f is not None]
    if vmax is None:
        allv = np.concatenate(speeds) if speeds else np.zeros(1)
        vmax = max(float(np.percentile(allv, 99)) if allv.size else 0.0, 1e-3)
    norm = Normalize(0.0, vmax)
    coll = None
    for ax, (label, fr, msg, meas) in zip(axes, panels):
        ax.set_xlim(*xlim)
        ax.set_ylim(*zlim)
        ax.set_aspect("equal")
        _draw_walls(ax, scene, la, ua, zlim)
        if fr is None or not len(fr["position"]):
            ax.text(0.5, 0.5, msg or "no frame", transform=ax.transAxes, ha="center", va="center")
            ax.set_title(label, fontsize=9)
            continue
        p, r, s = fr["position"], fr["radius"], particle_speeds(fr)
        order = np.argsort(-p[:, depth], kind="stable")
        coll = EllipseCollection(2 * r[order], 2 * r[order], np.zeros(len(order)), units="xy",
                                 offsets=np.stack([p[order, la], p[order, ua]], 1),
                                 offset_transform=ax.transData, cmap="viridis", norm=norm,
                                 edgecolors="k", linewidths=0.15)
        coll.set_array(s[order] if len(s) else np.zeros(len(order)))
        ax.add_collection(coll)
        if meas is not None:
            ax.plot(meas.surface[:, 0], meas.surface[:, 1], ".", color="tab:red", ms=3)
            for f in (meas.left, meas.right):
                if f is None:
                    continue
                xs = np.array([f.points[:, 0].min(), f.points[:, 0].max()])
                ax.plot(xs, f.intercept + f.slope * xs, "-", color="tab:red", lw=1.5)
                ax.text(xs.mean(), f.intercept + f.slope * xs.mean() + 0.01,
                        f"{f.angle_deg:.1f}°", color="tab:red", fontsize=8, ha="center")
        ax.set_title(f"{label}\nt = {fr['time']:.3f} s, {len(p)} particles" + (f" ({msg})" if msg else ""),
                     fontsize=9)
        ax.set_ylabel("z [m]" if ua == 2 else f"axis {ua} [m]")
        ax.set_xlabel("x [m]" if la == 0 else f"axis {la} [m]")
    fig.suptitle(title, fontsize=10)
    if coll is not None:
        cb = fig.colorbar(coll, ax=list(axes), orientation="horizontal", shrink=0.5, aspect=40)
        cb.set_label("speed [m/s]")
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=130)
    return path
