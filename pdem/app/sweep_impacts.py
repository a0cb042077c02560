"""The sweep's micro-benchmarks of one setting (stiffness reduction, time step) and the start-up
check's verdict on it.

At the scene's particle material, radius, interactions, contact model and
``simulation.max_impact_speed`` v (no gravity; :func:`pdem.engine.impacts.benchmark_setup`):

* head-on particle-particle impact at relative speed v and particle-wall impact at v: measured
  restitution and its relative error against the requested one, each the worst of three phases
  of the first contact step within a step (at coarse steps the result depends on where the
  contact starts between two steps);
* the largest overlap / radius ratio and the number of steps the contact lasts;
* the energy error of the same head-on impact made elastic (``damping = "none"``,
  KE_after / KE_before - 1; > 0 is energy created by the integrator);
* the tangential restitution -u_t'/u_t of the contact point of an oblique wall impact at 20 deg
  from the normal.

:func:`start_up_refusal` asks pdem's start-up check of the time step (pdem.engine.startcheck)
whether a run of the scene at the setting would be refused; :func:`suggested_step` also returns
the largest step below a refused one that the check's bisection finds accepted.
"""
from __future__ import annotations

import dataclasses
import math


from pdem.engine.impacts import impact_scene_text, run_impact
from pdem.engine.simulation import Simulation

__all__ = ["OBLIQUE_ANGLE_DEG", "PHASES", "micro_benchmarks", "scaled_scene",
           "start_up_refusal", "suggested_step"]

OBLIQUE_ANGLE_DEG = 20.0  # from the normal: tan 20 deg = 0.36 < 3.5 mu (1 + e) for mu >= 0.1
PHASES = (0.25, 0.5, 0.75)


def _measure(setup, reduction, dt, kind, reasons, label, **kw) -> dict:
    """One impact with pdem's stability monitor on; if the monitor stops it, the reason is
    recorded and the impact is measured again with the monitor relaxed, so that the columns
    show what that step produces (impacts_stable = False then marks the row)."""
    res = run_impact(impact_scene_text(setup, reduction, dt, kind, **kw), kind, Simulation)
    if not res["stable"]:
        reasons.append(f"{label}: {res['reason']}")
        res = run_impact(impact_scene_text(setup, reduction, dt, kind, monitor=False, **kw), kind,
                         Simulation)
        res["stopped"] = True
    return res


def micro_benchmarks(setup: dict, reduction: float, dt: float) -> dict:
    """All micro-benchmark columns for one setting (see the module docstring); ``_micro_reason``
    names the impacts the stability monitor stopped."""
    row = {"restitution_requested_pp": math.nan, "restitution_pp": math.nan,
           "restitution_error_pp": math.nan, "restitution_requested_pw": math.nan,
           "restitution_pw": math.nan, "restitution_error_pw": math.nan,
           "max_overlap_ratio_impact": 0.0, "elastic_energy_error": math.nan,
           "tangential_restitution": math.nan, "steps_per_contact": math.nan}
    reasons = []
    steps = []
    for kind in ("pp", "pw"):
        it = setup[kind]
        if it is None:
            continue
        row[f"restitution_requested_{kind}"] = it.restitution
        worst = None
        for phase in PHASES:
            res = _measure(setup, reduction, dt, kind, reasons, f"{kind} impact", phase=phase)
            row["max_overlap_ratio_impact"] = max(row["max_overlap_ratio_impact"], res["overlap"])
            if not res["stable"] or math.isnan(res["restitution"]):
                worst = None
                break
            steps.append(res["steps"])
            if worst is None or abs(res["restitution"] - it.restitution) > abs(worst - it.restitution):
                worst = res["restitution"]
        if worst is not None:
            row[f"restitution_{kind}"] = worst
            row[f"restitution_error_{kind}"] = (abs(worst - it.restitution) / it.restitution
                                                if it.restitution > 0 else abs(worst))
    errors = [row[f"restitution_error_{k}"] for k in ("pp", "pw") if setup[k] is not None]
    row["restitution_error"] = max(errors) if errors and not any(map(math.isnan, errors)) \
        else math.nan
    row["steps_per_contact"] = min(steps) if steps else math.nan
    if setup["pp"] is not None:
        worst = None
        for phase in PHASES:
            res = _measure(setup, reduction, dt, "pp", reasons, "elastic impact", phase=phase,
                           damping="none", restitution=1.0)
            if not res["stable"]:
                worst = None
                break
            err = res["energy_ratio"] - 1.0
            if worst is None or abs(err) > abs(worst):
                worst = err
        row["elastic_energy_error"] = worst if worst is not None else math.nan
    if setup["pw"] is not None:
        res = _measure(setup, reduction, dt, "pw", reasons, "oblique impact",
                       angle_deg=OBLIQUE_ANGLE_DEG)
        if res["stable"]:
            row["tangential_restitution"] = res["tangential"]
    row["impacts_stable"] = not reasons
    row["_micro_reason"] = "; ".join(reasons)
    return row


def scaled_scene(scene, reduction: float, dt: float):
    """The scene with ``contact.stiffness_reduction`` and ``simulation.dt`` replaced."""
    return dataclasses.replace(
        scene, contact=dataclasses.replace(scene.contact, stiffness_reduction=float(reduction)),
        simulation=dataclasses.replace(scene.simulation, dt=float(dt)))


def _time_step_error(scene, reduction: float, dt: float):
    """The TimeStepError pdem's start-up check (pdem.engine.startcheck.check_time_step, which
    every Simulation runs) raises for the scene at this reduction and step, or None."""
    from pdem.engine.generate import build_particles
    from pdem.engine.startcheck import TimeStepError, check_time_step
    from pdem.model import Model
    scaled = Model.from_scene(scaled_scene(scene, reduction, dt))
    ts = scaled.time_step(build_particles(scaled.scene), float(dt))
    try:
        check_time_step(scaled, ts, simulation_class=Simulation)
    except TimeStepError as exc:
        return exc
    return None


def start_up_refusal(scene, reduction: float, dt: float) -> str:
    """'' when pdem accepts dt for the scene at this reduction, else the refusal of its start-up
    check of the time step (pdem.engine.startcheck.check_time_step, which every Simulation runs)."""
    exc = _time_step_error(scene, reduction, dt)
    return "" if exc is None else str(exc)


def suggested_step(scene, reduction: float, dt: float) -> tuple:
    """``(step, refusal)``: ``(dt, '')`` when the start-up check accepts dt, else the largest
    step below dt at which every contact pair passes, found by the check's bisection
    (``TimeStepError.suggested_dt``, 3 significant digits; None when none was found), and the
    refusal of dt."""
    exc = _time_step_error(scene, reduction, dt)
    return (float(dt), "") if exc is None else (exc.suggested_dt, str(exc))
