"""The outputs of ``pdem calibrate`` (:mod:`pdem.app.calibrate`): ``calibration.json`` (saved
after every evaluation; read back by ``--resume``), ``calibrated.toml`` and ``report.md``.

``calibration.json``: ``settings`` (what a resumed calibration must share), ``evaluations``
(each: index, parameters, why it was chosen, its members with seed offset, the seeds the scene
got, folder, stability, wall time of the stepping loop and the measured targets, the seed mean,
variance and count per target, and the elapsed wall time of the evaluation), ``progress`` (after
each evaluation: the posterior mode, the emulator's prediction there and the probability that
the target is hit), ``pooled_variance`` per target, ``stopped`` ("reached" or "budget"),
``best`` (the calibrated parameters), ``posterior`` (per parameter: mode, mean, sd, 95 %
credible interval, the marginal density on the grid; the correlation matrix), ``prediction``
(per target at ``best``) and ``confirmation`` (per stiffness: members, means, 95 % intervals,
the paired difference to the calibration's stiffness with a verdict).
"""
from __future__ import annotations

import datetime as _dt
import json
import math
import os
from pathlib import Path

import numpy as np

from pdem import __version__
from pdem.analysis.statistics import mean_ci, verdict
from pdem.app.errors import UsageError
from pdem.app.text import number

__all__ = ["new_record", "load_record", "save_record", "state_line", "summarize",
           "calibrated_toml", "write_outputs"]

RECORD = "calibration.json"


def new_record(settings: dict, scene) -> dict:
    return {"command": "pdem calibrate", "pdem_version": __version__, "scene": scene.name,
            "started": _dt.datetime.now().isoformat(timespec="seconds"),
            "settings": settings, "evaluations": [], "progress": [], "pooled_variance": {}}


def _nan(x):
    if isinstance(x, dict):
        return {k: _nan(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_nan(v) for v in x]
    return math.nan if x is None else x


def load_record(out_dir: Path, settings: dict, resume: bool):
    """The record in ``out_dir`` to continue (``resume``), None to start afresh; UsageError for
    a record without ``--resume`` or with other settings."""
    path = Path(out_dir) / RECORD
    if not path.is_file():
        return None
    if not resume:
        raise UsageError(f"--out {out_dir}: holds a calibration ({RECORD}); continue it with "
                         "--resume or choose another --out")
    try:
        record = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise UsageError(f"--resume: {path} cannot be read ({exc})") from None
    old = record.get("settings", {})
    for key, value in settings.items():
        if json.loads(json.dumps(value)) != old.get(key):
            raise UsageError(f"--resume: {path} was made with another {key} "
                             f"({old.get(key)!r}, now {value!r}); use the calibration's "
                             "options or another --out")
    for ev in record["evaluations"]:
        ev["measures"] = _nan(ev["measures"])
        for m in ev["members"]:
            m["measures"] = _nan(m["measures"])
    record.setdefault("progress", [])
    return record


def save_record(out_dir: Path, record: dict) -> None:
    """``calibration.json``, written atomically (the emulator objects left out)."""
    keep = {k: v for k, v in record.items() if k not in ("gps", "posterior_full")}
    tmp = Path(out_dir) / (RECORD + ".tmp")
    tmp.write_text(dumps(keep), encoding="utf-8")
    os.replace(tmp, Path(out_dir) / RECORD)


def _prediction(gps, targets, params, values: dict) -> dict:
    from pdem.analysis.calibration import hit_probability
    u = np.array([(values[p.name] - p.lo) / (p.hi - p.lo) for p in params])
    out = {}
    for gp, t in zip(gps, targets):
        mu, s = gp.predict(u[None, :])
        out[t.name] = {"mean": float(mu[0]), "sd": float(s[0]),
                       "hit_probability": hit_probability(gp, t, u)}
    return out


def state_line(gps, post, targets, params) -> dict:
    """The posterior mode after an evaluation, the prediction there, and a one-line text."""
    values = {p.name: float(v) for p, v in zip(params, post["mode_values"])}
    pred = _prediction(gps, targets, params, values)
    text = (", ".join(f"{k} = {v:.3g}" for k, v in values.items()) + " -> "
            + ", ".join(f"{t.name} {pred[t.name]['mean']:.4g} +- {1.96 * pred[t.name]['sd']:.2g}"
                        f" (P(within +-{t.tolerance:g}) = {pred[t.name]['hit_probability']:.2f})"
                        for t in targets))
    return {"mode": values, "prediction": pred, "text": text}


def summarize(record: dict, targets, params, best: dict) -> None:
    """``posterior``, ``prediction`` and the confirmation statistics into ``record``."""
    post, gps = record["posterior"], record["gps"]
    record["posterior_full"] = post
    d = len(params)
    summary = {"parameters": {}, "correlation": post["correlation"].tolist()}
    pts, w = post["points"], post["weights"]
    for j, p in enumerate(params):
        span = p.hi - p.lo
        axis = np.unique(pts[:, j])
        marginal = np.array([w[pts[:, j] == a].sum() for a in axis]) if d > 1 else w
        summary["parameters"][p.name] = {
            "range": [p.lo, p.hi], "mode": float(post["mode_values"][j]),
            "mean": float(p.lo + post["mean"][j] * span), "sd": float(post["sd"][j] * span),
            "lo95": float(p.lo + post["lo95"][j] * span),
            "hi95": float(p.lo + post["hi95"][j] * span),
            "grid": (p.lo + axis * span).tolist(),
            "density": (marginal / (marginal.sum() * span / max(len(axis) - 1, 1))).tolist()}
    record["posterior"] = summary
    record["best"] = best
    record["prediction"] = _prediction(gps, targets, params, best)
    base = next((c for c in record.get("confirmation", []) if c["calibration"]), None)
    for c in record.get("confirmation", []):
        c["statistics"] = {}
        for t in targets:
            xs = [m["measures"][t.name] for m in c["members"]]
            ci = mean_ci(xs)
            entry = {"mean": ci.mean, "sd": ci.sd, "ci95": ci.half, "n": ci.n,
                     "within_tolerance": bool(abs(ci.mean - t.value) <= t.tolerance)
                     if math.isfinite(ci.mean) else False}
            if base is not None and c is not base:
                pairs = [a - b for a, b in zip(xs, [m["measures"][t.name] for m in base["members"]])
                         if math.isfinite(a) and math.isfinite(b)]
                dc = mean_ci(pairs)
                entry["paired_difference"] = {"mean": dc.mean, "ci95": dc.half, "n": dc.n,
                                              "verdict": verdict(dc.mean, dc.half)}
            c["statistics"][t.name] = entry


def calibrated_toml(doc: dict, params, best: dict, scene, command: str) -> str:
    """The input scene (after ``--set``) with only the varied keys set to ``best``."""
    from pdem.scene.overrides import apply_overrides
    from pdem.scene.writer import dump_toml
    sets = [f"{k}={best[p.name]!r}" for p in params for k in p.keys]
    text = dump_toml(apply_overrides(doc, sets, "calibrated.toml"))
    head = [f"# {scene.description or scene.name} (calibrated: "
            + ", ".join(f"{p.name} = {best[p.name]:g}" for p in params) + ")",
            "#", f"# Written by {command}",
            "# Only the varied keys differ from the input scene: "
            + ", ".join(k for p in params for k in p.keys) + ".", ""]
    return "\n".join(head) + text


def _params_text(values: dict) -> str:
    return ", ".join(f"{k} = {v:.3g}" for k, v in values.items())


def report_text(record: dict, targets, params, command: str) -> str:
    """``report.md``: what was found and how sure it is."""
    evals = record["evaluations"]
    post = record["posterior"]["parameters"]
    lines = [f"# Calibration of {record['scene']}", "", f"Command: `{command}`", ""]
    s = record["settings"]
    lines += [f"Scene `{s['scene']}` at stiffness reduction {s['reduction']:g} (dt = "
              f"{s['dt']:g} s), {s['seeds']} seeds per evaluation; targets "
              + ", ".join(f"{t.name} = {t.value:g} +- {t.tolerance:g}" for t in targets)
              + "; varied " + ", ".join(f"{p.name} in [{p.lo:g}, {p.hi:g}]" for p in params)
              + ".", ""]
    how = ("the emulator gives at least 95 % probability that the ensemble mean at the "
           "calibrated parameters is within every target's tolerance"
           if record["stopped"] == "reached" else
           "the budget was spent before the emulator was 95 % sure of hitting every target")
    lines += ["## Result", "", f"{len(evals)} evaluations ({sum(len(e['members']) for e in evals)} "
              f"runs); stopped because {how}.", "",
              "| parameter | calibrated | posterior mean +- sd | 95 % credible interval | range |",
              "|---|---:|---:|---:|---:|"]
    for p in params:
        q = post[p.name]
        lines.append(f"| {p.name} | {record['best'][p.name]:.3g} | {q['mean']:.3g} +- "
                     f"{q['sd']:.2g} | {q['lo95']:.3g} to {q['hi95']:.3g} | {p.lo:g} to {p.hi:g} |")
    lines += ["", "| target | measured | emulator at the calibrated parameters (95 %) | "
              "P(within tolerance) |", "|---|---:|---:|---:|"]
    for t in targets:
        pr = record["prediction"][t.name]
        lines.append(f"| {t.name} | {t.value:g} +- {t.tolerance:g} | {pr['mean']:.4g} +- "
                     f"{1.96 * pr['sd']:.2g} | {pr['hit_probability']:.2f} |")
    pooled = record.get("pooled_variance", {})
    lines += ["", "Seed-to-seed scatter (pooled over the evaluations): "
              + ", ".join(f"{k} sd {number(math.sqrt(v['variance']) if v['variance'] is not None and math.isfinite(v['variance']) else math.nan, '.3g')}"
                          f" ({v['dof']} degrees of freedom)" for k, v in pooled.items()) + ".",
              ""]
    for r in record.get("remeasured", []):
        lines += [f"Measured again ({r['time']}, pdem {r['pdem_version']}, `--remeasure`): "
                  + ("; ".join(r["changed"]) if r["changed"] else "no evaluation changed")
                  + ".", ""]
    lines += _uniqueness(record, targets, params)
    lines += _confirmation(record, targets)
    lines += ["## Evaluations", "", "| # | why | " + " | ".join(p.name for p in params) + " | "
              + " | ".join(f"{t.name} (mean, sd, n)" for t in targets) + " | wall [s] |",
              "|---|---|" + "---:|" * (len(params) + len(targets) + 1)]
    for e in evals:
        lines.append(f"| {e['index']} | {e['why']} | "
                     + " | ".join(f"{e['parameters'][p.name]:.4g}" for p in params) + " | "
                     + " | ".join(f"{number(e['measures'][t.name]['mean'], '.4g')}, "
                                  f"{number(e['measures'][t.name]['sd'], '.2g')}, "
                                  f"{e['measures'][t.name]['n']}" for t in targets)
                     + f" | {e['elapsed_seconds']:.1f} |")
    lines += ["", "Pictures: `measures.png` (each target against each parameter, with the "
              "target band), `convergence.png` (the prediction at the posterior mode after each "
              "evaluation), `posterior.png`. Every number: `calibration.json`. The calibrated "
              "scene: `calibrated.toml` (rerun it with another seed to see the scatter).", ""]
    return "\n".join(lines)


def _uniqueness(record, targets, params) -> list:
    post = record["posterior"]
    out = ["## How well the targets determine the parameters", ""]
    wide = [p for p in params
            if post["parameters"][p.name]["hi95"] - post["parameters"][p.name]["lo95"]
            > 0.5 * (p.hi - p.lo)]
    corr = np.array(post["correlation"])
    pairs = [(params[i].name, params[j].name, corr[i, j]) for i in range(len(params))
             for j in range(i + 1, len(params)) if abs(corr[i, j]) >= 0.5]
    if len(params) > len(targets):
        out.append(f"{len(params)} parameters against {len(targets)} target(s): the targets "
                   "cannot fix every parameter; the calibrated point is one of a family that "
                   "matches equally well.")
    for a, b, c in pairs:
        out.append(f"- {a} and {b} trade off (posterior correlation {c:+.2f}): raising {a} "
                   f"{'lowers' if c < 0 else 'raises'} the {b} that matches; add a target "
                   "that separates them, or fix one of them.")
    for p in wide:
        q = post["parameters"][p.name]
        out.append(f"- {p.name}: the 95 % credible interval {q['lo95']:.3g} to {q['hi95']:.3g} "
                   "covers more than half its range: the targets hardly constrain it.")
    if not pairs and not wide and len(params) <= len(targets):
        out.append("Every parameter is confined to less than half its range and no two "
                   "trade off (|correlation| < 0.5).")
    return out + [""]


def _confirmation(record, targets) -> list:
    confs = record.get("confirmation", [])
    if not confs:
        return ["## Confirmation", "", "None (--confirm-seeds 0).", ""]
    out = ["## Confirmation with fresh seeds", "",
           f"At the calibrated parameters ({_params_text(record['best'])}), "
           f"{len(confs[0]['members'])} seeds not used in the calibration, the same seeds at "
           "every stiffness.", "",
           "| stiffness reduction | dt [s] | target | mean +- 95 % | sd | within tolerance | "
           "difference to the calibration's stiffness (paired, 95 %) |",
           "|---:|---:|---|---:|---:|---|---|"]
    for c in confs:
        for t in targets:
            st = c["statistics"][t.name]
            diff = st.get("paired_difference")
            out.append(f"| {c['reduction']:g} | {c['dt']:g} | {t.name} | {number(st['mean'], '.4g')}"
                       f" +- {number(st['ci95'], '.2g')} | {number(st['sd'], '.2g')} | "
                       f"{'yes' if st['within_tolerance'] else 'no'} | "
                       + (f"{number(diff['mean'], '+.2f')} +- {number(diff['ci95'], '.2f')}: "
                          f"{diff['verdict']}" if diff else "(the calibration's)") + " |")
    out.append("")
    for c in confs:
        if c["calibration"]:
            continue
        for t in targets:
            st = c["statistics"][t.name]
            d = st["paired_difference"]
            carries = ("carries over within its scatter" if d["verdict"].startswith("indisting")
                       else "does not carry over within its scatter")
            out.append(f"At reduction {c['reduction']:g} the calibrated {t.name} {carries} "
                       f"({d['verdict']}; {'within' if st['within_tolerance'] else 'outside'} "
                       f"the target's +- {t.tolerance:g}).")
    return out + [""]


def write_outputs(out_dir: Path, record, scene, doc, targets, params, best, args) -> list:
    """calibration.json, calibrated.toml, report.md and the pictures; returns their names."""
    from pdem.app.calibrate_figures import draw_all
    command = command_line(args)
    summarize(record, targets, params, best)
    record["command_line"] = command
    record["finished"] = _dt.datetime.now().isoformat(timespec="seconds")
    (out_dir / "calibrated.toml").write_text(calibrated_toml(doc, params, best, scene, command),
                                             encoding="utf-8")
    written = ["calibration.json", "calibrated.toml", "report.md"]
    notes = []
    written += draw_all(out_dir, record, targets, params, notes)
    record["notes"] = notes
    (out_dir / "report.md").write_text(report_text(record, targets, params, command)
                                       + "".join(f"\nNote: {n}\n" for n in notes),
                                       encoding="utf-8")
    gps = record.pop("gps")
    save_record(out_dir, record)
    record["gps"] = gps
    return written


def command_line(args) -> str:
    parts = ["python -m pdem calibrate", str(args.scene)]
    parts += [f"--target {t}" for t in args.target] + [f"--vary {v}" for v in args.vary]
    for flag, v, default in (("--reduction", args.reduction, None), ("--dt", args.dt, None),
                             ("--seeds", args.seeds, 3), ("--budget", args.budget, 40),
                             ("--ranks", args.ranks, 1), ("--duration", args.duration, None),
                             ("--confirm-seeds", args.confirm_seeds, None)):
        if v != default:
            parts.append(f"{flag} {v:g}")
    parts += [f"--set {s}" for s in args.set]
    parts += [f"--confirm-reduction {r:g}" for r in args.confirm_reduction]
    return " ".join(parts + [f"--out {args.out}" if args.out else ""]).strip()


def _jsonable(x):
    """For calibration.json: NaN and infinities as null, numpy to Python."""
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, (float, np.floating)):
        return float(x) if math.isfinite(x) else None
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, Path):
        return str(x)
    return x


def dumps(record: dict) -> str:
    return json.dumps(_jsonable(record), indent=1) + "\n"
