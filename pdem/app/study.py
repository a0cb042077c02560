"""``python -m pdem study paper``: the paper's question, what a softer and faster contact changes
in the pile, measured against the seed-to-seed scatter.

The reference study (Gemeli, Casarin & Trentin 2023) runs the sandpile once as "initial" (real
moduli, dt = 1e-6 s) and once as "reduction 1" (E and G / 10, dt = 1e-5 s) and compares them by
eye. This command runs every case ``--seeds N`` times on the sweep's member machinery
(:mod:`pdem.app.sweep_members`: member k is the scene with every inlet's and generated block's
seed + k, a ``pdem run`` subprocess, ``mpiexec -n M`` with ``--ranks M``, in
``OUT/runs/<case>/seed<k>``, or ``DIR/seed<k>`` with ``--adopt CASE=DIR``) and sets every
difference against the scatter (:mod:`pdem.analysis.statistics`). The cases, on ``--scene``
(default ``sandpile-full``, whose file holds the real moduli; E and G of every material are
divided by R, replacing the scene's ``contact.stiffness_reduction``):

===================  =====  ==============================================================
case                 R      dt
===================  =====  ==============================================================
initial              1      1e-6 s, the paper's
reduction1-paper-dt  10     1e-5 s, the paper's: pdem's start-up check refuses it, so it is
                            not run unless ``--force``; the report gives what it does to an
                            impact (the sweep's micro-benchmarks, pdem.app.sweep_impacts) and
                            the refusal
reduction1           10     the largest accepted step (below)
reduction2           100    the largest accepted step
===================  =====  ==============================================================

The largest accepted step at reduction R (:func:`accepted_step`): the start-up check
(pdem.engine.startcheck) is asked about the paper's reduction-1 step at the same fraction of the
Rayleigh time, 1e-5 s x sqrt(R / 10) (t_Rayleigh grows as sqrt(R)); where it refuses, its
bisection gives the largest step below at which every contact pair passes; that step rounded
down to one significant digit (further down while the check refuses it) is the case's step. On
sandpile-full: 5.33e-6 s -> 5e-6 s at R = 10 (the step of the embedded ``sandpile``) and
1.33e-5 s -> 1e-5 s at R = 100. ``--cases KEY=DT`` gives a case another step; any case whose
step the check refuses is treated as the paper's step is.

Members run in rounds, seed 0 of every case, then seed 1 of every case ..., so that every case
has a number before the next seed starts; the report is rewritten after every round. Resuming
is the sweep's: a finished member is read, a checkpointed one continues; a folder whose
diagnostics changed in the last two minutes (pdem.app.sweep_members.BUSY_SECONDS) may be
running elsewhere and is left alone and listed as running; ``--no-run`` runs nothing, writes
nothing into the member folders but the pile measurements, and reports what has finished. A
case with fewer finished members than ``--seeds`` is reported with the members it has and the
missing ones listed, never filled in.

Outputs in ``--out`` (default pdem-out/study-paper): ``report.md`` and ``study.csv``
(:mod:`pdem.app.study_report`), ``study.json`` (every number, each member's too),
``max_kinetic_energy.png`` and the side views ``snapshot_final.png``, ``snapshot_t0.50.png`` ...
(:mod:`pdem.app.study_figures`), and ``runs/<case>/seed<k>/``.

Exit status: 0 when the report was written and no member failed; 1 when a member failed for a
reason other than numerical instability (the report says which); 2 on bad input. Cost: the
full study runs 5 s of simulated time per member: 5e6 steps of 4000 particles per "initial"
member, hours on one core.
"""
from __future__ import annotations

import datetime as _dt
import json
import math
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import numpy as np

from pdem import __version__
from pdem.analysis.piles import pile_geometry
from pdem.analysis.statistics import detectable_difference, mean_ci, verdict, welch
from pdem.analysis.tradeoff import summarize_members
from pdem.app.errors import EXIT_ERROR, EXIT_OK, UsageError, check_member_options
from pdem.app.launch import mpiexec_path
from pdem.app.sweep import SweepError, parse_adopt
from pdem.app.sweep_impacts import micro_benchmarks, start_up_refusal, suggested_step
from pdem.app.sweep_members import (REST_KINETIC_ENERGY, MemberBusy, MemberError, check_folder,
                                    member_doc, member_scene, read_member, run_member)

__all__ = ["StudyCase", "PAPER_CASES", "PAPER_REDUCED_DT", "round_down", "accepted_step",
           "parse_cases", "plan_cases", "run_study", "add_arguments", "main"]

PAPER_REDUCED_DT = 1e-5    # s: the paper's step for "reduction 1"
PAPER_REDUCTION = 10.0     # the paper's "reduction 1"


@dataclass(frozen=True)
class StudyCase:
    key: str                   # folder name under OUT/runs, --cases and --adopt key
    label: str                 # table and legend label
    reduction: float           # E and G divided by this
    dt: Optional[float]        # s; None: the largest accepted step (accepted_step)
    paper: str                 # the paper's configuration it stands for


PAPER_CASES = (
    StudyCase("initial", "initial", 1.0, 1e-6, "initial (E, G real; dt 1e-6 s)"),
    StudyCase("reduction1-paper-dt", "reduction 1, paper step", PAPER_REDUCTION, PAPER_REDUCED_DT,
              "reduction 1 (E, G / 10; dt 1e-5 s)"),
    StudyCase("reduction1", "reduction 1, accepted step", PAPER_REDUCTION, None,
              "reduction 1 at the largest step pdem accepts"),
    StudyCase("reduction2", "reduction 2", 100.0, None,
              "not in the paper: E, G / 100 at the largest step pdem accepts"),
)


def round_down(x: float) -> float:
    """``x`` > 0 rounded down to one significant digit (5.33e-6 -> 5e-6), as the float its
    decimal text parses to."""
    k = math.floor(math.log10(x))
    mant = int(math.floor(x / 10.0 ** k))
    while mant < 9 and float(f"{mant + 1}e{k}") <= x:
        mant += 1
    while mant > 1 and float(f"{mant}e{k}") > x:
        mant -= 1
    return float(f"{mant}e{k}")


def _next_below(x: float) -> float:
    k = math.floor(math.log10(x))
    mant = int(round(x / 10.0 ** k))
    return float(f"{mant - 1}e{k}") if mant > 1 else float(f"9e{k - 1}")


def accepted_step(scene, reduction: float) -> dict:
    """The largest accepted step at ``reduction`` (module docstring): ``{"start", "bisection",
    "step", "refusal"}`` (``refusal``: the check's text at the start; ``step`` None when the
    bisection found nothing)."""
    start = PAPER_REDUCED_DT * math.sqrt(reduction / PAPER_REDUCTION)
    found, refusal = suggested_step(scene, reduction, start)
    step = None
    if found is not None:
        step = round_down(found)
        for _ in range(20):
            if not start_up_refusal(scene, reduction, step):
                break
            step = _next_below(step)
        else:
            step = None
    return {"start": start, "bisection": found, "step": step, "refusal": refusal}


# ------------------------------------------------------------------------------------------
# command line
# ------------------------------------------------------------------------------------------

def add_arguments(parser) -> None:
    parser.description = ("The paper's question over seeds: run the sandpile cases initial "
                          "(R 1, 1e-6 s), reduction 1 at the paper's 1e-5 s (refused: not run "
                          "without --force), reduction 1 and reduction 2 (R 10, 100) at the "
                          "largest accepted step, --seeds times each (resumable sweep members), "
                          "and write report.md, study.csv and pictures: angle of repose, "
                          "packing, time to rest, wall time, each with its 95 % interval, and "
                          "the Welch difference to initial with a verdict.")
    parser.add_argument("which", choices=["paper"], help="the study to run (paper: the reference study)")
    parser.add_argument("--scene", default="sandpile-full",
                        help="scene file or embedded name whose moduli are the real ones "
                             "(default sandpile-full)")
    parser.add_argument("--seeds", type=int, default=1,
                        help="members per case: member k has every seed + k (default 1)")
    parser.add_argument("--duration", type=float, default=None,
                        help="simulated seconds per member (default: the scene's, 5 s)")
    parser.add_argument("--ranks", type=int, default=1,
                        help="MPI ranks per member (mpiexec -n N; default 1 = serial)")
    parser.add_argument("--out", type=Path, default=None,
                        help="report folder (default pdem-out/study-paper)")
    parser.add_argument("--cases", default=None,
                        help="comma-separated subset of " + ", ".join(c.key for c in PAPER_CASES)
                             + "; KEY=DT gives that case the step DT [s] (default all)")
    parser.add_argument("--adopt", action="append", default=[], metavar="CASE=DIR",
                        help="take the members of CASE from DIR/seed<k> (folders started by hand "
                             "with pdem run; their scene.toml must parse to the member's "
                             "scene); repeatable")
    parser.add_argument("--force", action="store_true",
                        help="run the cases whose step pdem refuses at start-up too "
                             "(pdem run --force)")
    parser.add_argument("--no-run", action="store_true",
                        help="run nothing: report on the members that have finished")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", dest="set",
                        help="change the scene before the cases apply their stiffness and step "
                             "(repeatable, validated as the file is), e.g. --set "
                             "interactions.0.friction=0.3; every member keeps the items")
    parser.add_argument("--rest-ke", type=float, default=REST_KINETIC_ENERGY,
                        help="at rest once the largest particle kinetic energy stays below this "
                             f"[J] (default {REST_KINETIC_ENERGY:g})")


def parse_cases(text: Optional[str]) -> list:
    """``"initial,reduction1=4e-6"`` -> the chosen :data:`PAPER_CASES` in their order, with
    the steps given; None or '' -> all of them."""
    if not text:
        return list(PAPER_CASES)
    known = {c.key: c for c in PAPER_CASES}
    wanted = {}
    for item in text.split(","):
        item = item.strip()
        if not item:
            continue
        key, sep, raw = (s.strip() for s in item.partition("="))
        if key not in known:
            raise UsageError(f"--cases {text!r}: unknown case {key!r}; choose from "
                             + ", ".join(known))
        dt = known[key].dt
        if sep:
            try:
                dt = float(raw)
            except ValueError:
                raise UsageError(f"--cases: {item!r}: {raw!r} is not a step in seconds") from None
            if not (math.isfinite(dt) and dt > 0):
                raise UsageError(f"--cases: {item!r}: the step must be a positive number [s]")
        wanted[key] = StudyCase(key, known[key].label, known[key].reduction, dt,
                                known[key].paper)
    if not wanted:
        raise UsageError(f"--cases {text!r}: no case; choose from " + ", ".join(known))
    return [wanted[c.key] for c in PAPER_CASES if c.key in wanted]


def main(args, out, comm_factory) -> int:
    """``python -m pdem study paper``; ``comm_factory`` is not used: the members run as
    subprocesses (``--ranks``), so the study itself must not be started under mpiexec."""
    from decomposition import launcher_size
    from pdem.scene import load_scene

    if (launcher_size() or 1) > 1:
        raise UsageError("run `pdem study` without mpiexec; --ranks N runs each member on N ranks")
    check_member_options(args)
    cases = parse_cases(args.cases)
    try:
        adopt = parse_adopt(args.adopt)
    except SweepError as exc:
        raise UsageError(str(exc).replace("SETTING=DIR", "CASE=DIR")) from None
    bad = [k for k in adopt if k not in {c.key for c in cases}]
    if bad:
        raise UsageError(f"--adopt {bad[0]}=...: no such case in this study; cases: "
                         + ", ".join(c.key for c in cases))
    if args.ranks > 1 and mpiexec_path() is None:
        raise UsageError(f"--ranks {args.ranks}: no mpiexec next to {sys.executable} or on PATH")
    scene = load_scene(args.scene, overrides=args.set)
    out_dir = args.out if args.out is not None else Path("pdem-out") / "study-paper"
    record = run_study(args.scene, cases, out_dir, seeds=args.seeds, duration=args.duration,
                       ranks=args.ranks, adopt=adopt, force=args.force, run=not args.no_run,
                       rest_threshold=args.rest_ke, log=out, scene=scene, overrides=args.set,
                       command=command_line(args, cases, adopt, out_dir))
    return EXIT_OK if record["ok"] else EXIT_ERROR


def command_line(args, cases, adopt, out_dir) -> str:
    given = ",".join(c.key + (f"={c.dt:g}" if c.dt != d.dt else "")
                     for c in cases for d in PAPER_CASES if d.key == c.key)
    parts = ["python -m pdem study paper"]
    if args.scene != "sandpile-full":
        parts.append(f"--scene {args.scene}")
    if args.seeds != 1:
        parts.append(f"--seeds {args.seeds}")
    if args.duration is not None:
        parts.append(f"--duration {args.duration:g}")
    if args.ranks != 1:
        parts.append(f"--ranks {args.ranks}")
    if args.cases:
        parts.append(f"--cases {given}")
    parts += [f"--adopt {k}={v}" for k, v in adopt.items()]
    parts += [f"--set '{item}'" for item in getattr(args, "set", [])]
    parts += (["--force"] if args.force else []) + (["--no-run"] if args.no_run else [])
    if args.rest_ke != REST_KINETIC_ENERGY:
        parts.append(f"--rest-ke {args.rest_ke:g}")
    return " ".join(parts + [f"--out {out_dir}"])


# ------------------------------------------------------------------------------------------
# the cases' steps and what they do to an impact
# ------------------------------------------------------------------------------------------

def plan_cases(scene, cases, log=print) -> list:
    """One dict per case: key, label, paper, reduction, dt (None when no step was found), how
    the step was chosen (``dt_source``, ``search``), the Rayleigh time and dt / t_R, the
    start-up check's refusal ('' when accepted) and the micro-benchmarks of the step."""
    from pdem.engine.impacts import benchmark_setup
    from pdem.model import rayleigh_time

    setup = benchmark_setup(scene)
    plans = []
    for c in cases:
        t_r = rayleigh_time(scene, c.reduction)
        p = {"key": c.key, "label": c.label, "paper": c.paper, "reduction": c.reduction,
             "t_rayleigh": t_r, "dt": c.dt, "search": None, "impact_speed": setup["speed"]}
        default = next(d.dt for d in PAPER_CASES if d.key == c.key)
        if c.dt is None:
            log(f"study: {c.key}: finding the largest step the start-up check accepts ...")
            p["search"] = s = accepted_step(scene, c.reduction)
            p["dt"] = s["step"]
            p["dt_source"] = (f"largest accepted step: the start-up check's bisection below "
                              f"{s['start']:.3g} s gives {s['bisection']:.3g} s, rounded down "
                              f"to {s['step']:.3g} s" if s["step"] is not None else
                              f"no accepted step found below {s['start']:.3g} s")
        else:
            p["dt_source"] = ("the paper's" if default is not None and c.dt == default
                              else "given with --cases")
        if p["dt"] is None:
            p.update(dt_fraction=math.nan, refusal=p["search"]["refusal"], micro={})
        else:
            p["dt_fraction"] = p["dt"] / t_r
            p["refusal"] = start_up_refusal(scene, c.reduction, p["dt"])
            p["micro"] = {k: v for k, v in micro_benchmarks(setup, c.reduction, p["dt"]).items()}
        log(f"study: {c.key}: R {c.reduction:g}, dt = "
            + (f"{p['dt']:.3g} s ({p['dt_fraction']:.3g} t_R)" if p["dt"] else "none")
            + (", refused at start-up" if p["refusal"] else ""))
        plans.append(p)
    return plans


# ------------------------------------------------------------------------------------------
# members
# ------------------------------------------------------------------------------------------

def _progress(folder: Path, end: float) -> str:
    from pdem.io import read_diagnostics
    path = folder / "diagnostics.csv"
    if not path.is_file():
        return ""
    d = read_diagnostics(path)
    return f"at t = {float(d['time'][-1]):.4g} s of {end:g} s" if len(d.get("time", ())) else ""


def _member(plan, k, base: Path, *, source, duration, end, ranks, force, run, rest, log,
            overrides=()) -> dict:
    """The state of member ``k`` of a case (running, continuing or reading it)."""
    folder = base / f"seed{k}"
    doc = member_doc(source, plan["reduction"], plan["dt"], k, duration, overrides)
    entry = {"seed": k, "folder": str(folder), "state": "", "note": "", "numbers": None}
    try:
        if run:
            m = run_member(doc, folder, ranks=ranks, log=log, rest_threshold=rest,
                           force=force and bool(plan["refusal"]))
        else:
            m = read_member(doc, folder, rest_threshold=rest, record=False)
    except MemberBusy:
        age = time.time() - (folder / "diagnostics.csv").stat().st_mtime
        entry.update(state="running", note=f"running elsewhere ({_progress(folder, end)}; "
                                           f"diagnostics written {age:.0f} s ago)")
        return entry
    except MemberError as exc:
        entry.update(state="failed", note=str(exc))
        return entry
    if m is None:
        where = _progress(folder, end)
        if where:
            entry.update(state="stopped", note=f"stopped {where}; the next run of the study "
                                               "continues it")
        else:
            entry.update(state="not started", note="not started")
        return entry
    entry["numbers"] = m
    entry["resumed"] = m.get("resumed", "")
    entry["state"] = "finished" if m.get("stable", True) else "unstable"
    entry["note"] = "" if m.get("stable", True) else f"stopped as unstable: {m.get('reason', '')}"
    return entry


def _preflight(plans, bases, source, duration, seeds, overrides=()) -> None:
    """Every existing member folder must hold its member's scene (else exit 2 before anything runs)."""
    for p in plans:
        if p["key"] not in bases:
            continue
        for k in range(seeds):
            folder = bases[p["key"]] / f"seed{k}"
            if (folder / "scene.toml").is_file():
                doc = member_doc(source, p["reduction"], p["dt"], k, duration, overrides)
                try:
                    check_folder(folder, member_scene(doc, folder))
                except MemberError as exc:
                    raise UsageError(str(exc)) from None


def summarize(plan: dict) -> None:
    """``stats`` of a case from its finished members (pdem.analysis.tradeoff.summarize_members)."""
    done = [m["numbers"] for m in plan.get("members", ()) if m["numbers"] is not None]
    plan["finished"] = len(done)
    plan["unstable"] = sum(1 for m in done if not m.get("stable", True))
    plan["stats"] = summarize_members(done) if done else None


def compare(plan: dict, ref: Optional[dict], compartments) -> dict:
    """Against the reference case: the Welch difference of the angle (main compartment and
    each one) with its half-width, the detectable difference and the verdict, and the
    wall-time ratio (reference's mean over this case's)."""
    if ref is None or plan is ref or not plan.get("stats") or not ref.get("stats"):
        return {}
    a, b = plan["stats"]["_values"], ref["stats"]["_values"]
    out = {}
    for q in ["angle_of_repose"] + [f"{k}_angle" for k in compartments]:
        d = welch(a.get(q, []), b.get(q, []))
        out[q] = {"difference": d.diff, "ci95": d.half, "se": d.se, "df": d.df,
                  "detectable": detectable_difference(d.se, d.df),
                  "verdict": verdict(d.diff, d.half), "n": mean_ci(a.get(q, [])).n,
                  "n_reference": mean_ci(b.get(q, [])).n}
    wa, wb = plan["stats"]["wall_seconds_mean"], ref["stats"]["wall_seconds_mean"]
    out["wall_time_ratio"] = wb / wa if wa > 0 and math.isfinite(wa) and math.isfinite(wb) \
        else math.nan
    return out


def run_study(source: str, cases, out_dir: Path, *, seeds: int = 1, duration=None, ranks=1,
              adopt=None, force=False, run=True, rest_threshold=REST_KINETIC_ENERGY, log=print,
              scene=None, command: str = "", overrides=()) -> dict:
    """Plan the cases, run (or read) their members in rounds of seeds, and write the report
    folder after every round; returns the study record (also ``study.json``). ``overrides``:
    ``--set`` items applied to every member's scene before its case's stiffness and step."""
    from pdem.scene import load_scene

    scene = scene if scene is not None else load_scene(source, overrides=overrides)
    out_dir = Path(out_dir)
    adopt = dict(adopt or {})
    plans = plan_cases(scene, cases, log)
    end = duration if duration is not None else scene.simulation.duration
    bases = {p["key"]: Path(adopt.get(p["key"], out_dir / "runs" / p["key"])) for p in plans
             if p["dt"] is not None and (force or not p["refusal"])}
    _preflight(plans, bases, source, duration, seeds, overrides)
    out_dir.mkdir(parents=True, exist_ok=True)
    for p in plans:
        p["members"] = []
        p["run"] = p["key"] in bases
        p["folder"] = str(bases[p["key"]]) if p["run"] else ""
    t0 = time.perf_counter()
    record = None
    for k in range(seeds):
        for p in plans:
            if not p["run"]:
                continue
            log(f"study: {p['key']} seed {k} ...")
            m = _member(p, k, bases[p["key"]], source=source, duration=duration, end=end,
                        ranks=ranks, force=force, run=run, rest=rest_threshold, log=log,
                        overrides=overrides)
            log(f"  seed {k}: {m['note'] or m['state']}"
                + (" (done before)" if m.get("resumed") == "done" else ""))
            p["members"].append(m)
        record = write_outputs(out_dir, plans, scene, seeds=seeds, duration=end, ranks=ranks,
                               run=run, force=force, command=command, rest=rest_threshold,
                               seconds=time.perf_counter() - t0, complete=k == seeds - 1,
                               short=duration is not None and duration < scene.simulation.duration)
    if record is None:      # no case runs at all (every step refused, no --force)
        record = write_outputs(out_dir, plans, scene, seeds=seeds, duration=end, ranks=ranks,
                               run=run, force=force, command=command, rest=rest_threshold,
                               seconds=time.perf_counter() - t0, complete=True,
                               short=duration is not None and duration < scene.simulation.duration)
    log(f"wrote {out_dir / 'report.md'}"
        + ("" if record["ok"] else " (a member FAILED: see the report)"))
    return record


def write_outputs(out_dir: Path, plans, scene, **info) -> dict:
    """Statistics, comparison, pictures, study.json, study.csv and report.md of the members
    so far."""
    from pdem.app.study_figures import write_kinetic_energy, write_snapshots
    from pdem.app.study_report import write_csv, write_report

    compartments = [c["key"] for c in pile_geometry(scene)["compartments"]]
    for p in plans:
        summarize(p)
    ref = next((p for p in plans if p["key"] == "initial"), None)
    for p in plans:
        p["comparison"] = compare(p, ref, compartments)
    files, notes = [], []
    for name, draw in (("max_kinetic_energy.png", lambda path: write_kinetic_energy(path, plans)),
                       ("snapshots", lambda path: write_snapshots(out_dir, plans, scene))):
        try:
            made = draw(out_dir / name)
            files += made if isinstance(made, list) else ([name] if made else [])
        except Exception as exc:  # noqa: BLE001 - the pictures are a convenience
            notes.append(f"{name} not written: {type(exc).__name__}: {exc}")
    failed = [(p["key"], m) for p in plans for m in p["members"] if m["state"] == "failed"]
    record = {"study": "paper", "pdem_version": __version__, "scene": scene.name,
              "scene_source": scene.source,
              "date": _dt.datetime.now().isoformat(timespec="seconds"),
              "cpu_count": os.cpu_count(), "compartments": compartments, "files": files,
              "notes": notes, "ok": not failed, **info, "cases": plans}
    (out_dir / "study.json").write_text(json.dumps(_jsonable(record), indent=2) + "\n",
                                        encoding="utf-8")
    write_csv(out_dir / "study.csv", plans, compartments, info["seeds"])
    (out_dir / "report.md").write_text(write_report(record, scene), encoding="utf-8")
    return record


def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (np.floating, float)):
        return float(x) if math.isfinite(x) else None
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    if isinstance(x, Path):
        return str(x)
    return x
