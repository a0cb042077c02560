"""Parsers of the run settings: ``[output]``, ``[neighbor]``, ``[decomposition]`` and
``[stability]`` (format: the :mod:`pdem.scene` docstring)."""
from __future__ import annotations

from typing import Tuple

from pdem.scene.reader import _Reader, _count, _fmt, _interval, _type_name, _up_to
from pdem.scene.types import (DECOMPOSITION_AXES, EXTRA_FIELDS, MAX_COEFFICIENT,
                              MAX_ENERGY_GROWTH, MAX_LENGTH, MAX_RANKS, MAX_TIME, MAX_WALL_TIME,
                              OUTPUT_FORMATS, DecompositionSettings, NeighborSettings,
                              OutputSettings, StabilitySettings)

_OUTPUT_KEYS = ("interval", "diagnostics_every", "progress_every", "formats", "extra_fields",
                "checkpoint_interval", "contacts")
_NEIGHBOR_KEYS = ("skin",)
_DECOMPOSITION_KEYS = ("axis", "imbalance_threshold", "grid")
_STABILITY_KEYS = ("max_overlap_ratio", "energy_growth", "max_dt_ratio",
                   "max_restitution_error", "max_energy_gain")


def _parse_output(r: _Reader, doc: dict) -> OutputSettings:
    t = r.table(doc, "output", "output", required=True)
    r.check_keys(t, "output", _OUTPUT_KEYS)
    return OutputSettings(
        interval=r.number(t, "interval", "output.interval", check=_up_to(MAX_TIME), unit="s"),
        diagnostics_every=r.integer(t, "diagnostics_every", "output.diagnostics_every", 100,
                                    _count(10 ** 9)),
        progress_every=r.number(t, "progress_every", "output.progress_every", 2.0,
                                _up_to(MAX_WALL_TIME), unit="s"),
        formats=_choice_list(r, t, "formats", "output.formats", OUTPUT_FORMATS, ("xdmf",),
                             allow_empty=False),
        extra_fields=_choice_list(r, t, "extra_fields", "output.extra_fields", EXTRA_FIELDS, (),
                                  allow_empty=True),
        checkpoint_interval=r.number(t, "checkpoint_interval", "output.checkpoint_interval",
                                     None, _up_to(MAX_TIME), unit="s"),
        contacts=r.boolean(t, "contacts", "output.contacts", False),
    )


def _choice_list(r: _Reader, t: dict, key: str, path: str, allowed: Tuple[str, ...],
                 default: Tuple[str, ...], allow_empty: bool) -> Tuple[str, ...]:
    """An array of distinct strings from ``allowed`` (order kept)."""
    if key not in t:
        return default
    value = t[key]
    options = ", ".join(_fmt(a) for a in allowed)
    what = f"an array of distinct values from {options}" + ("" if allow_empty else
                                                             " (at least one)")
    if not isinstance(value, list):
        raise r.fail(path, f"must be {what}, not {_type_name(value)}", value)
    if not value and not allow_empty:
        raise r.fail(path, f"empty; must be {what}", value)
    seen = []
    for i, v in enumerate(value):
        if not isinstance(v, str):
            raise r.fail(f"{path}[{i}]", f"must be one of {options}, not {_type_name(v)}", v)
        if v not in allowed:
            raise r.fail(f"{path}[{i}]", f"unknown value; allowed: {options}", v)
        if v in seen:
            raise r.fail(path, f"lists {_fmt(v)} twice; must be {what}", value)
        seen.append(v)
    return tuple(seen)


def _grid(r: _Reader, t: dict, axis: str):
    """``grid = [px, py, pz]``: bricks along x, y, z (their product must be the rank count,
    which the simulation checks); None when absent."""
    if "grid" not in t:
        return None
    value = t["grid"]
    what = (f"3 integers [px, py, pz] in [1, {MAX_RANKS}], the bricks along x, y and z "
            "(their product is the number of ranks)")
    if (not isinstance(value, list) or len(value) != 3
            or not all(isinstance(v, int) and not isinstance(v, bool) for v in value)):
        raise r.fail("decomposition.grid", f"must be {what}", value)
    if not all(1 <= v <= MAX_RANKS for v in value):
        raise r.fail("decomposition.grid", f"must be {what}", value)
    if axis != "auto":
        raise r.fail("decomposition.grid", f"cannot be combined with decomposition.axis = "
                     f"{_fmt(axis)} (slabs along {axis}); give one of them", value)
    return tuple(int(v) for v in value)


def _parse_optional_sections(r: _Reader, doc: dict):
    t = r.table(doc, "neighbor", "neighbor", required=False)
    r.check_keys(t, "neighbor", _NEIGHBOR_KEYS)
    neighbor = NeighborSettings(skin=r.number(t, "skin", "neighbor.skin", None,
                                              _up_to(MAX_LENGTH), "m"))
    t = r.table(doc, "decomposition", "decomposition", required=False)
    r.check_keys(t, "decomposition", _DECOMPOSITION_KEYS)
    axis = r.choice(t, "axis", "decomposition.axis", DECOMPOSITION_AXES, "auto")
    decomposition = DecompositionSettings(
        axis=axis,
        imbalance_threshold=r.number(t, "imbalance_threshold",
                                     "decomposition.imbalance_threshold", 1.1,
                                     _interval(1.0, MAX_COEFFICIENT, False, True)),
        grid=_grid(r, t, axis),
    )
    t = r.table(doc, "stability", "stability", required=False)
    r.check_keys(t, "stability", _STABILITY_KEYS)
    stability = StabilitySettings(
        max_overlap_ratio=r.number(t, "max_overlap_ratio", "stability.max_overlap_ratio", 0.05,
                                   _interval(0.0, 1.0, False, False)),
        energy_growth=r.number(t, "energy_growth", "stability.energy_growth", 0.05,
                               _up_to(MAX_ENERGY_GROWTH)),
        max_dt_ratio=r.number(t, "max_dt_ratio", "stability.max_dt_ratio", 3.0,
                              _up_to(MAX_COEFFICIENT)),
        max_restitution_error=r.number(t, "max_restitution_error",
                                       "stability.max_restitution_error", 0.1,
                                       _up_to(MAX_COEFFICIENT)),
        max_energy_gain=r.number(t, "max_energy_gain", "stability.max_energy_gain", 1e-3,
                                 _up_to(MAX_ENERGY_GROWTH)))
    return neighbor, decomposition, stability
