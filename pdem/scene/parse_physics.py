"""Parsers of the physics sections: ``[simulation]``, ``[domain]``, ``[contact]``,
``[materials.NAME]`` and ``[[interactions]]`` (format: the :mod:`pdem.scene` docstring)."""
from __future__ import annotations

from typing import Tuple

from pdem.scene.reader import _REQUIRED, _Reader, _fmt, _interval, _is_number, _type_name, _up_to
from pdem.scene.types import (DAMPING_MODELS, MAX_COEFFICIENT, MAX_DENSITY, MAX_GRAVITY,
                              MAX_MODULUS, MAX_SPEED, MAX_STIFFNESS_REDUCTION, MAX_TIME,
                              MIN_DENSITY, MIN_DT_FRACTION, MIN_MODULUS,
                              MIN_WALTON_BRAUN_RESTITUTION, NORMAL_MODELS,
                              ROLLING_MODELS, TANGENTIAL_MODELS, ContactSettings, Domain,
                              Interaction, Material, SimulationSettings)

_SIMULATION_KEYS = ("dt", "dt_fraction", "duration", "gravity", "max_impact_speed")
_DOMAIN_KEYS = ("lo", "hi", "periodic")
_CONTACT_KEYS = ("normal", "damping", "tangential", "rolling", "stiffness_reduction",
                 "linear_stiffness", "collision_duration", "rolling_damping")
_MATERIAL_KEYS = ("density", "youngs_modulus", "shear_modulus", "poisson_ratio")
_INTERACTION_KEYS = ("materials", "restitution", "friction", "rolling_friction")


def _parse_simulation(r: _Reader, doc: dict) -> SimulationSettings:
    t = r.table(doc, "simulation", "simulation", required=True)
    r.check_keys(t, "simulation", _SIMULATION_KEYS)
    dt_raw = t.get("dt", "auto")
    if isinstance(dt_raw, str):
        if dt_raw != "auto":
            raise r.fail("simulation.dt", 'must be a number in (0, 1] [s] or "auto"', dt_raw)
        dt = None
    else:
        if not _is_number(dt_raw):
            raise r.fail("simulation.dt",
                         f'must be a number in (0, 1] [s] or "auto", not {_type_name(dt_raw)}', dt_raw)
        dt = r.number(t, "dt", "simulation.dt", check=_up_to(1.0), unit="s")
    return SimulationSettings(
        dt=dt,
        dt_fraction=r.number(t, "dt_fraction", "simulation.dt_fraction", 0.2,
                             _interval(MIN_DT_FRACTION, 1.0, True, True)),
        duration=r.number(t, "duration", "simulation.duration", check=_up_to(MAX_TIME), unit="s"),
        gravity=r.vec3(t, "gravity", "simulation.gravity", (0.0, 0.0, -9.81), MAX_GRAVITY,
                       "m/s^2"),
        max_impact_speed=r.number(t, "max_impact_speed", "simulation.max_impact_speed", 3.0,
                                  _interval(1e-3, MAX_SPEED, True, True), unit="m/s"),
    )


def _parse_domain(r: _Reader, doc: dict) -> Domain:
    t = r.table(doc, "domain", "domain", required=True)
    r.check_keys(t, "domain", _DOMAIN_KEYS)
    lo = r.vec3(t, "lo", "domain.lo")
    hi = r.vec3(t, "hi", "domain.hi")
    bad = [ax for ax, a, b in zip("xyz", lo, hi) if not a < b]
    if bad:
        raise r.fail("domain.hi", f"must be > domain.lo = {_fmt(list(lo))} on every axis "
                                  f"(fails on {', '.join(bad)})", list(hi))
    periodic = t.get("periodic", [False, False, False])
    if (not isinstance(periodic, list) or len(periodic) != 3
            or not all(isinstance(v, bool) for v in periodic)):
        raise r.fail("domain.periodic", "must be an array of 3 booleans [x, y, z] (true: the "
                     "axis wraps round)", periodic)
    return Domain(lo=lo, hi=hi, periodic=tuple(periodic))  # type: ignore[arg-type]


def _parse_contact(r: _Reader, doc: dict) -> ContactSettings:
    t = r.table(doc, "contact", "contact", required=False)
    r.check_keys(t, "contact", _CONTACT_KEYS)
    normal = r.choice(t, "normal", "contact.normal", NORMAL_MODELS, "hertz")
    # walton_braun's hysteresis is its dissipation (pdem.core.contact): no dashpot by default
    damping = r.choice(t, "damping", "contact.damping", DAMPING_MODELS,
                       "none" if normal == "walton_braun" else "restitution")
    tangential = r.choice(t, "tangential", "contact.tangential", TANGENTIAL_MODELS, "mindlin")
    rolling = r.choice(t, "rolling", "contact.rolling", ROLLING_MODELS, "none")
    reduction = r.number(t, "stiffness_reduction", "contact.stiffness_reduction", 1.0,
                         _interval(1.0, MAX_STIFFNESS_REDUCTION, True, True))
    k = r.number(t, "linear_stiffness", "contact.linear_stiffness", None,
                 _interval(1e-6, 1e15, True, True), "N/m")
    tc = r.number(t, "collision_duration", "contact.collision_duration", None,
                  _interval(1e-12, 1.0, True, True), "s")
    if normal == "linear":
        if (k is None) == (tc is None):
            given = "both are given" if k is not None else "neither is given"
            raise r.fail("contact", 'normal = "linear" needs exactly one of linear_stiffness '
                                    f"(> 0 [N/m]) or collision_duration (> 0 [s]); {given}")
    elif normal == "walton_braun":
        _check_walton_braun(r, t, k, damping)
    else:
        for key, models in (("linear_stiffness", '"linear" or "walton_braun"'),
                            ("collision_duration", '"linear"')):
            if key in t:
                raise r.fail(f"contact.{key}",
                             f"only allowed with normal = {models} (normal is {_fmt(normal)})",
                             t[key])
    eta = r.number(t, "rolling_damping", "contact.rolling_damping", 0.3,
                   _interval(0.0, 1.0, True, True))
    if "rolling_damping" in t and rolling != "epsd":
        raise r.fail("contact.rolling_damping",
                     f'only used with rolling = "epsd" (rolling is {_fmt(rolling)})', t["rolling_damping"])
    return ContactSettings(normal=normal, damping=damping, tangential=tangential,
                           rolling=rolling, stiffness_reduction=reduction,
                           linear_stiffness=k, collision_duration=tc, rolling_damping=eta)


def _check_walton_braun(r: _Reader, t: dict, k, damping: str) -> None:
    """The [contact] keys normal = "walton_braun" needs and refuses: linear_stiffness (the
    loading stiffness K1) is required, collision_duration is not allowed (the contact's duration
    follows from K1, K2 and the mass), and a dashpot would dissipate on top of the hysteresis
    that already gives the requested restitution."""
    if k is None:
        raise r.fail("contact", 'normal = "walton_braun" needs linear_stiffness (> 0 [N/m]): '
                                "the loading stiffness K1 (the unloading stiffness is K1 / e^2 "
                                "from each interaction's restitution e)")
    if "collision_duration" in t:
        raise r.fail("contact.collision_duration",
                     'not allowed with normal = "walton_braun" (give linear_stiffness, the '
                     "loading stiffness K1)", t["collision_duration"])
    if damping != "none":
        raise r.fail("contact.damping", 'must be "none" with normal = "walton_braun" (its '
                     "loading-unloading hysteresis already gives the requested restitution; a "
                     "dashpot would dissipate on top of it)", damping)


def check_walton_braun_restitution(r: _Reader, contact: ContactSettings,
                                   interactions: Tuple[Interaction, ...]) -> None:
    """With normal = "walton_braun" every interaction's restitution e sets the unloading
    stiffness K1 / e^2: e = 0 (infinitely stiff) and e below MIN_WALTON_BRAUN_RESTITUTION are
    refused."""
    if contact.normal != "walton_braun":
        return
    for i, it in enumerate(interactions):
        if not MIN_WALTON_BRAUN_RESTITUTION <= it.restitution <= 1.0:
            raise r.fail(f"interactions[{i}].restitution",
                         f'must be in [{MIN_WALTON_BRAUN_RESTITUTION:g}, 1] with normal = '
                         '"walton_braun" (the unloading stiffness is linear_stiffness / e^2)',
                         it.restitution)


def _parse_materials(r: _Reader, doc: dict) -> Tuple[Material, ...]:
    t = r.table(doc, "materials", "materials", required=True)
    if not t:
        raise r.fail("materials", "empty; define at least one [materials.NAME] table")
    out = []
    for name, m in t.items():
        path = f"materials.{name}"
        if not isinstance(m, dict):
            raise r.fail(path, f"must be a table [materials.{name}] with keys "
                               + ", ".join(_MATERIAL_KEYS), m)
        r.check_keys(m, path, _MATERIAL_KEYS)
        rho = r.number(m, "density", f"{path}.density",
                       check=_interval(MIN_DENSITY, MAX_DENSITY, True, True), unit="kg/m^3")
        e = r.number(m, "youngs_modulus", f"{path}.youngs_modulus",
                     check=_interval(MIN_MODULUS, MAX_MODULUS, True, True), unit="Pa")
        nu = r.number(m, "poisson_ratio", f"{path}.poisson_ratio",
                      check=_interval(0.0, 0.5, True, False))
        g = r.number(m, "shear_modulus", f"{path}.shear_modulus", None,
                     _interval(MIN_MODULUS, MAX_MODULUS, True, True), "Pa")
        if g is None:
            g = e / (2.0 * (1.0 + nu))
        out.append(Material(name=name, density=rho, youngs_modulus=e, shear_modulus=g,
                            poisson_ratio=nu))
    return tuple(out)


def _parse_interactions(r: _Reader, doc: dict, names: Tuple[str, ...]) -> Tuple[Interaction, ...]:
    entries = r.table_array(doc, "interactions", required=False)
    out = []
    seen: dict = {}
    for i, t in enumerate(entries):
        path = f"interactions[{i}]"
        r.check_keys(t, path, _INTERACTION_KEYS, what="[[interactions]]")
        pair = r._get(t, "materials", f"{path}.materials", _REQUIRED,
                      'two material names, e.g. ["alumina", "glass"]')
        if (not isinstance(pair, list) or len(pair) != 2
                or not all(isinstance(p, str) for p in pair)):
            raise r.fail(f"{path}.materials",
                         'must be an array of two material names, e.g. ["alumina", "glass"]',
                         pair)
        for p in pair:
            if p not in names:
                raise r.fail(f"{path}.materials", f"material {_fmt(p)} not defined; defined "
                             "materials: " + ", ".join(_fmt(n) for n in names), pair)
        key = tuple(sorted(pair))
        if key in seen:
            raise r.fail(f"{path}.materials", f"pair already given in interactions[{seen[key]}]; "
                                              "each material pair may appear only once", pair)
        seen[key] = i
        out.append(Interaction(
            materials=key,  # type: ignore[arg-type]
            restitution=r.number(t, "restitution", f"{path}.restitution",
                                 check=_interval(0.0, 1.0, True, True)),
            friction=r.number(t, "friction", f"{path}.friction",
                              check=_interval(0.0, MAX_COEFFICIENT, True, True)),
            rolling_friction=r.number(t, "rolling_friction", f"{path}.rolling_friction", 0.0,
                                      _interval(0.0, MAX_COEFFICIENT, True, True)),
        ))
    return tuple(out)
