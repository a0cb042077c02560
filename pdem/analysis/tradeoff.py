"""The speed-accuracy trade of a sweep, computed from its rows (one dict per setting).

:func:`check_tolerance` judges one row against the limits, :func:`finalize` adds the columns
relative to the reference settings (tangential restitution and angle against the finest,
speed-up against the full model), :func:`pareto_front` and :func:`recommend` pick the settings
worth using. For seed ensembles, :func:`summarize_members` gives every setting the mean and 95 %
half-width over its seeds and :func:`compare_to_reference` the Welch difference of its angle to
the reference setting's, with a verdict (:mod:`pdem.analysis.statistics`). No input or output
here: the rows come from ``pdem.app.sweep`` and go to its report.
"""
from __future__ import annotations

import math

import numpy as np

from pdem.analysis.statistics import detectable_difference, mean_ci, verdict, welch

__all__ = ["PAPER_FULL_DT", "PAPER_REDUCED_DT", "PAPER_REDUCTION", "is_nan", "check_tolerance",
           "pareto_front", "finalize", "recommend", "reference_full", "SEED_QUANTITIES",
           "member_values", "summarize_members", "stats_reference", "compare_to_reference"]

PAPER_FULL_DT = 1e-6      # the paper's "initial" configuration (real moduli)
PAPER_REDUCED_DT = 1e-5   # the paper's "reduction 1" (E, G / 10)
PAPER_REDUCTION = 10.0


def is_nan(x) -> bool:
    """True for None and NaN (a value not measured)."""
    return x is None or (isinstance(x, float) and math.isnan(x))


def check_tolerance(row: dict, tol: dict) -> tuple:
    """(ok, list of failed criteria)."""
    failed = []
    if row.get("refused"):
        failed.append("refused at start-up")
    if not row["stable"]:
        failed.append("scene unstable")
    if not row["impacts_stable"]:
        failed.append("impacts stopped by the monitor")
    checks = {
        "restitution": row["restitution_error"],
        "overlap": row["max_overlap_ratio"],
        "angle": row["angle_error"],
        "energy": abs(row["elastic_energy_error"]) if not is_nan(row["elastic_energy_error"]) else math.nan,
        "tangential": row["tangential_restitution_error"],
    }
    for key, limit in tol.items():
        value = checks[key]
        if is_nan(value):
            if key == "angle" and is_nan(row["angle_of_repose"]):
                continue  # not measured (no pile module, scene skipped or stopped)
            if not failed:
                failed.append(f"{key} not measured")
        elif value > limit:
            failed.append(f"{key} {value:.3g} > {limit:.3g}")
    return not failed, failed


def pareto_front(points: list) -> list:
    """Indices of the (cost, error) points not dominated by another (lower cost and error)."""
    idx = sorted(range(len(points)), key=lambda i: (points[i][0], points[i][1]))
    front, best = [], math.inf
    for i in idx:
        if points[i][1] < best:
            front.append(i)
            best = points[i][1]
    return front


def finalize(rows: list, tol: dict) -> None:
    """Reference-relative columns (tangential, angle, speedup), max_overlap_ratio, tolerance."""
    if not rows:
        return
    ref = min(rows, key=lambda r: (r["reduction"], r["dt"]))
    full = reference_full(rows)
    for r in rows:
        r["tangential_restitution_error"] = abs(r["tangential_restitution"] - ref["tangential_restitution"])
        r["angle_error"] = abs(r["angle_of_repose"] - ref["angle_of_repose"])
        r["max_overlap_ratio"] = np.nanmax([r["max_overlap_ratio_impact"],
                                            r.get("max_overlap_ratio_scene", math.nan)]) \
            if not (is_nan(r["max_overlap_ratio_impact"]) and is_nan(r.get("max_overlap_ratio_scene"))) \
            else math.nan
        if full is not None and not is_nan(r["wall_seconds"]) and r["stable"] and r["wall_seconds"] > 0 \
                and not is_nan(full["wall_seconds"]):
            r["speedup"] = full["wall_seconds"] / r["wall_seconds"]
        else:
            r["speedup"] = math.nan
        ok, failed = check_tolerance(r, tol)
        r["within_tolerance"] = ok
        r["_failed"] = failed


def recommend(rows: list):
    """The setting ``sweep.md`` recommends: the fastest (least scene wall time) of the rows
    ``finalize`` marked within every tolerance; None when no row is, or none has a wall time
    (scene part skipped). Equal wall times go to the smaller stiffness reduction, then the
    smaller dt (the setting closer to the real material and the finer step)."""
    ok = [r for r in rows if r["within_tolerance"] and not is_nan(r["wall_seconds"])]
    if not ok:
        return None
    return min(ok, key=lambda r: (r["wall_seconds"], r["reduction"], r["dt"]))


def reference_full(rows: list):
    """The full-model row the speed-ups refer to: the smallest reduction at the paper's 1e-6 s
    if the sweep has it, else its smallest step."""
    rmin = min(r["reduction"] for r in rows)
    cands = [r for r in rows if r["reduction"] == rmin]
    paper = [r for r in cands if abs(r["dt"] / PAPER_FULL_DT - 1) < 0.02]
    pool = paper or cands
    stable = [r for r in pool if r["stable"] and not is_nan(r["wall_seconds"])]
    return min(stable or pool, key=lambda r: r["dt"]) if pool else None


# ------------------------------------------------------------------------------------------
# seed ensembles
# ------------------------------------------------------------------------------------------

SEED_QUANTITIES = ("angle_of_repose", "packing_fraction", "time_to_rest",
                   "final_max_kinetic_energy", "removed", "wall_seconds",
                   "particle_steps_per_second")
COMPARTMENT_QUANTITIES = ("angle", "left_angle", "right_angle", "packing_fraction")


def member_values(members: list) -> dict:
    """``{quantity: [value per stable member]}`` of :data:`SEED_QUANTITIES` and, per
    compartment ``key``, ``key_angle``, ``key_left_angle``, ``key_right_angle`` and
    ``key_packing_fraction``. A member stopped as unstable has no pile: it is left out."""
    stable = [m for m in members if m.get("stable", True)]
    values = {q: [float(m.get(q, math.nan)) for m in stable] for q in SEED_QUANTITIES}
    keys = []
    for m in members:
        keys += [k for k in m.get("compartments", {}) if k not in keys]
    for key in keys:
        for q in COMPARTMENT_QUANTITIES:
            values[f"{key}_{q}"] = [float(m.get("compartments", {}).get(key, {}).get(q, math.nan))
                                    for m in stable]
    return values


def summarize_members(members: list, level: float = 0.95) -> dict:
    """Per quantity of :func:`member_values`: ``<q>_mean`` and ``<q>_ci95`` (the Student-t
    half-width over the seeds, df = n - 1: :func:`pdem.analysis.statistics.mean_ci`), plus
    ``seeds`` (members run) and ``_values`` (the values, for :func:`compare_to_reference`)."""
    values = member_values(members)
    out = {"seeds": len(members), "_values": values}
    for q, xs in values.items():
        ci = mean_ci(xs, level)
        out[f"{q}_mean"] = ci.mean
        out[f"{q}_ci95"] = ci.half
    return out


def stats_reference(rows: list):
    """The reference of the seed comparison: the stiffest (smallest reduction), finest (smallest
    dt) setting that measured an angle of repose; None if none did."""
    measured = [r for r in rows if not is_nan(r.get("angle_of_repose_mean"))]
    return min(measured, key=lambda r: (r["reduction"], r["dt"])) if measured else None


def compare_to_reference(rows: list, level: float = 0.95) -> None:
    """Adds ``angle_difference`` (mean angle minus the reference's, deg), its Welch half-width
    ``angle_difference_ci95``, ``angle_detectable_difference`` (80 % power at 5 %:
    :func:`pdem.analysis.statistics.detectable_difference`) and ``verdict`` to every row."""
    ref = stats_reference(rows)
    for r in rows:
        r["angle_difference"] = r["angle_difference_ci95"] = math.nan
        r["angle_detectable_difference"] = math.nan
        if ref is None or is_nan(r.get("angle_of_repose_mean")):
            r["verdict"] = "not measured"
            continue
        d = welch(r["_values"]["angle_of_repose"], ref["_values"]["angle_of_repose"], level)
        r["angle_difference"], r["angle_difference_ci95"] = d.diff, d.half
        r["angle_detectable_difference"] = detectable_difference(d.se, d.df, level)
        r["verdict"] = "reference" if r is ref else verdict(d.diff, d.half, "deg", level)
