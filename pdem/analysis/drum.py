"""Dynamic angle of repose of a partly filled rotating drum, from the frames of a run.

Method (the bed-surface method)
-------------------------------
In the rolling regime the bed turns with the shell as a solid body and a thin layer rolls
down a flat free surface; the dynamic angle of repose is the slope of that surface against the
horizontal, in the plane normal to the drum's axis. The GranuDrum's "flowing angle" is the
angle of the powder/air interface at the drum's centre, averaged over images (Lumay et al.
2012, Powder Technol. 224:19-27); DEM studies of drums take it from a straight line through the
middle of the simulated free surface (Yang, Zou & Yu 2003, Powder Technol. 130:138-146). Here,
for every frame:

1. **Plane normal to the axis.** With ``a`` the unit axis along the drum's angular velocity and
   ``u`` the up direction (against gravity, normal to ``a``), a centre ``x`` goes to
   ``s = (x - c) . h`` and ``z = (x - c) . u``, ``h = u x a``, ``c`` a point of the axis. With
   this ``h`` the shell moves up on the side ``s > 0`` (its velocity at ``s h`` is
   ``omega s (a x h) = omega s u``), so the bed is lifted there and the surface rises toward
   ``+s``: the angle is positive for a bed carried up by the shell.
2. **Free surface.** ``s`` is cut into columns (default one mean diameter wide: a drum 17
   diameters across then gives 15 surface points, 9 of them in the fitted middle); in each column
   the particle with the highest top ``z + r`` gives the surface point ``(s_i, z_i + r_i)``
   (:func:`pdem.analysis.pile.free_surface`, as for a pile).
3. **Middle of the surface.** Near the shell the surface bends (the rising edge climbs the
   shell, the toe piles against it); only the surface points whose ``s`` lies in the middle
   ``middle`` fraction (default 60 %) of the surface's extent are kept.
4. **Fit.** Ordinary least squares ``z = b0 + b1 s`` through the kept points; the frame's angle
   is ``atan(b1)`` [deg].

The run's measure is the mean and the sample standard deviation of the frames' angles from
the spin-up time on (:data:`SPIN_UP_ANGLE`: the drum must have turned 2 rad, a third of a
revolution, after its rotation starts, so that a bed dropped as a block is lifted to its steady
angle). A run too short for that is measured on its last frame and flagged ``steady = false``.

Assumptions: a horizontal drum (axis normal to gravity) and a fill of less than half, so that
the top-most particle of a column is on the free surface; particles thrown into the air above
the surface (cataracting, Fr near 1) bias the fit.
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Optional

import numpy as np

from pdem.analysis.pile import free_surface
from pdem.analysis.piles import read_frame

__all__ = ["SPIN_UP_ANGLE", "drum_geometry", "surface_angle", "measure_drum"]

SPIN_UP_ANGLE = 2.0   # rad the drum turns before its frames are measured
_PARALLEL = 1e-9


def drum_geometry(scene) -> Optional[dict]:
    """The drum of ``scene``: the first cylinder wall with an active inner side that turns about
    its own axis, with the axis normal to gravity. Returns ``{"centre", "axis", "up", "across",
    "radius", "omega", "start", "name"}`` (unit vectors; ``axis`` along the angular velocity,
    ``across`` = up x axis) or None when the scene has no such drum."""
    g = np.asarray(scene.simulation.gravity, float)
    gmag = float(np.linalg.norm(g))
    if gmag == 0.0:
        return None
    for w in scene.walls:
        if w.kind != "cylinder" or w.side == "outer" or w.rotation is None:
            continue
        e1, e2 = np.asarray(w.end1, float), np.asarray(w.end2, float)
        axis = (e2 - e1) / np.linalg.norm(e2 - e1)
        om = np.asarray(w.rotation.omega, float)
        omag = float(np.linalg.norm(om))
        off = np.asarray(w.rotation.point, float) - e1
        if (np.linalg.norm(np.cross(om / omag, axis)) > _PARALLEL
                or np.linalg.norm(np.cross(off, axis)) > _PARALLEL * max(w.radius, 1.0)
                or abs(float(np.dot(axis, g))) > _PARALLEL * gmag):
            continue
        a = om / omag
        up = -g / gmag
        return {"centre": e1, "axis": a, "up": up, "across": np.cross(up, a),
                "radius": float(w.radius), "omega": omag, "start": float(w.rotation.start),
                "name": w.name or "cylinder"}
    return None


def surface_angle(positions, radii, centre, axis, up, *, column_width: Optional[float] = None,
                  middle: float = 0.6, min_points: int = 3) -> dict:
    """Angle [deg] of the free surface of a drum's bed in the plane normal to ``axis``.

    ``positions`` (n, 3) [m], ``radii`` (n,) [m]; ``centre`` a point of the axis, ``axis`` and
    ``up`` unit vectors (up normal to the axis). ``column_width`` [m]: default one mean diameter;
    ``middle``: the central fraction of the surface's extent that is fitted. Returns
    ``{"angle_deg", "slope", "intercept", "rms_residual", "n_points", "n_columns", "range"}``
    (``range``: the fitted interval of ``s`` [m]); the method is the module docstring's.
    Raises ValueError with fewer than ``min_points`` points to fit."""
    if not 0.0 < middle <= 1.0:
        raise ValueError(f"middle = {middle}: must be in (0, 1]")
    p = np.asarray(positions, float) - np.asarray(centre, float)
    r = np.asarray(radii, float)
    a, u = np.asarray(axis, float), np.asarray(up, float)
    h = np.cross(u, a)
    plane = np.zeros_like(p)
    plane[:, 0], plane[:, 2] = p @ h, p @ u
    w = 2.0 * float(r.mean()) if column_width is None and len(r) else column_width
    surface, w = free_surface(plane, r, 0, 2, column_width=w)
    s_lo, s_hi = float(surface[0, 0]), float(surface[-1, 0])
    mid, half = 0.5 * (s_lo + s_hi), 0.5 * middle * (s_hi - s_lo)
    keep = surface[(surface[:, 0] >= mid - half) & (surface[:, 0] <= mid + half)]
    if len(keep) < max(min_points, 2):
        raise ValueError(f"only {len(keep)} free-surface point(s) in the middle {middle:.0%} of "
                         f"the surface ({len(surface)} columns of {w:.3g} m); need {min_points}")
    slope, intercept = np.polyfit(keep[:, 0], keep[:, 1], 1)
    res = keep[:, 1] - (intercept + slope * keep[:, 0])
    return {"angle_deg": math.degrees(math.atan(slope)), "slope": float(slope),
            "intercept": float(intercept), "rms_residual": float(np.sqrt(np.mean(res ** 2))),
            "n_points": int(len(keep)), "n_columns": int(len(surface)),
            "range": [float(mid - half), float(mid + half)]}


def measure_drum(run_dir: Path, scene, frames: list, spin_up: Optional[float] = None) -> dict:
    """The dynamic angle of repose of the run in ``run_dir``: every frame of ``frames``
    (``[(group, time, n)]``, :func:`pdem.analysis.piles.frame_index`) from ``spin_up`` [s]
    (default: the rotation's start + :data:`SPIN_UP_ANGLE` / omega) on; the last frame alone,
    flagged ``steady = false``, when none is that late. Returns the dict drum.json holds."""
    geo = drum_geometry(scene)
    if geo is None:
        raise ValueError("the scene has no horizontal drum (a cylinder turning about its axis)")
    if not frames:
        raise ValueError("no frames")
    if spin_up is None:
        spin_up = geo["start"] + SPIN_UP_ANGLE / geo["omega"]
    late = [f for f in frames if f[1] >= spin_up - 1e-12]
    steady = bool(late)
    used = late if steady else frames[-1:]
    rows = []
    for group, t, _ in used:
        fr = read_frame(Path(run_dir) / "particles.h5", group)
        try:
            fit = surface_angle(fr["position"], fr["radius"], geo["centre"], geo["axis"],
                                geo["up"])
            rows.append({"time": float(t), **fit})
        except ValueError as exc:
            rows.append({"time": float(t), "error": str(exc)})
    angles = np.array([r["angle_deg"] for r in rows if "angle_deg" in r])
    g = float(np.linalg.norm(scene.simulation.gravity))
    out = {"drum": geo["name"], "radius": geo["radius"], "omega": geo["omega"],
           "froude": geo["omega"] ** 2 * geo["radius"] / g, "spin_up_time": float(spin_up),
           "steady": steady, "frames_measured": int(len(angles)),
           "mean_angle_deg": float(angles.mean()) if len(angles) else None,
           "std_angle_deg": float(angles.std(ddof=1)) if len(angles) > 1 else None,
           "frames": rows}
    if not steady:
        out["note"] = (f"no frame at or after the spin-up time {spin_up:.3g} s (the run ends at "
                       f"{frames[-1][1]:.3g} s): the last frame alone, not a steady state")
    return out
