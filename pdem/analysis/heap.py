"""Static angle of repose of an axisymmetric heap (the lifted-cylinder test), from one frame.

Method 1: the radial surface profile
------------------------------------
The floor (the plane normal to the up direction ``u`` at height ``floor``) is cut into square
columns (default one mean diameter wide); in each column the particle with the highest top
``z + r`` (height above the floor) is a surface point, at its own distance ``rho`` from the
heap's axis (the vertical through ``centre``). The heap's height ``H`` is the highest surface
point; the toe is one particle diameter (a single layer on the floor, ``toe = 2 r_mean``). The
flank is the surface points with ``toe + lower (H - toe) <= z <= toe + upper (H - toe)``
(default 15 % and 85 %: the rounded crest and the spread toe left out, as for a pile,
:mod:`pdem.analysis.pile`); ordinary least squares ``z = a + b rho`` through them gives the
angle ``atan(-b)``: the slope of the heap's outline between crest and toe, as the lifted-
cylinder test reads it off a photograph or laser profile of the heap (e.g. Roessler &
Katterfeld 2018, Powder Technol. 330:58-66).

Method 2: the centre of mass (cross-check)
------------------------------------------
A right circular cone of height h and base radius R has its centroid at h / 4 above the base
(e.g. Meriam & Kraige, Engineering Mechanics: Statics, Table D/4) and the volume mean of the
squared distance from its axis ``<rho^2> = int rho^2 2 pi rho h (1 - rho/R) d rho / V =
3 R^2 / 10``. So the heap's mean centre height ``zbar`` and mean squared radius give
``h = 4 zbar``, ``R = sqrt(10 <rho^2> / 3)`` and ``tan(theta) = h / R``, without the packing
fraction or a surface. The issue names this cross-check as MercuryDPM's; the formulae here are
the cone's geometry. Each sphere counts as a volume element at its centre (equal spheres: equal
weights). Spheres that rolled away from the heap would inflate ``<rho^2>``, so only spheres
within two diameters of the heap's edge (the farthest surface point higher than 1.5 diameters)
are counted. A real heap has a rounded crest and a toe, so this angle differs from the
flank's by a degree or two; it checks that the fit saw the heap, not noise.
"""
from __future__ import annotations

import math
from typing import Optional

import numpy as np

__all__ = ["heap_geometry", "heap_surface", "heap_angle", "measure_heap"]

_PARALLEL = 1e-9


def heap_geometry(scene) -> Optional[dict]:
    """The lifted cylinder of ``scene``: the first cylinder wall whose axis is along gravity and
    which is translated upward, over the plane floor facing up. Returns ``{"centre", "up",
    "floor", "radius", "lift_stop", "name"}`` (``centre``: a point of the axis; ``floor``: the
    floor's height along ``up`` [m]; ``lift_stop``: when the lift ends [s], None: never) or
    None when the scene has no such cylinder."""
    g = np.asarray(scene.simulation.gravity, float)
    gmag = float(np.linalg.norm(g))
    if gmag == 0.0:
        return None
    up = -g / gmag
    floors = [float(np.dot(w.point, up)) for w in scene.walls
              if w.kind == "plane" and float(np.dot(w.normal, up)) > 1.0 - _PARALLEL]
    if not floors:
        return None
    for w in scene.walls:
        if w.kind != "cylinder" or w.side == "outer" or w.motion is None:
            continue
        e1, e2 = np.asarray(w.end1, float), np.asarray(w.end2, float)
        axis = (e2 - e1) / np.linalg.norm(e2 - e1)
        v = np.asarray(w.motion.velocity, float)
        if (np.linalg.norm(np.cross(axis, up)) > _PARALLEL or float(np.dot(v, up)) <= 0.0
                or np.linalg.norm(np.cross(v, up)) > _PARALLEL * np.linalg.norm(v)):
            continue
        return {"centre": e1, "up": up, "floor": max(floors), "radius": float(w.radius),
                "lift_stop": w.motion.stop, "name": w.name or "cylinder"}
    return None


def _cylindrical(positions, centre, up, floor):
    p = np.asarray(positions, float) - np.asarray(centre, float)
    u = np.asarray(up, float)
    z_c = p @ u
    lateral = p - z_c[:, None] * u
    return lateral, z_c + float(np.dot(centre, u)) - floor


def heap_surface(positions, radii, centre, up, floor: float, *,
                 column_width: Optional[float] = None) -> np.ndarray:
    """Surface points ``(rho, top)`` (m, 2) of the heap: the highest sphere top above the floor
    in every square column of the floor, ``rho`` its centre's distance from the axis [m]."""
    r = np.asarray(radii, float)
    lateral, z = _cylindrical(positions, centre, up, floor)
    u = np.asarray(up, float)
    e1 = np.cross(u, [1.0, 0.0, 0.0])
    if np.linalg.norm(e1) < 0.5:
        e1 = np.cross(u, [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(u, e1)
    w = 2.0 * float(r.mean()) if column_width is None else float(column_width)
    if not (math.isfinite(w) and w > 0):
        raise ValueError(f"column_width = {column_width!r}: must be a positive length")
    i = np.floor(lateral @ e1 / w).astype(np.int64)
    j = np.floor(lateral @ e2 / w).astype(np.int64)
    top = z + r
    order = np.lexsort((-top, j, i))           # by column, highest top first
    key = np.stack([i[order], j[order]], axis=1)
    first = np.ones(len(order), dtype=bool)
    first[1:] = np.any(key[1:] != key[:-1], axis=1)
    best = order[first]
    surface = np.stack([np.linalg.norm(lateral[best], axis=1), top[best]], axis=1)
    return surface[np.argsort(surface[:, 0], kind="stable")]


def heap_angle(positions, radii, centre, up, floor: float = 0.0, *,
               column_width: Optional[float] = None, lower: float = 0.15, upper: float = 0.85,
               min_points: int = 5) -> dict:
    """Angle of repose [deg] of the heap of spheres at ``positions`` (n, 3) [m] with ``radii``
    (n,) [m] on the floor at height ``floor`` along the unit vector ``up``, axis through
    ``centre``: ``{"angle_deg"`` (flank fit), ``"com_angle_deg"`` (centre of mass), ``"height"``,
    ``"slope"``, ``"intercept"``, ``"rms_residual"``, ``"n_points"``, ``"band"``,
    ``"com_height"``, ``"cone_height"``, ``"cone_radius"``, ``"n_heap"``, ``"n_particles"}``.
    Methods: module docstring. ValueError with fewer than ``min_points`` flank points."""
    if not 0.0 <= lower < upper <= 1.0:
        raise ValueError(f"band lower = {lower}, upper = {upper}: need 0 <= lower < upper <= 1")
    r = np.asarray(radii, float)
    if len(r) == 0:
        raise ValueError("no particles")
    surface = heap_surface(positions, r, centre, up, floor, column_width=column_width)
    d = 2.0 * float(r.mean())
    height = float(surface[:, 1].max())
    toe = d
    if not height > 1.5 * d:   # a sphere resting on a layer reaches 1.87 d at least
        raise ValueError(f"no heap: the highest sphere top is {height:.4g} m above the floor, "
                         f"less than 1.5 diameters ({1.5 * d:.4g} m): a single layer")
    band = (toe + lower * (height - toe), toe + upper * (height - toe))
    flank = surface[(surface[:, 1] >= band[0]) & (surface[:, 1] <= band[1])]
    if len(flank) < min_points:
        raise ValueError(f"only {len(flank)} surface point(s) on the flank between "
                         f"{band[0]:.4g} and {band[1]:.4g} m (need {min_points})")
    slope, intercept = np.polyfit(flank[:, 0], flank[:, 1], 1)
    res = flank[:, 1] - (intercept + slope * flank[:, 0])
    lateral, z = _cylindrical(positions, centre, up, floor)
    rho = np.linalg.norm(lateral, axis=1)
    raised = surface[surface[:, 1] > 1.5 * d]
    edge = float(raised[:, 0].max()) + 2.0 * d if len(raised) else float(rho.max())
    heap = rho <= edge
    zbar = float(z[heap].mean())
    cone_h, cone_r = 4.0 * zbar, math.sqrt(10.0 * float((rho[heap] ** 2).mean()) / 3.0)
    return {"angle_deg": math.degrees(math.atan(-slope)),
            "com_angle_deg": math.degrees(math.atan(cone_h / cone_r)),
            "height": height, "slope": float(slope), "intercept": float(intercept),
            "rms_residual": float(np.sqrt(np.mean(res ** 2))), "n_points": int(len(flank)),
            "band": [float(band[0]), float(band[1])], "com_height": zbar,
            "cone_height": cone_h, "cone_radius": cone_r, "n_heap": int(heap.sum()),
            "n_particles": int(len(r))}


def measure_heap(run_dir, scene, frames: list) -> dict:
    """The heap angle of the last of ``frames`` (``[(group, time, n)]``) of the run in
    ``run_dir``: :func:`heap_angle` with the scene's axis and floor, plus ``time``, ``lifted``
    (the lift has ended by then) and ``cylinder``; ``{"error": ...}`` when no heap is found.
    Returns the dict heap.json holds."""
    from pathlib import Path

    from pdem.analysis.piles import read_frame
    geo = heap_geometry(scene)
    if geo is None:
        raise ValueError("the scene has no lifted cylinder (a vertical cylinder moving up)")
    if not frames:
        raise ValueError("no frames")
    group, t, _ = frames[-1]
    fr = read_frame(Path(run_dir) / "particles.h5", group)
    out = {"cylinder": geo["name"], "time": float(t),
           "lifted": geo["lift_stop"] is not None and t >= geo["lift_stop"]}
    try:
        out.update(heap_angle(fr["position"], fr["radius"], geo["centre"], geo["up"],
                              geo["floor"]))
    except ValueError as exc:
        out["error"] = str(exc)
    return out
