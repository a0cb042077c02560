"""The tables of ``python -m pdem study paper`` (:mod:`pdem.app.study`): ``study.csv`` (one row per
case, :func:`write_csv`) and the text of ``report.md`` (:func:`write_report`): the paper's
question answered in sentences, the members finished and missing, the pile over the seeds, the
comparison with "initial", what each case's step does to an impact, and the pictures
(:mod:`pdem.app.study_figures`). Every number comes from the cases' records (their members'
``member.json`` numbers and the micro-benchmarks); a case without finished members has none.
"""
from __future__ import annotations

import csv
import math
from pathlib import Path

from pdem.app.study_figures import SNAPSHOT_TIMES, legend
from pdem.app.text import duration, number

__all__ = ["QUANTITIES", "csv_columns", "write_csv", "answers", "write_report"]

# (statistic, label, format) of the pile table and study.csv, in their order
QUANTITIES = (("angle_of_repose", "angle [deg]", ".2f"),
              ("packing_fraction", "packing fraction", ".4f"),
              ("time_to_rest", "time to rest [s]", ".3g"),
              ("final_max_kinetic_energy", "final max KE [J]", ".2g"),
              ("removed", "removed", ".3g"),
              ("wall_seconds", "wall time [s]", ".4g"),
              ("particle_steps_per_second", "particle-steps/s", ".3g"))
COMPARTMENT_QUANTITIES = ("angle", "left_angle", "right_angle", "packing_fraction")
MICRO_COLUMNS = ("restitution_requested_pp", "restitution_pp", "restitution_error_pp",
                 "restitution_requested_pw", "restitution_pw", "restitution_error_pw",
                 "elastic_energy_error", "max_overlap_ratio_impact", "steps_per_contact",
                 "impacts_stable")


def _stat(p: dict, key: str):
    s = p.get("stats") or {}
    return s.get(key, math.nan)


def _pm(mean, half, spec=".2f") -> str:
    if mean is None or not math.isfinite(mean):
        return "-"
    return format(mean, spec) + ("" if half is None or not math.isfinite(half)
                                 else " +- " + format(half, spec))


def _missing(p: dict) -> list:
    return [m for m in p.get("members", ()) if m["numbers"] is None]


# ------------------------------------------------------------------------------------------
# study.csv
# ------------------------------------------------------------------------------------------

def csv_columns(compartments) -> list:
    cols = ["key", "label", "reduction", "dt", "dt_fraction", "t_rayleigh", "dt_source",
            "refused", "run", "seeds", "seeds_finished", "seeds_unstable", "missing"]
    for q, _, _ in QUANTITIES:
        cols += [f"{q}_mean", f"{q}_ci95"]
    for k in compartments:
        for q in COMPARTMENT_QUANTITIES:
            cols += [f"{k}_{q}_mean", f"{k}_{q}_ci95"]
    cols += ["angle_difference", "angle_difference_ci95", "angle_detectable_difference",
             "verdict"]
    for k in compartments:
        cols += [f"{k}_angle_difference", f"{k}_angle_difference_ci95"]
    return cols + ["wall_time_ratio"] + list(MICRO_COLUMNS) + ["refusal"]


def _cell(v):
    if isinstance(v, bool):
        return "true" if v else "false"
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return ""
    return repr(float(v)) if isinstance(v, float) else v


def write_csv(path: Path, plans: list, compartments, seeds: int) -> None:
    """One row per case (:func:`csv_columns`); ``seeds`` is the number asked for, the means
    and half-widths are over ``seeds_finished`` stable members; empty: not measured."""
    cols = csv_columns(compartments)
    with open(path, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(cols)
        for p in plans:
            row = {k: p.get(k) for k in ("key", "label", "reduction", "dt", "dt_fraction",
                                         "t_rayleigh", "dt_source", "run")}
            row.update(refused=bool(p["refusal"]), refusal=p["refusal"],
                       seeds=seeds if p.get("run") else 0,
                       seeds_finished=p.get("finished", 0), seeds_unstable=p.get("unstable", 0),
                       missing="; ".join(f"seed {m['seed']}: {m['state']}" for m in _missing(p)))
            for c in cols:
                if c.endswith(("_mean", "_ci95")) and not c.startswith("angle_difference"):
                    row.setdefault(c, _stat(p, c))
            comp = p.get("comparison") or {}
            a = comp.get("angle_of_repose", {})
            row.update(angle_difference=a.get("difference"), angle_difference_ci95=a.get("ci95"),
                       angle_detectable_difference=a.get("detectable"),
                       verdict=("reference" if p["key"] == "initial" and p.get("stats")
                                else a.get("verdict", "")),
                       wall_time_ratio=comp.get("wall_time_ratio"))
            for k in compartments:
                d = comp.get(f"{k}_angle", {})
                row[f"{k}_angle_difference"] = d.get("difference")
                row[f"{k}_angle_difference_ci95"] = d.get("ci95")
            row.update({c: p.get("micro", {}).get(c) for c in MICRO_COLUMNS})
            w.writerow([_cell(row.get(c)) for c in cols])


# ------------------------------------------------------------------------------------------
# report.md
# ------------------------------------------------------------------------------------------

def _impact_sentence(p: dict) -> str:
    m = p.get("micro") or {}
    if not m:
        return ""
    parts = []
    if m.get("restitution_pp") is not None and math.isfinite(m["restitution_pp"]):
        parts.append(f"its head-on particle-particle impact comes back with e = "
                     f"{m['restitution_pp']:.4g} for the requested "
                     f"{m['restitution_requested_pp']:g} (error {number(m['restitution_error_pp'], pct=True)})")
    if m.get("restitution_pw") is not None and math.isfinite(m["restitution_pw"]):
        parts.append(f"the particle-wall impact with e = {m['restitution_pw']:.4g} "
                     f"(error {number(m['restitution_error_pw'], pct=True)})")
    if math.isfinite(m.get("elastic_energy_error", math.nan)):
        parts.append(f"an elastic impact leaves with {number(m['elastic_energy_error'], pct=True)} "
                     "more kinetic energy than it brought" if m["elastic_energy_error"] > 0 else
                     f"an elastic impact loses {number(-m['elastic_energy_error'], pct=True)} of "
                     "its kinetic energy")
    if math.isfinite(m.get("steps_per_contact", math.nan)):
        parts.append(f"a contact lasts {m['steps_per_contact']:.0f} step(s)")
    text = f"at {p['impact_speed']:g} m/s " + "; ".join(parts)
    if not m.get("impacts_stable", True):
        text += (" (pdem's stability monitor stops these impacts; the numbers are measured with "
                 "the monitor relaxed)")
    return text


def answers(record: dict) -> list:
    """The paper's question in sentences, one per case against "initial"."""
    plans = record["cases"]
    ref = next((p for p in plans if p["key"] == "initial"), None)
    out = []
    if ref is None:
        out.append("This study has no \"initial\" case, so nothing is compared with the real "
                   "stiffness.")
    elif not ref.get("stats"):
        out.append("No member of \"initial\" has finished yet, so nothing can be compared with "
                   "the real stiffness.")
    for p in plans:
        if p is ref:
            continue
        head = (f"**{p['label']}** (E and G / {p['reduction']:g}, dt = "
                + (f"{p['dt']:.3g} s = {p['dt_fraction']:.2f} t_Rayleigh)" if p["dt"] else "none)"))
        if p["dt"] is None:
            out.append(f"{head}: no step that pdem's start-up check accepts was found "
                       f"({p['dt_source']}).")
            continue
        if p["refusal"] and not p.get("run"):
            out.append(f"{head}: pdem's start-up check refuses this step, so it was not run "
                       f"(`--force` runs it); {_impact_sentence(p)}.")
            continue
        c = (p.get("comparison") or {}).get("angle_of_repose")
        if not p.get("stats"):
            out.append(f"{head}: no member has finished yet.")
            continue
        if p["finished"] == p["unstable"]:
            out.append(f"{head}: every finished member ({p['finished']}) was stopped as "
                       "unstable; no pile to compare."
                       + (f" pdem refuses this step at start-up; {_impact_sentence(p)}."
                          if p["refusal"] else ""))
            continue
        if ref is None or not ref.get("stats") or c is None:
            continue
        factor = p["reduction"] / ref["reduction"]
        seeds = (f"{c['n']} seed{'s' if c['n'] != 1 else ''} each" if c["n"] == c["n_reference"]
                 else f"{c['n']} and {c['n_reference']} seeds")
        if not math.isfinite(c["difference"]):
            text = f"{head}: the angle of repose was not measured on every side, no difference."
        elif math.isfinite(c["ci95"]):
            same = abs(c["difference"]) <= c["ci95"]
            text = (f"{head}: a {factor:g}x stiffness reduction changes the angle of repose by "
                    f"{c['difference']:+.2f} +- {c['ci95']:.2f} deg ({seeds}): "
                    + ("indistinguishable at 95 %." if same else "it differs at 95 %.")
                    + f" These seeds detect a true difference of {c['detectable']:.2f} deg "
                    "(80 % power, two-sided 5 % test).")
        else:
            text = (f"{head}: a {factor:g}x stiffness reduction changes the angle of repose by "
                    f"{c['difference']:+.2f} deg ({seeds}); the seed-to-seed scatter is not "
                    "measured, so this cannot be set against it (run with --seeds 2 or more).")
        # the step count is the cost that does not depend on what else the machine was doing
        text += f" It takes {p['dt'] / ref['dt']:.3g} times fewer steps"
        ratio = p["comparison"].get("wall_time_ratio", math.nan)
        if math.isfinite(ratio) and ratio > 0:
            text += (f" and {ratio:.2f} times less wall time" if ratio >= 1 else
                     f" and {1 / ratio:.2f} times more wall time") + (
                f" ({duration(_stat(p, 'wall_seconds_mean'))} against "
                f"{duration(_stat(ref, 'wall_seconds_mean'))} per member; wall times compare "
                "only between members that ran alone on the same machine)")
        text += "."
        if p.get("unstable"):
            text += (f" {p['unstable']} of its {p['finished']} finished member(s) were stopped "
                     "as unstable (no pile: left out of the numbers).")
        if p["refusal"]:
            text += f" pdem refuses this step at start-up (run with --force); {_impact_sentence(p)}."
        out.append(text)
    return out


def _members_section(record: dict) -> list:
    L = ["## Members", ""]
    total = sum(len(p.get("members", ())) for p in record["cases"])
    done = sum(p.get("finished", 0) for p in record["cases"])
    L.append(f"{done} of {total} member(s) finished ({record['seeds']} seed(s) asked per case"
             + ("" if record["run"] else "; --no-run: nothing was run") + "). Member k is the "
             "scene with every inlet's and generated block's seed + k.")
    L.append("")
    L.append("| case | folder | finished | missing |")
    L.append("|---|---|---|---|")
    for p in record["cases"]:
        if not p.get("run"):
            L.append(f"| {p['key']} | - | - | not run: "
                     + ("refused at start-up (--force runs it)" if p["refusal"] else "no step")
                     + " |")
            continue
        miss = "; ".join(f"seed {m['seed']}: {m['note'] or m['state']}" for m in _missing(p))
        fin = f"{p['finished']} of {len(p['members'])}"
        if p["finished"] < record["seeds"]:
            fin = f"**{fin}**"
        L.append(f"| {p['key']} | `{p['folder']}` | {fin} | {miss or '-'} |")
    L.append("")
    for p in record["cases"]:
        for m in p.get("members", ()):
            if m["state"] in ("unstable", "failed"):
                L.append(f"- {p['key']} seed {m['seed']} {m['state']}: {m['note']}")
    return L + [""]


def _pile_section(record: dict) -> list:
    comps = record["compartments"]
    L = ["## The pile over the seeds", "",
         "Mean +- the 95 % half-width over the finished, stable members (Student t, df = n - 1; "
         "one member: no half-width). The last frame of each member; angle: the mean of the "
         "flank angles of the main compartment's pile (the one holding the most particles; "
         "one flank where the pile leans on a wall or the baffle, \"-\" for the other).", ""]
    L.append("| case | n | " + " | ".join(lab for _, lab, _ in QUANTITIES) + " | "
             + " | ".join(f"{k}: angle (left / right flank) [deg], packing" for k in comps) + " |")
    L.append("|---|---|" + "---|" * (len(QUANTITIES) + len(comps)))
    if not any(p.get("stats") for p in record["cases"]):
        return L[:3] + ["(no finished member yet)", ""]
    for p in record["cases"]:
        if not p.get("stats"):
            continue
        n = p["finished"] - p["unstable"]
        cells = [_pm(_stat(p, f"{q}_mean"), _stat(p, f"{q}_ci95"), spec) for q, _, spec in QUANTITIES]
        for k in comps:
            cells.append(f"{_pm(_stat(p, f'{k}_angle_mean'), _stat(p, f'{k}_angle_ci95'), '.1f')} "
                         f"({_pm(_stat(p, f'{k}_left_angle_mean'), _stat(p, f'{k}_left_angle_ci95'), '.1f')} / "
                         f"{_pm(_stat(p, f'{k}_right_angle_mean'), _stat(p, f'{k}_right_angle_ci95'), '.1f')}), "
                         f"{_pm(_stat(p, f'{k}_packing_fraction_mean'), _stat(p, f'{k}_packing_fraction_ci95'), '.3f')}")
        L.append(f"| {p['key']} | {n} | " + " | ".join(cells) + " |")
    L += ["", "## Against initial", "",
          "Difference of the mean angles (case minus initial) with Welch's 95 % half-width "
          "(Welch-Satterthwaite df); \"detectable\": (t_0.975 + t_0.80) x its standard error, "
          "the true difference these seeds find with 80 % power; wall-time ratio: initial's "
          "mean wall time over the case's (> 1: the case is faster).", "",
          "| case | angle - initial [deg] | detectable [deg] | verdict | "
          + " | ".join(f"{k} angle - initial [deg]" for k in comps) + " | wall-time ratio |",
          "|---|---|---|---|" + "---|" * (len(comps) + 1)]
    if not any(p.get("comparison") for p in record["cases"]):
        L += ["(nothing to compare: \"initial\" and another case need a finished member each)"]
    for p in record["cases"]:
        c = p.get("comparison") or {}
        if not c:
            continue
        a = c["angle_of_repose"]
        L.append(f"| {p['key']} | {_pm(a['difference'], a['ci95'])} | {number(a['detectable'], '.2f')} "
                 f"| {a['verdict']} | "
                 + " | ".join(_pm(c[f'{k}_angle']['difference'], c[f'{k}_angle']['ci95']) for k in comps)
                 + f" | {number(c['wall_time_ratio'], '.2f')} |")
    return L + [""]


def _impact_section(record: dict) -> list:
    L = ["## What each step does to an impact", "",
         "The sweep's micro-benchmarks (pdem.app.sweep_impacts) at the scene's particle and wall "
         "materials and max_impact_speed, no gravity: restitution of a head-on impact "
         "(worst of three phases of contact onset within a step), the energy error of the same "
         "impact made elastic, the steps a contact lasts; and pdem's start-up check of the step "
         "(pdem.engine.startcheck).", "",
         "| case | R | dt [s] | dt / t_Rayleigh | how the step was chosen | e pp (error) | "
         "e pw (error) | elastic energy error | steps per contact | start-up check |",
         "|---|---|---|---|---|---|---|---|---|---|"]
    for p in record["cases"]:
        m = p.get("micro") or {}
        L.append(f"| {p['key']} | {p['reduction']:g} | {number(p['dt'], '.3g')} | "
                 f"{number(p['dt_fraction'], '.3g')} | {p['dt_source']} | "
                 f"{number(m.get('restitution_pp'), '.4g')} ({number(m.get('restitution_error_pp'), pct=True)}) | "
                 f"{number(m.get('restitution_pw'), '.4g')} ({number(m.get('restitution_error_pw'), pct=True)}) | "
                 f"{number(m.get('elastic_energy_error'), pct=True)} | {number(m.get('steps_per_contact'), '.0f')} | "
                 f"{'**refused**' if p['refusal'] else 'accepted'} |")
    L.append("")
    for p in record["cases"]:
        if p["refusal"]:
            L.append(f"The start-up check's refusal of {p['key']} (dt = {number(p['dt'], '.3g')} s):\n")
            L.append(f"> {p['refusal']}\n")
    return L


def write_report(record: dict, scene) -> str:
    """The text of ``report.md`` (module docstring)."""
    L = [f"# pdem study paper: what a stiffness reduction changes in the pile ({scene.name})", ""]
    L.append(f"pdem {record['pdem_version']}, {record['date']}; `{record['command']}`; scene "
             f"`{record['scene_source']}`; {record['ranks']} rank(s) per member on a machine "
             f"with {record['cpu_count']} CPU(s); this call took {duration(record['seconds'])}.")
    L.append("")
    total = sum(len(p.get("members", ())) for p in record["cases"])
    done = sum(p.get("finished", 0) for p in record["cases"])
    if done < total or not record["complete"]:
        L.append(f"**Incomplete: {done} of {total} member(s) have finished.** Every number below "
                 "is from the finished ones only; the missing ones are listed under Members.")
        L.append("")
    if record["short"]:
        L.append(f"**Short look**: {record['duration']:g} s of simulated time per member instead "
                 f"of the scene's {scene.simulation.duration:g} s: the pile may still be forming, "
                 "so its angle is that of a growing heap, not the settled angle of repose.")
        L.append("")
    L += ["## The paper's question", "",
          "Reference: Gemeli, Casarin & Trentin (2023) reduce the alumina's and glass's moduli "
          "tenfold (\"reduction 1\") to take a ten times larger step and judge by eye that the "
          "pile is the same. Here each case runs on several seeds, and a difference counts only "
          "beyond the seed-to-seed scatter.", ""]
    L += [f"- {s}" for s in answers(record)] + [""]
    L += _members_section(record) + _pile_section(record) + _impact_section(record)
    L += ["## Maximum kinetic energy (the paper's Figure 2)", ""]
    if "max_kinetic_energy.png" in record["files"]:
        L.append("Line: the median over the finished members of each case; band: their smallest "
                 "to largest value at each diagnostics time (a member stopped early holds its "
                 "last value).\n")
        L.append("![max kinetic energy](max_kinetic_energy.png)\n")
    else:
        L.append("(not drawn: no finished member)\n")
    L += ["## Side views", ""]
    snaps = [f for f in record["files"] if f.startswith("snapshot_")]
    if snaps:
        L.append("One finished member of every case (the first stable one), every sphere to "
                 "scale, coloured by "
                 "speed; the paper shows " + ", ".join(f"{t:g}" for t in SNAPSHOT_TIMES)
                 + " s (those within the simulated span) and the final state.\n")
        L += [f"![{f}]({f})\n" for f in snaps]
    else:
        L.append("(none: no finished member)\n")
    L += ["## Definitions", "",
          f"- time to rest: the first time from which the largest particle kinetic energy stays "
          f"below {record['rest']:g} J to the end (\"-\": not at rest by the end).",
          "- packing fraction: solid volume of the main compartment's spheres over the volume "
          "under its free surface (pdem.analysis.settled.packing_fraction).",
          "- wall time: the stepping loop of one member, summed over its restarts; "
          "particle-steps/s: particles x steps over that time.",
          "- verdict: \"indistinguishable at 95 %\" when the Welch interval of the difference "
          "holds 0 (pdem.analysis.statistics).",
          "- legends: " + "; ".join(legend(p) for p in record["cases"]) + ".", ""]
    L += [f"- {n}" for n in record["notes"]]
    L += ["## Files", "",
          "- `study.csv`: one row per case; `study.json`: every number, each member's too",
          "- `runs/<case>/seed<k>/` (or the adopted folders): each member's run folder "
          "(scene.toml, diagnostics.csv, particles.h5/.xmf, checkpoint.h5, member.json, "
          "pile-<compartment>.json, run.log)", ""]
    return "\n".join(L)
