"""Numbers and durations as the reports of the commands print them."""
from __future__ import annotations

import math


def number(x, spec: str = ".3g", none: str = "-", pct: bool = False) -> str:
    """``x`` formatted with ``spec``; ``none`` for a missing (None) or non-finite value; a bool
    as yes/no; ``pct``: a fraction as a percentage with two decimals. A value ``spec`` does not
    fit (a string) is printed as it is."""
    if isinstance(x, bool):
        return "yes" if x else "no"
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return none
    if pct:
        return f"{100 * x:.2f} %"
    try:
        return format(x, spec)
    except (TypeError, ValueError):
        return str(x)


def duration(seconds) -> str:
    """Wall time in the unit a reader takes in at a glance: seconds below 2 min, minutes below
    2 h, hours above; "-" when unknown."""
    if seconds is None or not math.isfinite(seconds):
        return "-"
    if seconds < 120:
        return f"{seconds:.1f} s"
    if seconds < 7200:
        return f"{seconds / 60:.1f} min"
    return f"{seconds / 3600:.2f} h"


def deg(angle) -> str:
    """An angle [deg] to one decimal with its unit; "-" when not measured (None)."""
    return "-" if angle is None else f"{angle:.1f} deg"
