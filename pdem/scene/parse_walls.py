"""Parsers of the ``[[walls]]`` kinds beyond planes and rectangles: the ``cylinder`` kind
(format: the :mod:`pdem.scene` docstring)."""
from __future__ import annotations

import math

from pdem.scene.reader import _Reader, _interval
from pdem.scene.types import CYLINDER_SIDES, MAX_LENGTH, MIN_RADIUS, Wall

CYLINDER_KEYS = ("kind", "end1", "end2", "radius", "side", "material", "name")


def parse_cylinder(r: _Reader, t: dict, path: str, material: str, name: str) -> Wall:
    """A ``kind = "cylinder"`` table: ``end1``, ``end2`` (the centres of the end circles [m],
    distinct), ``radius`` [m] and ``side`` (default "inner")."""
    end1 = r.vec3(t, "end1", f"{path}.end1")
    end2 = r.vec3(t, "end2", f"{path}.end2")
    if not math.dist(end1, end2) > 0.0:
        raise r.fail(f"{path}.end2", "must differ from end1 (the axis runs from end1 to end2)",
                     t["end2"])
    radius = r.number(t, "radius", f"{path}.radius",
                      check=_interval(MIN_RADIUS, MAX_LENGTH, True, True), unit="m")
    side = r.choice(t, "side", f"{path}.side", CYLINDER_SIDES, "inner")
    return Wall(kind="cylinder", material=material, end1=end1, end2=end2, radius=radius,
                side=side, name=name)

