"""The numbers of a settled pile that a sweep compares between settings and seeds.

:func:`pile_angles` reads the result of :func:`pdem.analysis.piles.measure_piles` (one entry
per compartment) into flat numbers: the mean angle and the two flank angles of every
compartment, and ``angle_of_repose``, the mean angle of the *main* compartment, the one holding
the most particles (for the sandpile: left of the baffle, under the inlet; for a box without a
baffle: the whole box). :func:`time_to_rest` and :func:`packing_fraction` define the other two
numbers of the settled pile that the sweep reports.
"""
from __future__ import annotations

import math

import numpy as np

from pdem.analysis.pile import free_surface
from pdem.analysis.piles import pile_geometry

__all__ = ["pile_angles", "time_to_rest", "packing_fraction"]


def _value(x) -> float:
    return math.nan if x is None else float(x)


def pile_angles(piles: dict) -> dict:
    """``{"angle_of_repose", "main", "note", "compartments": {key: {"angle", "left_angle",
    "right_angle", "n_particles"}}}`` [deg] from a :func:`measure_piles` result; an angle that
    could not be fitted is NaN and ``note`` says why (the main compartment's reason first)."""
    comps = {}
    notes = []
    for key, entry in piles.get("compartments", {}).items():
        if "error" in entry:
            comps[key] = {"angle": math.nan, "left_angle": math.nan, "right_angle": math.nan,
                          "n_particles": 0}
            notes.append((key, f"{entry['name']}: {entry['error']}"))
            continue
        comps[key] = {"angle": _value(entry.get("mean_angle_deg")),
                      "left_angle": _value(entry.get("left_angle_deg")),
                      "right_angle": _value(entry.get("right_angle_deg")),
                      "n_particles": int(entry.get("n_particles") or 0)}
    main = max(comps, key=lambda k: comps[k]["n_particles"]) if comps else None
    angle = comps[main]["angle"] if main is not None else math.nan
    if "error" in piles:
        note = f"angle of repose not measured: {piles['error']}"
    elif main is None:
        note = "angle of repose not measured: no compartment"
    elif math.isnan(angle):
        note = next((n for k, n in notes if k == main), notes[0][1] if notes else "no flank fitted")
    else:
        note = ""
    return {"angle_of_repose": angle, "main": main, "note": note, "compartments": comps}


def time_to_rest(time, max_kinetic_energy, threshold: float) -> float:
    """The first time [s] from which the largest particle kinetic energy (the paper's monitor,
    diagnostics column ``max_kinetic_energy``) stays below ``threshold`` [J] to the end of the
    record; NaN when the last value is not below it (not at rest when the run ended)."""
    t = np.asarray(time, float)
    ke = np.asarray(max_kinetic_energy, float)
    if len(ke) == 0 or not ke[-1] < threshold:
        return math.nan
    above = np.nonzero(~(ke < threshold))[0]
    return float(t[above[-1] + 1]) if len(above) else float(t[0])


def _thickness(scene, axis: int) -> tuple:
    """(lo, hi) across the box along ``axis``: its plane walls normal to it, else the domain."""
    lo, hi = float(scene.domain.lo[axis]), float(scene.domain.hi[axis])
    walls = [w for w in scene.walls if w.kind == "plane" and abs(abs(w.normal[axis]) - 1) < 1e-9]
    lows = [float(w.point[axis]) for w in walls if w.normal[axis] > 0]
    highs = [float(w.point[axis]) for w in walls if w.normal[axis] < 0]
    return (max(lows) if lows else lo), (min(highs) if highs else hi)


def _floor(scene, up: int) -> float:
    """Height of the highest plane wall facing up, else the domain's bottom."""
    floors = [float(w.point[up]) for w in scene.walls
              if w.kind == "plane" and w.normal[up] > 1 - 1e-9]
    return max(floors) if floors else float(scene.domain.lo[up])


def packing_fraction(positions, radii, scene, bounds) -> float:
    """Bulk packing fraction of the heap in one compartment ``bounds = (a, b)`` along the long
    axis (:func:`pdem.analysis.piles.pile_geometry`):

        phi = sum_i (4/3) pi r_i^3 / (W * integral_a^b (h(x) - floor) dx)

    over the spheres whose centres lie in [a, b]; W is the box's inner thickness across (between
    its plane walls normal to the third axis, else the domain); h(x) is the free surface
    (:func:`pdem.analysis.pile.free_surface`: the top of the highest sphere in each column of
    two diameters), linear between its points and held at the end points' heights out to a and
    b; the floor is the highest plane wall facing up. The volume under the surface includes the
    voids of the rough top layer, so phi lies below the interior packing fraction by roughly a
    radius over the pile's height; a simple cubic lattice filling the compartment gives pi / 6.
    NaN when the compartment holds no sphere."""
    geo = pile_geometry(scene)
    long_, up = geo["long_axis"], geo["up_axis"]
    across = 3 - long_ - up
    pos, rad = np.asarray(positions, float), np.asarray(radii, float)
    a, b = float(bounds[0]), float(bounds[1])
    inside = (pos[:, long_] >= a) & (pos[:, long_] <= b)
    if not inside.any():
        return math.nan
    surface, _ = free_surface(pos[inside], rad[inside], long_, up, bounds=(a, b))
    xs = np.concatenate([[a], np.clip(surface[:, 0], a, b), [b]])
    hs = np.concatenate([[surface[0, 1]], surface[:, 1], [surface[-1, 1]]]) - _floor(scene, up)
    area = float(np.sum(0.5 * (hs[1:] + hs[:-1]) * np.diff(xs)))
    lo, hi = _thickness(scene, across)
    solid = float(np.sum(4.0 / 3.0 * math.pi * rad[inside] ** 3))
    return solid / ((hi - lo) * area) if area > 0 else math.nan
