"""The numbers of a settled pile that a sweep compares between settings and seeds.

:func:`pile_angles` reads the result of :func:`pdem.analysis.piles.measure_piles` (one entry
per compartment) into flat numbers: the mean angle and the two flank angles of every
compartment, and ``angle_of_repose``, the mean angle of the *main* compartment, the one holding
the most particles (for the sandpile: left of the baffle, under the inlet; for a box without a
baffle: the whole box).
"""
from __future__ import annotations

import math

__all__ = ["pile_angles"]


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
