"""The sweep's tables: ``sweep.csv`` (one row per setting) and ``sweep.md`` (the recommendation,
the seed statistics against the reference, what every coarser step costs, and the paragraph for
the README on the paper's configuration). The pictures: :mod:`pdem.app.sweep_figures`."""
from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np

from pdem.analysis.tradeoff import (PAPER_REDUCED_DT, PAPER_REDUCTION, is_nan, recommend,
                                    reference_full, stats_reference)
from pdem.app.sweep_impacts import OBLIQUE_ANGLE_DEG

__all__ = ["COLUMNS", "SEED_COLUMNS", "csv_columns", "fmt", "short", "write_csv", "paper_paragraph", "write_markdown"]

COLUMNS = [
    "reduction", "dt_fraction", "dt", "t_rayleigh", "steps_per_contact",
    "restitution_requested_pp", "restitution_pp", "restitution_error_pp",
    "restitution_requested_pw", "restitution_pw", "restitution_error_pw", "restitution_error",
    "max_overlap_ratio_impact", "elastic_energy_error", "tangential_restitution",
    "tangential_restitution_error", "impacts_stable",
    "scene_steps", "scene_time", "wall_seconds", "particle_steps_per_second",
    "final_max_kinetic_energy", "max_overlap_ratio_scene", "removed", "angle_of_repose",
    "angle_error", "max_overlap_ratio", "stable", "refused", "speedup", "within_tolerance",
    "reason",
]
# per-seed statistics (pdem.analysis.tradeoff.summarize_members / compare_to_reference)
SEED_COLUMNS = [
    "seeds", "angle_of_repose_mean", "angle_of_repose_ci95", "packing_fraction_mean",
    "packing_fraction_ci95", "time_to_rest_mean", "time_to_rest_ci95",
    "final_max_kinetic_energy_mean", "final_max_kinetic_energy_ci95", "removed_mean",
    "removed_ci95", "wall_seconds_mean", "wall_seconds_ci95", "particle_steps_per_second_mean",
    "particle_steps_per_second_ci95", "angle_difference", "angle_difference_ci95",
    "angle_detectable_difference", "verdict",
]
COMPARTMENT_COLUMNS = ("angle", "left_angle", "right_angle", "packing_fraction")


def csv_columns(rows: list) -> list:
    """:data:`COLUMNS`, :data:`SEED_COLUMNS`, then ``<compartment>_<quantity>_mean/_ci95`` of
    every compartment the members measured (e.g. ``left_angle_mean``, ``left_left_angle_ci95``
    for the left flank of the compartment left of a baffle)."""
    keys = []
    for r in rows:
        for m in r.get("_members", ()):
            keys += [k for k in m.get("compartments", {}) if k not in keys]
    extra = [f"{k}_{q}_{s}" for k in keys for q in COMPARTMENT_COLUMNS for s in ("mean", "ci95")]
    return COLUMNS + SEED_COLUMNS + extra


def short(reason: str, n: int = 170) -> str:
    reason = reason.split(";")[0] if reason else ""
    return reason if len(reason) <= n else reason[:n] + " ..."


def fmt(x, spec=".3g", pct=False) -> str:
    if isinstance(x, bool):
        return "yes" if x else "no"
    if is_nan(x):
        return "-"
    if pct:
        return f"{100 * x:.2f} %"
    return format(x, spec)


def write_csv(rows: list, path: Path) -> None:
    columns = csv_columns(rows)
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(columns)
        for r in rows:
            vals = []
            for c in columns:
                v = r.get(c, "")
                if isinstance(v, bool):
                    v = "true" if v else "false"
                elif isinstance(v, (float, np.floating)):
                    v = "" if math.isnan(v) else repr(float(v))
                elif isinstance(v, np.integer):
                    v = int(v)
                vals.append(v)
            w.writerow(vals)


def paper_paragraph(rows: list, scene_name: str, shortened: str, impact_speed: float) -> str:
    """The README sentence on the paper's configuration, or why it cannot be written."""
    red = [r for r in rows if r["reduction"] == PAPER_REDUCTION
           and abs(r["dt"] / PAPER_REDUCED_DT - 1) < 0.02]
    full = reference_full(rows)
    if not red or full is None or full["reduction"] != 1.0:
        return ("(The paper's point was not in this sweep: add `--reduction 1,10` and "
                "`--dt-fraction ...,1e-6s,1e-5s` to measure it.)")
    r = red[0]
    if r.get("refused"):
        speed = ("not run: pdem refuses this step at start-up (" + short(r["refusal"], 240)
                 + ")")
    elif is_nan(r["wall_seconds"]) or is_nan(full["wall_seconds"]):
        speed = "speed not measured (scene not run)"
    elif not r["stable"]:
        speed = "not faster in any useful sense: the scene run was stopped as unstable"
    else:
        speed = (f"{full['wall_seconds'] / r['wall_seconds']:.1f} times faster than the full "
                 f"model (reduction 1 at dt = {full['dt']:.3g} s = {full['dt_fraction']:.2f} t_R)")
    rest = (f"restitution off by {fmt(r['restitution_error_pp'], pct=True)} (particle-particle) "
            f"and {fmt(r['restitution_error_pw'], pct=True)} (particle-wall) at "
            f"{impact_speed:g} m/s" if not is_nan(r["restitution_error"])
            else "restitution not measurable (the impact benchmark diverged)")
    if not r["impacts_stable"]:
        first = r.get("_micro_reason", "").split(";")[0]
        crit = ("energy rise" if "energy rose" in first else "overlap limit" if "overlap" in first
                else "non-finite state" if "non-finite" in first else "monitor")
        rest += (f" (pdem's stability monitor stops such impacts: {crit}; the values are measured "
                 "with the monitor relaxed)")
    if is_nan(r["angle_of_repose"]):
        angle = "angle of repose not measured (" + (r.get("angle_note") or "no pile") + ")"
    elif shortened:
        angle = (f"angle of repose not meaningful on this shortened stretch (the particles have "
                 f"not formed a pile; the fitted surfaces differ by {r['angle_error']:.2f} deg)")
    else:
        angle = f"angle of repose by {r['angle_error']:.2f} deg"
    stab = ("not run (refused at start-up)" if r.get("refused") else "not run"
            if is_nan(r["wall_seconds"]) else "stable over the simulated stretch"
            if r["stable"] else f"stopped as unstable ({short(r['reason_scene'])})")
    return (f"Measured by `python -m pdem sweep` on the `{scene_name}` scene{shortened}: "
            f"reduction 10 at dt = 1e-5 s ({r['dt_fraction']:.2f} t_R, "
            f"{fmt(r['steps_per_contact'], '.0f')} steps per contact at "
            f"{impact_speed:g} m/s): {speed}; {rest}; {angle}; elastic-impact energy error "
            f"{fmt(r['elastic_energy_error'], pct=True)}; scene run {stab}.")


def _pm(mean, half, spec=".2f") -> str:
    if is_nan(mean):
        return "-"
    return format(mean, spec) + ("" if is_nan(half) else " +- " + format(half, spec))


def seed_section(rows: list, rest_threshold: float) -> list:
    """The markdown lines of the seed statistics (none when no member ran)."""
    run = [r for r in rows if r.get("_members")]
    if not run:
        return []
    ref = stats_reference(rows)
    comps = [k for k in run[0]["_members"][0].get("compartments", {})]
    lines = ["## The pile over the seeds", "",
             f"Each setting ran {run[0]['seeds']} member(s): member k is the scene with every "
             "inlet's and generated block's seed + k. Numbers are mean +- the 95 % half-width "
             "over the seeds (Student t, df = seeds - 1). Reference: "
             + (f"reduction {ref['reduction']:g}, dt = {ref['dt']:.3g} s (the stiffest, finest "
                "setting that measured an angle)" if ref is not None else "none (no angle measured)")
             + ". The difference to it is Welch's interval (Welch-Satterthwaite df); "
             "\"detectable\" is (t_0.975 + t_0.80) x its SE, the difference this many seeds "
             "find with 80 % power.", "",
             "| setting | seeds | angle [deg] | " + " | ".join(f"{k} angle (left / right flank)"
                                                          for k in comps)
             + " | packing fraction | time to rest [s] | final max KE [J] | removed | wall [s] | "
             "particle-steps/s | angle - ref. [deg] | detectable [deg] | verdict |",
             "|" + "---|" * (12 + len(comps))]
    for r in run:
        per = " | ".join(
            f"{_pm(r.get(f'{k}_angle_mean'), r.get(f'{k}_angle_ci95'), '.1f')} "
            f"({_pm(r.get(f'{k}_left_angle_mean'), r.get(f'{k}_left_angle_ci95'), '.1f')} / "
            f"{_pm(r.get(f'{k}_right_angle_mean'), r.get(f'{k}_right_angle_ci95'), '.1f')})"
            for k in comps)
        lines.append(
            f"| R {r['reduction']:g}, dt {r['dt']:.3g} s | {r['seeds']} | "
            f"{_pm(r['angle_of_repose_mean'], r['angle_of_repose_ci95'])} | "
            + (per + " | " if comps else "")
            + f"{_pm(r['packing_fraction_mean'], r['packing_fraction_ci95'], '.4f')} | "
            f"{_pm(r['time_to_rest_mean'], r['time_to_rest_ci95'], '.3g')} | "
            f"{_pm(r['final_max_kinetic_energy_mean'], r['final_max_kinetic_energy_ci95'], '.2g')} | "
            f"{_pm(r['removed_mean'], r['removed_ci95'], '.3g')} | "
            f"{_pm(r['wall_seconds_mean'], r['wall_seconds_ci95'], '.3g')} | "
            f"{_pm(r['particle_steps_per_second_mean'], r['particle_steps_per_second_ci95'], '.3g')} | "
            f"{_pm(r['angle_difference'], r['angle_difference_ci95'])} | "
            f"{fmt(r['angle_detectable_difference'], '.2f')} | {r['verdict']} |")
    lines += ["",
              "- angle: the mean of the two flank angles of the main compartment's pile (the "
              "compartment with the most particles; pdem.analysis.settled.pile_angles) in the "
              "last frame.",
              "- packing fraction: solid volume of the main compartment's spheres over the volume "
              "under its free surface across the box (pdem.analysis.settled.packing_fraction; it "
              "counts the voids of the rough top layer).",
              f"- time to rest: the first time from which the largest particle kinetic energy "
              f"stays below {rest_threshold:g} J to the end (\"-\": not at rest by the end).",
              "- wall time: the stepping loop of one member, summed over its restarts; "
              "particle-steps/s: particles x steps over the diagnostics rows, over that time.",
              ""]
    return lines


def write_markdown(rows: list, path: Path, *, scene, command: str, tol: dict, shortened: str,
                   notes: list, impact_speed: float,
                   rest_threshold: float = math.nan) -> str:
    lines = [f"# pdem sweep: {scene.name}", "", f"Command: `{command}`", "",
             f"Scene: `{scene.source}` ({len(rows)} settings). Micro-benchmarks at "
             f"{impact_speed:g} m/s (scene.simulation.max_impact_speed)."]
    if shortened:
        lines += ["", f"**Scene part{shortened}**: wall times, speed-ups, the angle of repose and "
                      "the scene's stability refer to that only, not to a full run."]
    lines += ["", "Tolerances: " + ", ".join(f"{k} <= {v:g}{' deg' if k == 'angle' else ''}"
                                             for k, v in tol.items()) + ".", ""]
    best = recommend(rows)
    lines.append("## Recommendation")
    lines.append("")
    if best is not None:
        lines.append(f"Fastest setting within the tolerances: **reduction {best['reduction']:g}, "
                     f"dt = {best['dt']:.3g} s ({best['dt_fraction']:.3g} t_R)**: "
                     f"{best['wall_seconds']:.1f} s, {fmt(best['speedup'], '.1f')}x the full "
                     f"model; restitution error {fmt(best['restitution_error'], pct=True)}, "
                     f"overlap {fmt(best['max_overlap_ratio'], pct=True)}, "
                     f"{fmt(best['steps_per_contact'], '.0f')} steps per contact.")
    else:
        lines.append("No setting of this sweep meets every tolerance; see the failures below.")
    lines += ["", "## Paper's configuration (for the README)", "",
              paper_paragraph(rows, scene.name, shortened, impact_speed), "", "## All settings", "",
              "| reduction | dt [s] | dt/t_R | steps/contact | e error pp | e error pw | "
              "overlap | elastic energy err | tang. e (err) | wall [s] | speed-up | "
              "particle-steps/s | angle [deg] | stable | within tol. |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(
            f"| {r['reduction']:g} | {r['dt']:.3g} | {r['dt_fraction']:.3g} | "
            f"{fmt(r['steps_per_contact'], '.0f')} | {fmt(r['restitution_error_pp'], pct=True)} | "
            f"{fmt(r['restitution_error_pw'], pct=True)} | {fmt(r['max_overlap_ratio'], pct=True)} | "
            f"{fmt(r['elastic_energy_error'], pct=True)} | {fmt(r['tangential_restitution'])} "
            f"({fmt(r['tangential_restitution_error'])}) | {fmt(r['wall_seconds'], '.2f')} | "
            f"{fmt(r['speedup'], '.2f')} | {fmt(r['particle_steps_per_second'], '.3g')} | "
            f"{fmt(r['angle_of_repose'], '.1f')} | "
            f"{'refused' if r.get('refused') else fmt(r['stable'])} | "
            f"{'yes' if r['within_tolerance'] else 'no: ' + ', '.join(r['_failed'])} |")
    lines += [""] + seed_section(rows, rest_threshold) + ["## What each coarser step costs", ""]
    for red in sorted({r["reduction"] for r in rows}):
        sel = sorted((r for r in rows if r["reduction"] == red), key=lambda r: r["dt"])
        for a, b in zip(sel, sel[1:]):
            gain = (a["wall_seconds"] / b["wall_seconds"]
                    if not is_nan(a["wall_seconds"]) and not is_nan(b["wall_seconds"])
                    and b["wall_seconds"] > 0 and b["stable"] else math.nan)
            text = (f"- reduction {red:g}, {a['dt_fraction']:.3g} -> {b['dt_fraction']:.3g} t_R "
                    f"(dt {a['dt']:.3g} -> {b['dt']:.3g} s): "
                    + (f"{gain:.2f}x faster; " if not is_nan(gain) else "")
                    + f"restitution error {fmt(a['restitution_error'], pct=True)} -> "
                    f"{fmt(b['restitution_error'], pct=True)}, overlap "
                    f"{fmt(a['max_overlap_ratio'], pct=True)} -> "
                    f"{fmt(b['max_overlap_ratio'], pct=True)}, elastic energy error "
                    f"{fmt(a['elastic_energy_error'], pct=True)} -> "
                    f"{fmt(b['elastic_energy_error'], pct=True)}, tangential restitution "
                    f"{fmt(a['tangential_restitution'])} -> {fmt(b['tangential_restitution'])}, "
                    f"steps per contact {fmt(a['steps_per_contact'], '.0f')} -> "
                    f"{fmt(b['steps_per_contact'], '.0f')}")
            if not b["impacts_stable"]:
                text += (f"; pdem's stability monitor stops the impacts at the coarser step "
                         f"({short(b['_micro_reason'])}; their values above are measured with "
                         "the monitor relaxed)")
            if b.get("refused"):
                text += (f"; pdem refuses the coarser step at start-up "
                         f"({short(b['refusal'])})")
            if not b["stable"]:
                text += f"; the scene run is stopped as unstable ({short(b['reason_scene'])})"
            lines.append(text + ".")
    lines += ["", "## Notes", "",
              "- restitution error: |e_measured - e_requested| / e_requested, worst of three "
              "phases of contact onset within a step, head-on.",
              f"- tangential restitution: -u_t'/u_t of the contact point, wall impact at "
              f"{OBLIQUE_ANGLE_DEG:g} deg from the normal; error against the finest setting "
              "(smallest reduction, smallest step).",
              "- speed-up: wall time of the full-model reference (smallest reduction, at the "
              "paper's 1e-6 s when swept, else its smallest step) over the setting's.",
              "- impacts_stable = no: pdem's stability monitor stops the impact benchmark at that "
              "step; its columns then hold what the step produces with the monitor relaxed. "
              "stable = no: the monitor stopped the scene run (reason column).",
              "- refused: pdem's start-up check of the time step (pdem.engine.startcheck: every "
              "contact pair's impact at max_impact_speed, and the max_dt_ratio ceiling) refuses "
              "the step, so the scene part is not run; the micro-benchmark columns still show "
              "what the step does."]
    lines += [f"- {n}" for n in notes]
    text = "\n".join(lines) + "\n"
    path.write_text(text, encoding="utf-8")
    return text
