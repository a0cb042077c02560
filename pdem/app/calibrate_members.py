"""The members of a ``pdem calibrate`` evaluation: the measures a target may name, running an
evaluation's seeds (one or ``jobs`` at a time) and their statistics, and measuring recorded
members again (``--remeasure``). Used by :mod:`pdem.app.calibrate`."""
from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np

from pdem.app.sweep_members import REST_KINETIC_ENERGY, MemberError, member_doc, run_member

__all__ = ["MEASURES", "COMPARTMENT_MEASURES", "EXPERIMENT_MEASURES", "measure", "run_point",
           "seed_statistics", "remeasure"]

MEASURES = {"angle_of_repose": (0.0, 90.0), "packing_fraction": (0.0, 1.0),
            "time_to_rest": (0.0, math.inf)}
COMPARTMENT_MEASURES = {"angle": (0.0, 90.0), "left_angle": (0.0, 90.0),
                        "right_angle": (0.0, 90.0), "packing_fraction": (0.0, 1.0)}
# the calibration experiments' measures, read from the file each member's run writes
# (pdem.app.run.report_experiment): name -> (experiment, file, key, allowed range)
EXPERIMENT_MEASURES = {
    "drum_angle": ("drum", "drum.json", "mean_angle_deg", (0.0, 90.0)),
    "heap_angle": ("heap", "heap.json", "angle_deg", (0.0, 90.0)),
    "heap_com_angle": ("heap", "heap.json", "com_angle_deg", (0.0, 90.0)),
    "hopper_rate": ("hopper", "hopper.json", "rate", (0.0, math.inf)),
}


def measure(numbers: dict, name: str, folder: Path | None = None) -> float:
    """The value of target ``name`` in a member's numbers, or for an experiment's measure in
    the JSON file its run wrote in ``folder`` (NaN when not measured)."""
    if name in EXPERIMENT_MEASURES:
        _, file, key, _ = EXPERIMENT_MEASURES[name]
        path = None if folder is None else Path(folder) / file
        if path is None or not path.is_file():
            return math.nan
        v = json.loads(path.read_text(encoding="utf-8")).get(key)
    elif name in MEASURES:
        v = numbers.get(name)
    else:
        key, what = name.split(".", 1)
        v = numbers.get("compartments", {}).get(key, {}).get(what)
    return math.nan if v is None else float(v)


def run_point(source, values: dict, params, folder: Path, offsets, *, reduction, dt, duration,
              overrides, ranks, targets, log, jobs: int = 1) -> dict:
    """The members at parameter ``values`` with the seed ``offsets`` (``jobs`` of them at a
    time): per member its numbers of the targets, and per target the seed mean, sd and count."""
    sets = list(overrides) + [f"{k}={values[p.name]!r}" for p in params for k in p.keys]
    t0 = time.perf_counter()

    def one(j_off):
        j, off = j_off
        doc = member_doc(source, reduction, dt, off, duration, sets)
        m = run_member(doc, folder / f"seed{j}", ranks=ranks, log=lambda *a: None,
                       rest_threshold=REST_KINETIC_ENERGY)
        seeds = [b.get("seed") for key in ("particles", "inlets") for b in doc.get(key, [])
                 if "seed" in b]
        return {"offset": off, "seeds": seeds, "folder": str(folder / f"seed{j}"),
                "stable": bool(m.get("stable", True)), "reason": m.get("reason", ""),
                "wall_seconds": m.get("wall_seconds"), "note": m.get("angle_note", ""),
                "measures": {t.name: measure(m, t.name, folder / f"seed{j}") for t in targets}}

    if jobs > 1 and len(offsets) > 1:
        # each member is a subprocess, so threads only wait on them; map keeps the seed order
        from concurrent.futures import ThreadPoolExecutor
        with ThreadPoolExecutor(max_workers=min(jobs, len(offsets))) as pool:
            members = list(pool.map(one, enumerate(offsets)))
    else:
        members = [one(j_off) for j_off in enumerate(offsets)]
    return {"members": members, "elapsed_seconds": time.perf_counter() - t0,
            "measures": seed_statistics(members, targets)}


def seed_statistics(members: list, targets) -> dict:
    """Per target the seed mean, sample variance, sd and count of the members' finite values."""
    stats = {}
    for t in targets:
        xs = [m["measures"][t.name] for m in members if math.isfinite(m["measures"][t.name])]
        n = len(xs)
        mean = float(np.mean(xs)) if n else math.nan
        var = float(np.var(xs, ddof=1)) if n > 1 else math.nan
        stats[t.name] = {"mean": mean, "variance": var, "sd": math.sqrt(var)
                         if n > 1 else math.nan, "n": n}
    return stats


def remeasure(record: dict, targets, log) -> list:
    """Measure every recorded member again from its folder with this pdem's analysis (its run
    is not repeated) and recompute the seed statistics; ``member.json`` and the measure files
    (pile-*.json, ...) are rewritten. Returns one line per evaluation whose means changed, and
    appends an entry to ``record["remeasured"]``. MemberError for a folder that is gone."""
    from pdem import __version__
    from pdem.app.sweep_members import _json_safe, member_numbers
    from pdem.scene import load_scene
    changed = []
    for ev in record["evaluations"]:
        before = {t.name: ev["measures"][t.name]["mean"] for t in targets}
        for m in ev["members"]:
            folder = Path(m["folder"])
            if not (folder / "scene.toml").is_file():
                raise MemberError(f"--remeasure: {folder} (evaluation {ev['index'] + 1}) holds "
                                  "no scene.toml: its run cannot be measured again")
            numbers = member_numbers(folder, load_scene(folder / "scene.toml"),
                                     REST_KINETIC_ENERGY)
            numbers.update(stable=m["stable"], reason=m["reason"])
            (folder / "member.json").write_text(json.dumps(_json_safe(numbers), indent=2),
                                                encoding="utf-8")
            m["note"] = numbers.get("angle_note", "")
            m["measures"] = {t.name: measure(numbers, t.name, folder) for t in targets}
        ev["measures"] = seed_statistics(ev["members"], targets)
        diff = [f"{k} {before[k]:.4g} -> {ev['measures'][k]['mean']:.4g}" for k in before
                if not (before[k] == ev["measures"][k]["mean"]
                        or (math.isnan(before[k]) and math.isnan(ev["measures"][k]["mean"])))]
        if diff:
            line = (f"evaluation {ev['index'] + 1} ("
                    + ", ".join(f"{k} = {v:.4g}" for k, v in ev["parameters"].items())
                    + "): " + ", ".join(diff))
            changed.append(line)
            log("calibrate: remeasured " + line)
    record.setdefault("remeasured", []).append(
        {"time": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "pdem_version": __version__,
         "changed": changed})
    return changed
