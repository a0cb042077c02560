"""Parsers of the ``[[walls]]`` keys beyond planes and rectangles: the ``cylinder`` kind and the
prescribed motion any wall may have (``motion``, ``rotation``, ``remove_at``; format: the
:mod:`pdem.scene` docstring)."""
from __future__ import annotations

import math

from pdem.scene.reader import _Reader, _interval
from pdem.scene.types import (CYLINDER_SIDES, MAX_LENGTH, MAX_SPEED, MAX_SPIN, MAX_TIME,
                              MIN_RADIUS, Wall, WallRotation, WallTranslation)

CYLINDER_KEYS = ("kind", "end1", "end2", "radius", "side", "material", "name")
MOTION_KEYS = ("motion", "rotation", "remove_at")
_TRANSLATION_KEYS = ("velocity", "start", "stop")
_ROTATION_KEYS = ("omega", "point", "start", "stop")
_START = _interval(0.0, MAX_TIME, True, True)
_STOP = _interval(0.0, MAX_TIME, False, True)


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


def _window(r: _Reader, t: dict, path: str):
    start = r.number(t, "start", f"{path}.start", 0.0, check=_START, unit="s")
    stop = r.number(t, "stop", f"{path}.stop", None, check=_STOP, unit="s")
    if stop is not None and not stop > start:
        raise r.fail(f"{path}.stop", f"must be later than start = {start:g} s", t["stop"])
    return start, stop


def parse_motion(r: _Reader, t: dict, path: str) -> dict:
    """The motion keys of a wall table as Wall fields: ``motion = { velocity, start, stop }``,
    ``rotation = { omega, point, start, stop }`` (start default 0, stop default never; omega
    non-zero), ``remove_at`` [s] > 0."""
    out = {}
    if "motion" in t:
        m = r.table(t, "motion", f"{path}.motion", required=True)
        r.check_keys(m, f"{path}.motion", _TRANSLATION_KEYS, what=f"{path}.motion")
        velocity = r.vec3(m, "velocity", f"{path}.motion.velocity", limit=MAX_SPEED,
                          unit="m/s")
        start, stop = _window(r, m, f"{path}.motion")
        out["motion"] = WallTranslation(velocity=velocity, start=start, stop=stop)
    if "rotation" in t:
        m = r.table(t, "rotation", f"{path}.rotation", required=True)
        r.check_keys(m, f"{path}.rotation", _ROTATION_KEYS, what=f"{path}.rotation")
        omega = r.vec3(m, "omega", f"{path}.rotation.omega", limit=MAX_SPIN, unit="rad/s")
        if not math.hypot(*omega) > 0.0:
            raise r.fail(f"{path}.rotation.omega", "must be non-zero (its direction is the "
                         "axis of the rotation)", m["omega"])
        point = r.vec3(m, "point", f"{path}.rotation.point")
        start, stop = _window(r, m, f"{path}.rotation")
        out["rotation"] = WallRotation(omega=omega, point=point, start=start, stop=stop)
    if "remove_at" in t:
        out["remove_at"] = r.number(t, "remove_at", f"{path}.remove_at", check=_STOP, unit="s")
    return out
