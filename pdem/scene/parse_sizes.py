"""The ``radius`` key of generated ``[[particles]]`` blocks and ``[[inlets]]``: one number, or a
table ``{ distribution = ..., ... }`` read into a :class:`~pdem.scene.types.RadiusDistribution`
(format: the :mod:`pdem.scene` docstring; sampling: :mod:`pdem.core.sizes`)."""
from __future__ import annotations

import math
from typing import Optional, Tuple

from pdem.core.sizes import MIN_ACCEPTANCE, acceptance, number_fractions_from_mass
from pdem.scene.reader import _Reader, _fmt, _interval, _is_number
from pdem.scene.types import (FRACTION_SUM_TOL, MAX_LENGTH, MAX_LOG_SIGMA, MIN_RADIUS,
                              RADIUS_DISTRIBUTIONS, RadiusDistribution)

_KEYS = {
    "lognormal": ("distribution", "median", "sigma", "min", "max"),
    "normal": ("distribution", "mean", "std", "min", "max"),
    "uniform": ("distribution", "min", "max"),
    "discrete": ("distribution", "radii", "number_fractions", "mass_fractions"),
}
_RADIUS = _interval(MIN_RADIUS, MAX_LENGTH, True, True)


def parse_radius(r: _Reader, t: dict, path: str,
                 allow_distribution: bool = True) -> Tuple[float, Optional[RadiusDistribution]]:
    """(radius, distribution) of ``t["radius"]`` at ``path`` (the block's or inlet's path):
    ``(R, None)`` for a number, ``(0.0, RadiusDistribution)`` for a table."""
    key = f"{path}.radius"
    value = t.get("radius")
    if not isinstance(value, dict):
        return r.number(t, "radius", key, check=_RADIUS, unit="m"), None
    if not allow_distribution:
        raise r.fail(key, "an explicit block takes one radius (a number > 0 [m]); a radius "
                          "distribution needs a generated block (count, arrangement, region) "
                          "or an [[inlets]] entry", value)
    kind = r.choice(value, "distribution", f"{key}.distribution", RADIUS_DISTRIBUTIONS)
    r.check_keys(value, key, _KEYS[kind], what=f'radius = {{ distribution = "{kind}", ... }}')
    if kind == "discrete":
        return 0.0, _discrete(r, value, key)
    lo = r.number(value, "min", f"{key}.min", check=_RADIUS, unit="m")
    hi = r.number(value, "max", f"{key}.max", check=_RADIUS, unit="m")
    if not hi > lo:
        raise r.fail(f"{key}.max", f"must be > {key}.min = {lo!r}", value["max"])
    if kind == "uniform":
        return 0.0, RadiusDistribution(kind, lo, hi)
    if kind == "lognormal":
        dist = RadiusDistribution(
            kind, lo, hi, median=r.number(value, "median", f"{key}.median", check=_RADIUS,
                                          unit="m"),
            sigma=r.number(value, "sigma", f"{key}.sigma",
                           check=_interval(0.0, MAX_LOG_SIGMA, False, True), unit="-"))
    else:
        dist = RadiusDistribution(
            kind, lo, hi, mean=r.number(value, "mean", f"{key}.mean", check=_RADIUS, unit="m"),
            std=r.number(value, "std", f"{key}.std",
                         check=_interval(0.0, MAX_LENGTH, False, True), unit="m"))
    p = acceptance(dist)
    if not p >= MIN_ACCEPTANCE:
        raise r.fail(key, f"[min, max] keeps a fraction {p:.3g} of the untruncated {kind} "
                          f"distribution; at least {MIN_ACCEPTANCE:g} is required (radii are "
                          "drawn by rejection): widen [min, max] or move it towards the "
                          + ("median" if kind == "lognormal" else "mean"), value)
    return 0.0, dist


def _numbers(r: _Reader, table: dict, key: str, path: str, check, unit: str) -> Tuple[float, ...]:
    value = table[key]
    if not isinstance(value, list) or not value or not all(_is_number(v) for v in value):
        raise r.fail(path, f"must be a non-empty array of numbers {check[1]} [{unit}]", value)
    out = []
    for i, v in enumerate(value):
        try:
            x = float(v)
        except OverflowError:
            x = math.inf
        if not (math.isfinite(x) and check[0](x)):
            raise r.fail(f"{path}[{i}]", f"must be {check[1]} [{unit}]", v)
        out.append(x)
    return tuple(out)


def _discrete(r: _Reader, value: dict, key: str) -> RadiusDistribution:
    if "radii" not in value:
        raise r.fail(f"{key}.radii", "missing; required: radii = [R1, R2, ...] [m]")
    radii = _numbers(r, value, "radii", f"{key}.radii", _RADIUS, "m")
    given = [k for k in ("number_fractions", "mass_fractions") if k in value]
    if len(given) != 1:
        where = f"{key}.{given[-1]}" if given else key
        raise r.fail(where, "give exactly one of number_fractions and mass_fractions (one "
                            "fraction per radius, summing to 1); "
                     + ("it has both" if given else "it has neither"))
    name = given[0]
    fractions = _numbers(r, value, name, f"{key}.{name}",
                         _interval(0.0, 1.0, False, True), "-")
    if len(fractions) != len(radii):
        raise r.fail(f"{key}.{name}", f"has {len(fractions)} entries; must have one per radius "
                                      f"({len(radii)})", value[name])
    total = math.fsum(fractions)
    if not abs(total - 1.0) <= FRACTION_SUM_TOL:
        raise r.fail(f"{key}.{name}", f"must sum to 1 (within {FRACTION_SUM_TOL:g}); the "
                                      f"fractions sum to {total!r}", value[name])
    fractions = tuple(f / total for f in fractions)
    if name == "number_fractions":
        number = fractions
        raw = [f * x ** 3 for x, f in zip(radii, fractions)]
        mass = tuple(w / math.fsum(raw) for w in raw)
    else:
        mass = fractions
        number = number_fractions_from_mass(radii, fractions)
    return RadiusDistribution("discrete", min(radii), max(radii), radii=radii,
                              number_fractions=number, mass_fractions=mass, given=name)


def describe_radius(radius: float, dist: Optional[RadiusDistribution]) -> str:
    """The radius as error messages show it."""
    if dist is None:
        return f"radius {radius:g}"
    return f"radii up to {dist.max:g} (radius = {_fmt(dist.distribution)} distribution)"
