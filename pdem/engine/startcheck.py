"""Start-up check of the time step: what the chosen dt does to every collision the scene can have.

Every :class:`pdem.engine.simulation.Simulation` runs :func:`check_time_step` when it is built (so
``pdem run``, library runs, in-process sweeps and studies all go through it), before anything
else is set up:

1. a step above ``[stability] max_dt_ratio`` Rayleigh times is refused (unless no pair can
   touch: a lone sphere without walls);
2. for every pair that can touch, one head-on impact at ``simulation.max_impact_speed`` is
   simulated through pdem itself (the micro-benchmark of :mod:`pdem.engine.impacts`: same kernels, the
   run's dt, stiffness reduction and contact model, including the rolling model and the pair's
   rolling friction):

   * particle-particle: every two particle kinds (material, radius) of the ``[[particles]]``
     blocks and ``[[inlets]]`` that have an ``[[interactions]]`` entry (a kind with itself only
     when the scene can hold two of it), the centre of mass at rest;
   * particle-wall: every particle kind against every wall material, normal to a plane.

   Each impact is started at :data:`CHECK_PHASES` places of contact onset within a step (at a
   few steps per contact the result depends on it); the worst counts. A pair fails when

   * its restitution is off by more than ``[stability] max_restitution_error`` (default 0.1,
     relative) from the contact model's restitution in the limit dt -> 0 (the requested e for
     ``damping = "restitution"`` and for ``normal = "walton_braun"``; ``restitution_of_damping``
     of the model's damping ratio for ``"paper"``; 1 for ``"none"``), or
   * it leaves with more kinetic energy than it brought, by more than ``[stability]
     max_energy_gain`` (default 1e-3) of it: a passive contact only dissipates, so any larger
     gain is energy created by the integrator (e = 0.98 on a glass wall at 2 t_Rayleigh comes back
     as 1.015, within the 10 % restitution limit but 3 % energy created), or
   * it cannot be simulated (non-finite state, no separation).

A refusal raises :class:`TimeStepError`, a :class:`pdem.scene.SceneError` (``pdem run``: exit
2), naming each failing pair, its error, the largest step at which that pair passes and the
largest step at which every pair passes, both found by bisection on dt with the same impacts
(halving until a step passes, then bisecting between it and the last failing one: the error
need not grow monotonically with dt, so this is the largest passing step of that bracket; the
number printed is exactly the one checked). ``pdem run --force`` / ``Simulation(...,
force=True)`` runs anyway (the measured rows are still reported).

Why: velocity Verlet with a few steps per contact mis-damps collisions or creates energy
(at 1.9 t_Rayleigh, e = 0.98 comes back as 1.5 at 3 m/s; e = 0.5 at 2 t_R as 0.8; e = 0.1 at
0.5 t_R as 0.066) without any overlap or energy alarm of a large scene firing.

Cost: each distinct (pair, contact settings, speed, dt) is measured once per process and
cached. On the default sandpile (one particle kind, one wall material: 10 micro-impacts of
about 10 steps each) it adds 0.17 s to building the Simulation (0.5 s in a fresh process,
which also loads the micro-runs' compiled kernels), against 2.5 s for building it without the
check (2-core machine under load, 2026-12-17); a refusal adds the bisection (0.5 to 4 s
measured in tests/test_extremes.py).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional

from pdem.engine import impacts
from pdem.engine.packings import kind_counts
from pdem.scene import MIN_DT_FRACTION, Interaction, Material, SceneError

# Onset of contact within a step, as the fraction of a step of travel beyond 2 steps at which
# the surfaces start apart (pdem.engine.impacts.impact_scene_text); five evenly spaced places.
CHECK_PHASES = (0.0, 0.2, 0.4, 0.6, 0.8)

# Why [stability] max_energy_gain (pdem.scene) defaults to 1e-3 of the impact's kinetic
# energy: the elastic limit (e = 1) leaves velocity Verlet an energy error of either sign that
# shrinks with the steps per contact; for the sandpile's alumina at reduction 10, 3 m/s,
# e = 1, worst of three phases, it is |gain| <= 1.4e-4 at 0.2 t_Rayleigh, 5e-4 at 0.5 t_R,
# 4.7e-3 at 0.95 t_R. 1e-3 accepts the integration error of a resolved elastic contact and
# refuses a contact that comes back with more energy than that.

BISECTION_RATIO = 1.02     # bisection ends when the passing and the failing step are 2 % apart
SEARCH_FLOOR = 1e-3        # give up looking below 1e-3 of the refused step

_CACHE: dict = {}


class TimeStepError(SceneError):
    """The time step is refused at start-up (exit 2). ``rows``: the failing pairs (dicts of
    :func:`impact_check`), ``suggested_dt``: the step [s] found by bisection at which every
    pair passes the check (None when none was found)."""

    def __init__(self, message: str, rows: list, suggested_dt: Optional[float]):
        super().__init__(message)
        self.rows = rows
        self.suggested_dt = suggested_dt


@dataclass(frozen=True)
class ContactPair:
    """One kind of contact: sphere (material_a, radius_a) against sphere (material_b, radius_b)
    or, with ``radius_b = None``, against a wall of material_b."""
    material_a: Material
    radius_a: float
    material_b: Material
    radius_b: Optional[float]
    interaction: Interaction

    @property
    def kind(self) -> str:
        return "pw" if self.radius_b is None else "pp"

    @property
    def label(self) -> str:
        a = f"{self.material_a.name} (R = {self.radius_a:.4g} m)"
        if self.radius_b is None:
            return f"particle-wall {a} on {self.material_b.name} wall"
        return f"particle-particle {a} - {self.material_b.name} (R = {self.radius_b:.4g} m)"


def contact_pairs(scene) -> list:
    """Every :class:`ContactPair` the scene can produce (see the module docstring)."""
    mats = {m.name: m for m in scene.materials}
    inter = {it.materials: it for it in scene.interactions}
    counts = kind_counts(scene)
    kinds = sorted(counts)
    pairs = []
    for a, (ma, ra) in enumerate(kinds):
        for mb, rb in kinds[a:]:
            if (mb, rb) == (ma, ra) and counts[(ma, ra)] < 2:
                continue            # a single sphere of its kind never meets itself
            it = inter.get(tuple(sorted((ma, mb))))
            if it is not None:
                pairs.append(ContactPair(mats[ma], ra, mats[mb], rb, it))
    wall_materials = list(dict.fromkeys(w.material for w in scene.walls))
    for ma, ra in kinds:
        for mw in wall_materials:
            it = inter.get(tuple(sorted((ma, mw))))
            if it is not None:
                pairs.append(ContactPair(mats[ma], ra, mats[mw], None, it))
    return pairs


def model_restitution(contact, requested: float) -> float:
    """The restitution the contact model gives in the limit dt -> 0 for a requested e
    (pdem.core.damping: exact for ``"restitution"``, the clipped law's value for ``"paper"``,
    1 for ``"none"``; exact for ``normal = "walton_braun"``, whose hysteresis gives e =
    sqrt(K1 / K2) at any speed, Walton & Braun 1986)."""
    if contact.damping == "restitution" or contact.normal == "walton_braun":
        return requested
    from pdem.core.damping import damping_ratio, restitution_of_damping
    return restitution_of_damping(damping_ratio(contact.damping, contact.normal, requested),
                                  contact.normal)


def _setup(scene, pair: ContactPair) -> dict:
    pp = pair.kind == "pp"
    return {"material": pair.material_a, "radius": pair.radius_a,
            "material_b": pair.material_b if pp else None, "radius_b": pair.radius_b,
            "pp": pair.interaction if pp else None, "pw": None if pp else pair.interaction,
            "wall_material": None if pp else pair.material_b,
            "speed": float(scene.simulation.max_impact_speed), "contact": scene.contact,
            "stability": scene.stability}


def measure_pair(scene, pair: ContactPair, dt: float, simulation_class) -> dict:
    """The pair's impact at step dt, worst of :data:`CHECK_PHASES` (cached). Row keys: pair,
    kind, requested, target, measured, error, energy_gain, steps, stable, reason, speed."""
    key = (pair, scene.contact, float(scene.simulation.max_impact_speed), float(dt))
    hit = _CACHE.get(key)
    if hit is not None:
        return dict(hit)
    setup = _setup(scene, pair)
    requested = pair.interaction.restitution
    target = model_restitution(scene.contact, requested)
    row = {"pair": pair.label, "kind": "particle-wall" if pair.kind == "pw" else "particle-particle",
           "requested": requested, "target": target, "measured": math.nan, "error": 0.0,
           "energy_gain": -math.inf, "steps": None, "stable": True, "reason": "",
           "speed": setup["speed"]}
    for phase in CHECK_PHASES:
        try:
            text = impacts.impact_scene_text(setup, scene.contact.stiffness_reduction, dt, pair.kind,
                                     phase=phase, monitor=False)
            res = impacts.run_impact(text, pair.kind, simulation_class)
        except Exception as exc:  # noqa: BLE001 - a step this bad can break the micro-run itself
            res = {"restitution": math.nan, "steps": 0, "stable": False, "energy_ratio": math.nan,
                   "reason": f"the impact could not be simulated ({type(exc).__name__}: {exc})"}
        e = res["restitution"]
        if not res["stable"] or not math.isfinite(e):
            row.update(stable=False, error=math.inf, measured=e,
                       reason=res["reason"] or "no result")
            break
        error = abs(e - target) / target if target > 0 else abs(e)
        if error >= row["error"]:
            row["error"], row["measured"] = error, e
        row["energy_gain"] = max(row["energy_gain"], res["energy_ratio"] - 1.0)
        row["steps"] = res["steps"] if row["steps"] is None else min(row["steps"], res["steps"])
    _CACHE[key] = dict(row)
    return row


def passes(row: dict, stability) -> bool:
    """Whether a row of :func:`measure_pair` is within the scene's [stability] limits."""
    return (row["stable"] and row["error"] <= stability.max_restitution_error
            and not row["energy_gain"] > stability.max_energy_gain)


def impact_check(scene, dt: float, simulation_class) -> list:
    """One row (see :func:`measure_pair`, plus ``passed``) per contact pair of the scene."""
    rows = []
    for pair in contact_pairs(scene):
        row = measure_pair(scene, pair, dt, simulation_class)
        row["passed"] = passes(row, scene.stability)
        rows.append(row)
    return rows


def _floor_digits(x: float, digits: int = 3) -> float:
    """x rounded down to ``digits`` significant digits, as the float its decimal text parses to
    (so that the printed step is exactly the one checked)."""
    k = math.floor(math.log10(x)) - (digits - 1)
    mant = math.floor(x / 10.0 ** k)
    value = float(f"{mant}e{k}")
    if value > x:                       # floating point: one unit down
        value = float(f"{mant - 1}e{k}")
    return value


def largest_passing_dt(scene, pair: ContactPair, dt: float, simulation_class) -> Optional[float]:
    """The largest step below dt (at which the pair fails) at which the pair passes, to within
    :data:`BISECTION_RATIO`: halving until a step passes, then bisection (geometric) between it
    and the last failing one. None when nothing down to SEARCH_FLOOR x dt passes."""
    hi, lo = dt, dt
    while True:
        lo *= 0.5
        if lo < SEARCH_FLOOR * dt:
            return None
        if passes(measure_pair(scene, pair, lo, simulation_class), scene.stability):
            break
        hi = lo
    while hi / lo > BISECTION_RATIO:
        mid = math.sqrt(lo * hi)
        if passes(measure_pair(scene, pair, mid, simulation_class), scene.stability):
            lo = mid
        else:
            hi = mid
    return lo


def suggest_dt(scene, dt: float, failing: list, simulation_class) -> Optional[float]:
    """The largest step (3 significant digits, rounded down) below dt at which every pair of
    the scene passes, starting from the pairs ``failing`` at dt; None if none is found."""
    pairs = contact_pairs(scene)
    bad = [p for p in pairs if p.label in {r["pair"] for r in failing}]
    at = dt
    for _ in range(8):
        found = [largest_passing_dt(scene, p, at, simulation_class) for p in bad]
        if not found or any(f is None for f in found):
            return None
        at = _floor_digits(min(found))
        bad = [p for p in pairs if not passes(measure_pair(scene, p, at, simulation_class), scene.stability)]
        if not bad:
            return at
    return None


def _fmt_step(dt: float) -> str:
    return f"{dt:.3g} s"


def format_row(r: dict) -> str:
    if not r["stable"] or not math.isfinite(r["measured"]):
        return f"{r['pair']}: failed ({r['reason'] or 'no result'})"
    model = (f", model {r['target']:.4g} at dt -> 0" if r["target"] != r["requested"] else "")
    gain = r["energy_gain"]
    energy = f", {gain:.2%} of its kinetic energy created" if gain > 0 else ""
    return (f"{r['pair']}: e = {r['measured']:.4g} (requested {r['requested']:g}{model}, error "
            f"{r['error']:.1%}{energy}, {r['steps']} step(s) in contact)")


def format_rows(rows: list) -> str:
    return "; ".join(format_row(r) for r in rows)


def check_time_step(model, timestep, *, simulation_class, force: bool = False, log=None) -> list:
    """The start-up check (module docstring) of the resolved scene ``model``
    (:class:`pdem.model.Model`) for a :class:`pdem.core.timestep.TimeStepReport`.

    ``simulation_class`` runs the micro-impacts (the Simulation being built passes its own
    class: this module cannot import it, see :mod:`pdem.engine.impacts`).
    Returns the rows of :func:`impact_check` (empty when the scene has no pair to test).
    Raises :class:`TimeStepError` on a refused step unless ``force``; with ``force`` a refused
    step is reported through ``log`` and run."""
    scene = model.scene
    dt = float(timestep.dt)
    ratio = dt / timestep.rayleigh if timestep.rayleigh > 0 else 0.0
    # floor: a Hertz impact lasts a few t_Rayleigh, so below MIN_DT_FRACTION x t_Rayleigh it
    # takes thousands of steps; much further down the impact check below exhausts its step
    # budget (pdem.engine.impacts.run_impact) after minutes and the run itself would crawl
    if 0.0 < ratio < MIN_DT_FRACTION:
        raise TimeStepError(
            f"dt = {dt:.3g} s is {ratio:.3g} x the Rayleigh time {timestep.rayleigh:.3g} s, "
            f"below the smallest supported {MIN_DT_FRACTION:g} x t_Rayleigh = "
            f"{MIN_DT_FRACTION * timestep.rayleigh:.3g} s (simulation.dt or --dt)", [], None)
    if not contact_pairs(scene):
        return []           # nothing can touch: no contact for the step to resolve
    ceiling = scene.stability.max_dt_ratio
    limit = scene.stability.max_restitution_error
    override = "pass --force (library: Simulation(..., force=True)) to run it anyway"
    if ratio > ceiling:
        if force:
            if log is not None:
                log(f"  warning: dt = {dt:.3g} s is {ratio:.2f} x the Rayleigh time, above "
                    f"stability.max_dt_ratio = {ceiling:g}: running because of --force")
        else:
            top = _floor_digits(ceiling * timestep.rayleigh)
            failing = [r for r in impact_check(scene, top, simulation_class) if not r["passed"]]
            best = top if not failing else suggest_dt(scene, top, failing, simulation_class)
            advice = (f"choose dt <= {_fmt_step(best)} (the largest step under the ceiling at "
                      "which every contact pair passes the start-up impact check)"
                      if best is not None else
                      f"choose dt <= {_fmt_step(top)}")
            raise TimeStepError(
                f"dt = {dt:.3g} s is {ratio:.2f} x the Rayleigh time {timestep.rayleigh:.3g} s, "
                f"above the ceiling stability.max_dt_ratio = {ceiling:g}; {advice}, or {override}",
                [], best)
    rows = impact_check(scene, dt, simulation_class)
    failing = [r for r in rows if not r["passed"]]
    if not failing:
        return rows
    if force:
        if log is not None:
            log(f"  warning: dt = {dt:.3g} s fails the start-up impact check "
                f"({format_rows(failing)}): running because of --force")
        return rows
    pairs = {p.label: p for p in contact_pairs(scene)}
    parts = []
    for r in failing:
        own = largest_passing_dt(scene, pairs[r["pair"]], dt, simulation_class)
        parts.append(format_row(r) + "; largest step within tolerance "
                     + (_fmt_step(_floor_digits(own)) if own is not None else "none found"))
    best = suggest_dt(scene, dt, failing, simulation_class)
    advice = (f"use dt <= {_fmt_step(best)} (every pair passes there)" if best is not None
              else "no smaller step was found at which every pair passes")
    raise TimeStepError(
        f"dt = {dt:.3g} s mis-resolves a {rows[0]['speed']:g} m/s impact of "
        f"{len(failing)} of {len(rows)} contact pair(s) (limits: stability.max_restitution_error "
        f"= {limit:g}, stability.max_energy_gain = {scene.stability.max_energy_gain:g}): "
        + "; ".join(parts)
        + f". {advice[0].upper() + advice[1:]}; python -m pdem sweep shows the trade; or "
        + override, failing, best)
