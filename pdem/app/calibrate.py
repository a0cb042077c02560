"""``python -m pdem calibrate SCENE --target NAME=VALUE+-TOL --vary PARAM=LO:HI ... --out DIR``:
the parameters that reproduce measured targets, with their uncertainty.

Each **evaluation** runs the scene at one parameter vector ``--seeds N`` times, as the sweep's
members (:mod:`pdem.app.sweep_members`: a ``pdem run`` subprocess each, ``mpiexec -n M`` with
``--ranks M``, resumable, in ``OUT/evaluations/e<i>/seed<k>``; ``--jobs J`` of them at a
time, with the same results as one at a time). Evaluation i uses the seed
offsets i N, ..., i N + N - 1 (every inlet's and generated block's seed plus the offset), so
that no two evaluations share a packing and the seed-to-seed scatter is independent noise. The
targets' seed means and variances go to :mod:`pdem.analysis.calibration` (Gaussian-process
emulators with the pooled seed variance as known noise, the posterior over the parameters, the
next evaluation, the stopping rule). The loop ends when the emulator gives 95 % probability
that the ensemble mean at the posterior mode is within every target's tolerance, or after
``--budget`` evaluations. Then the **confirmation**: ``--confirm-seeds`` runs at the calibrated
parameters (the mode rounded to three significant digits, as ``calibrated.toml`` writes them)
with fresh seeds (offsets from :data:`CONFIRM_OFFSET`), at the calibration's stiffness and at
every ``--confirm-reduction``, the same seeds at each, so that the stiffness is the only
difference (``OUT/confirm/<parameters>/r<R>/seed<k>``).

``--vary``: ``friction``, ``rolling_friction`` or ``restitution`` sets that key of every
``[[interactions]]`` entry; ``A-B.KEY`` only the entry of materials A and B (either order); a
dotted key path of the scene format (``materials.alumina.density``, as ``--set`` takes it)
that one number. ``--target``: ``angle_of_repose`` and ``packing_fraction`` of the main
compartment (:func:`pdem.analysis.settled.pile_angles`), ``time_to_rest``, or ``KEY.angle``,
``KEY.left_angle``, ``KEY.right_angle``, ``KEY.packing_fraction`` of compartment KEY
(:func:`pdem.analysis.piles.pile_geometry`: ``box``, or ``left``/``right`` of a baffle); in
the calibration experiments, what their run writes: ``drum_angle`` (a drum's dynamic angle of
repose, the mean over frames, drum.json), ``heap_angle`` and ``heap_com_angle`` (a lifted
cylinder's heap by the flank fit and by the centre of mass, heap.json), ``hopper_rate`` (a
hopper's discharge rate [kg/s], hopper.json).

``--reduction R`` calibrates with E and G divided by R (replacing the scene's
``contact.stiffness_reduction``); the step is then ``--dt`` or the scene's step times
sqrt(R / R_scene) rounded down to one significant digit (the same fraction of the Rayleigh
time, which grows as sqrt(R)); a ``--confirm-reduction`` gets its step the same way. A step
pdem's start-up check refuses is an input error naming the option.

Resuming (``--resume``): the evaluations recorded in ``OUT/calibration.json`` are kept, the
member folders of an unfinished one continue (:func:`pdem.app.sweep_members.run_member`), and
the next proposals are those the uninterrupted calibration makes (every choice of
:mod:`pdem.analysis.calibration` is a deterministic function of the evaluations so far); the
settings must be the calibration's (``--budget`` and the confirmation options may change).
``--remeasure`` (with ``--resume``) first measures the recorded members again from their
folders with the installed pdem (:func:`pdem.app.calibrate_members.remeasure`: after a measure is fixed, without running
them again); the record keeps when and what changed.
Outputs: :mod:`pdem.app.calibrate_report` (calibration.json, calibrated.toml, report.md) and
:mod:`pdem.app.calibrate_figures` (measures.png, convergence.png, posterior.png).
"""
from __future__ import annotations

import hashlib
import math
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pdem.app.errors import EXIT_OK, UsageError, positive
from pdem.app.calibrate_members import (COMPARTMENT_MEASURES, EXPERIMENT_MEASURES, MEASURES,
                                        remeasure, run_point)
from pdem.app.sweep_members import MemberError

__all__ = ["Parameter", "CONFIRM_OFFSET", "parse_target", "parse_vary", "scaled_step",
           "add_arguments", "main"]

CONFIRM_OFFSET = 1_000_000     # seed offset of the first confirmation member
INTERACTION_KEYS = ("friction", "rolling_friction", "restitution")


@dataclass(frozen=True)
class Parameter:
    """A varied parameter: its name as given, its range and the ``--set`` key paths it sets."""
    name: str
    lo: float
    hi: float
    keys: tuple


def add_arguments(parser) -> None:
    parser.description = ("Calibrate scene parameters against measured targets: every "
                          "evaluation runs --seeds members, a Gaussian-process emulator per "
                          "target with the seed scatter as noise chooses the next, until the "
                          "target is reached with 95 %% probability or --budget is spent; then "
                          "a confirmation with fresh seeds (and at --confirm-reduction). "
                          "Writes calibration.json, calibrated.toml, report.md and pictures.")
    parser.add_argument("scene", help="scene file (TOML) or embedded scene name")
    parser.add_argument("--target", action="append", default=[], metavar="NAME=VALUE+-TOL",
                        help="a measure and its measured value with its standard uncertainty, "
                             "e.g. angle_of_repose=32+-1 (repeatable; names: "
                             + ", ".join(MEASURES) + ", KEY.angle, KEY.left_angle, "
                             "KEY.right_angle, KEY.packing_fraction of compartment KEY; "
                             "in the experiment scenes " + ", ".join(EXPERIMENT_MEASURES) + ")")
    parser.add_argument("--vary", action="append", default=[], metavar="PARAM=LO:HI",
                        help="a parameter and its range, e.g. friction=0.1:0.9 (every "
                             "interaction), alumina-glass.friction=0.1:0.9 (one pair) or a "
                             "dotted key path such as materials.alumina.density=3800:4200 "
                             "(repeatable, 1 to 3 parameters)")
    parser.add_argument("--reduction", type=float, default=None,
                        help="calibrate with E and G divided by this (default: the scene's "
                             "contact.stiffness_reduction)")
    parser.add_argument("--dt", type=float, default=None,
                        help="time step [s] of the calibration (default: the scene's, scaled "
                             "by sqrt(reduction / scene's reduction) and rounded down)")
    parser.add_argument("--seeds", type=int, default=3, help="members per evaluation (default 3)")
    parser.add_argument("--budget", type=int, default=40,
                        help="at most this many evaluations (default 40)")
    parser.add_argument("--ranks", type=int, default=1,
                        help="MPI ranks per member (mpiexec -n N; default 1 = serial)")
    parser.add_argument("--jobs", type=int, default=1,
                        help="members of one evaluation run at the same time (default 1; each "
                             "takes --ranks cores)")
    parser.add_argument("--duration", type=float, default=None,
                        help="simulated seconds per member (default: the scene's)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", dest="set",
                        help="change the scene before it is validated, as pdem run --set does "
                             "(repeatable); calibrated.toml keeps these changes")
    parser.add_argument("--confirm-reduction", action="append", type=float, default=[],
                        metavar="R", help="also confirm the calibrated parameters at this "
                                          "stiffness reduction (repeatable; e.g. 1: the real "
                                          "stiffness)")
    parser.add_argument("--confirm-seeds", type=int, default=None,
                        help="fresh seeds of each confirmation (default --seeds; 0: none)")
    parser.add_argument("--resume", action="store_true",
                        help="continue the calibration in --out (calibration.json)")
    parser.add_argument("--remeasure", action="store_true",
                        help="with --resume: measure the recorded evaluations' members again "
                             "from their folders with this pdem (after a fix of a measure; "
                             "the runs are not repeated), then go on")
    parser.add_argument("--out", type=Path, default=None,
                        help="output folder (default pdem-out/calibrate-<scene>)")


# ------------------------------------------------------------------------------------------
# the options
# ------------------------------------------------------------------------------------------

def _number(text: str, flag: str, item: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise UsageError(f"{flag} {item}: {text.strip()!r} is not a number") from None
    if not math.isfinite(v):
        raise UsageError(f"{flag} {item}: {text.strip()!r} must be a finite number")
    return v


def measure_names(scene) -> list:
    """Every name ``--target`` accepts for ``scene``."""
    from pdem.analysis.piles import pile_geometry
    keys = [c["key"] for c in pile_geometry(scene)["compartments"]]
    kind = experiment_of(scene)
    return (list(MEASURES) + [f"{k}.{m}" for k in keys for m in COMPARTMENT_MEASURES]
            + [n for n, (e, *_) in EXPERIMENT_MEASURES.items() if e == kind])


def experiment_of(scene):
    """"drum", "heap" or "hopper": the calibration experiment ``scene`` is, as the run decides
    which measure it reports (pdem.app.run.report_experiment); None for a pile."""
    from pdem.analysis.drum import drum_geometry
    from pdem.analysis.heap import heap_geometry
    from pdem.analysis.hopper import hopper_geometry
    for kind, geometry in (("drum", drum_geometry), ("heap", heap_geometry),
                           ("hopper", hopper_geometry)):
        if geometry(scene) is not None:
            return kind
    return None


def parse_target(item: str, scene):
    """``"angle_of_repose=32+-1"`` -> :class:`pdem.analysis.calibration.Target`."""
    from pdem.analysis.calibration import Target
    name, sep, rest = (s.strip() for s in item.partition("="))
    if not sep or not name:
        raise UsageError(f"--target {item}: expected NAME=VALUE+-TOL, e.g. angle_of_repose=32+-1")
    names = measure_names(scene)
    if name not in names:
        raise UsageError(f"--target {item}: unknown measure {name!r}; the scene reports: "
                         + ", ".join(names))
    value, sep, tol = rest.replace("±", "+-").partition("+-")
    if not sep:
        raise UsageError(f"--target {item}: give the measured value with its uncertainty, "
                         f"e.g. {name}={rest or '32'}+-1")
    v, t = _number(value, "--target", item), _number(tol, "--target", item)
    if name in EXPERIMENT_MEASURES:
        lo, hi = EXPERIMENT_MEASURES[name][3]
    else:
        lo, hi = MEASURES.get(name) or COMPARTMENT_MEASURES[name.split(".", 1)[1]]
    if not lo < v < hi:
        raise UsageError(f"--target {item}: {name} = {v:g} is outside ({lo:g}, {hi:g})")
    if not t > 0:
        raise UsageError(f"--target {item}: the uncertainty must be > 0")
    return Target(name, v, t)


def _pair_index(pair: str, doc: dict, item: str) -> int:
    entries = doc.get("interactions", [])
    names = [tuple(sorted(e.get("materials", ()))) for e in entries]
    for cut in range(1, len(pair)):
        if pair[cut] == "-":
            want = tuple(sorted((pair[:cut], pair[cut + 1:])))
            if want in names:
                return names.index(want)
    raise UsageError(f"--vary {item}: no [[interactions]] entry for {pair!r}; the scene's "
                     "pairs: " + ", ".join("-".join(n) for n in names))


def parse_vary(item: str, doc: dict, scene) -> Parameter:
    """``"friction=0.1:0.9"`` -> :class:`Parameter` (module docstring), its range checked."""
    from pdem.scene.overrides import TOP_ARRAYS, TOP_TABLES
    name, sep, rng = (s.strip() for s in item.partition("="))
    lo_t, sep2, hi_t = rng.partition(":")
    if not sep or not sep2 or not name:
        raise UsageError(f"--vary {item}: expected PARAM=LO:HI, e.g. friction=0.1:0.9")
    lo, hi = _number(lo_t, "--vary", item), _number(hi_t, "--vary", item)
    if not lo < hi:
        raise UsageError(f"--vary {item}: the range must have LO < HI")
    n = len(doc.get("interactions", []))
    if name in INTERACTION_KEYS:
        if not n:
            raise UsageError(f"--vary {item}: the scene has no [[interactions]]")
        keys = tuple(f"interactions.{i}.{name}" for i in range(n))
    elif "." in name and name.split(".")[0] in TOP_TABLES + TOP_ARRAYS:
        keys = (name,)
    elif "." in name and name.rsplit(".", 1)[1] in INTERACTION_KEYS:
        pair, key = name.rsplit(".", 1)
        keys = (f"interactions.{_pair_index(pair, doc, item)}.{key}",)
    else:
        raise UsageError(f"--vary {item}: {name!r} is not a parameter: use "
                         + ", ".join(INTERACTION_KEYS) + ", MATERIAL-MATERIAL.KEY or a dotted "
                         "key path of the scene (e.g. materials.alumina.density)")
    if name.endswith("rolling_friction") and scene.contact.rolling == "none":
        raise UsageError(f"--vary {item}: the scene's contact.rolling is \"none\", so rolling "
                         "friction has no effect; set contact.rolling (--set "
                         "'contact.rolling=\"epsd\"')")
    from pdem.scene import SceneError, parse_scene
    from pdem.scene.writer import dump_toml
    from pdem.scene.overrides import apply_overrides
    for v in (lo, hi):
        try:
            parse_scene(dump_toml(apply_overrides(doc, [f"{k}={v!r}" for k in keys])),
                        source="scene")
        except SceneError as exc:
            raise UsageError(f"--vary {item}: {v:g} is not allowed: {exc}") from None
    return Parameter(name, lo, hi, keys)


def scaled_step(scene, reduction: float) -> float:
    """The scene's step at ``reduction``: dt sqrt(R / R_scene), rounded down to one digit."""
    from pdem.app.study import round_down
    r0 = scene.contact.stiffness_reduction
    dt = scene.simulation.dt
    if dt == "auto" or not isinstance(dt, float):
        raise UsageError("the scene's simulation.dt is \"auto\": give --dt")
    return dt if reduction == r0 else round_down(dt * math.sqrt(reduction / r0))


def _check_step(scene, reduction: float, dt: float, flag: str) -> None:
    from pdem.app.sweep_impacts import start_up_refusal
    refusal = start_up_refusal(scene, reduction, dt)
    if refusal:
        raise UsageError(f"{flag} {reduction:g}: pdem's start-up check refuses dt = {dt:g} s "
                         f"there: {refusal}" + ("" if flag != "--reduction" else "; give --dt"))


# ------------------------------------------------------------------------------------------
# the calibration
# ------------------------------------------------------------------------------------------

def settings_of(args, doc: dict, targets, params, reduction, dt) -> dict:
    """What a resumed calibration must share with the record (the scene by its document after
    ``--set``: comments and layout may change)."""
    from pdem.scene.writer import dump_toml
    return {"scene_sha256": hashlib.sha256(dump_toml(doc).encode()).hexdigest(),
            "scene": args.scene, "set": list(args.set),
            "targets": [[t.name, t.value, t.tolerance] for t in targets],
            "vary": [[p.name, p.lo, p.hi] for p in params], "reduction": reduction, "dt": dt,
            "seeds": args.seeds, "duration": args.duration}


def _round(x: float, digits: int) -> float:
    return float(f"{x:.{digits}g}")


def emulate(evaluations, targets, params) -> tuple:
    """``(gps, posterior, pooled variances)`` from the evaluations so far (None before any)."""
    from pdem.analysis import calibration as cal
    if not evaluations:
        return None, None, {}
    lo = np.array([p.lo for p in params])
    hi = np.array([p.hi for p in params])
    gps, pooled = [], {}
    for t in targets:
        rows = [e for e in evaluations if math.isfinite(e["measures"][t.name]["mean"])]
        if not rows:
            raise MemberError(f"no evaluation measured {t.name}: "
                              + (evaluations[-1]["members"][0]["note"] or "see the member folders"))
        u = np.array([[(e["parameters"][p.name] - p.lo) / (p.hi - p.lo) for p in params]
                      for e in rows])
        m = [e["measures"][t.name] for e in rows]
        s2, dof = cal.pooled_variance([x["variance"] for x in m], [x["n"] for x in m])
        pooled[t.name] = {"variance": s2, "dof": dof}
        gps.append(cal.fit_gp(u, [x["mean"] for x in m], [x["n"] for x in m], s2))
    post = cal.posterior(gps, targets, len(params))
    post["mode_values"] = lo + post["mode"] * (hi - lo)
    return gps, post, pooled


def calibrate(args, out, source, scene, doc, targets, params, reduction, dt, record,
              out_dir: Path) -> dict:
    """The evaluation loop (module docstring); ``record`` is updated and saved after each."""
    from pdem.analysis import calibration as cal
    from pdem.app.calibrate_report import save_record, state_line
    d = len(params)
    lo = np.array([p.lo for p in params])
    hi = np.array([p.hi for p in params])
    evals = record["evaluations"]
    gps, post, pooled = emulate(evals, targets, params)
    if evals:   # a resumed or remeasured record: its scatter as the emulator now sees it
        record["pooled_variance"] = pooled
    design = len(cal.initial_design(d))
    while True:
        # the stopping rule is tried once the initial design is complete: before, the
        # emulator has too few points to know its own length scales
        stop = ("reached" if len(evals) >= design and cal.reached(gps, targets, post["mode"])
                else "budget" if len(evals) >= args.budget else None)
        if stop:
            record["stopped"] = stop
            why_stop = "the target is reached" if stop == "reached" else "budget spent"
            out(f"calibrate: stopped ({why_stop} after {len(evals)} evaluation(s)); posterior "
                "mode " + state_line(gps, post, targets, params)["text"])
            break
        u_done = np.array([[(e["parameters"][p.name] - p.lo) / (p.hi - p.lo) for p in params]
                           for e in evals]).reshape(-1, d)
        u, why = cal.propose(u_done, gps, targets, d)
        i = len(evals)
        values = {p.name: _round(float(lo[j] + u[j] * (hi[j] - lo[j])), 6)
                  for j, p in enumerate(params)}
        out(f"calibrate: evaluation {i + 1} of at most {args.budget} ({why}): "
            + ", ".join(f"{k} = {v:.4g}" for k, v in values.items()) + f", {args.seeds} seeds")
        ev = run_point(source, values, params, out_dir / "evaluations" / f"e{i:03d}",
                       [i * args.seeds + k for k in range(args.seeds)], reduction=reduction,
                       dt=dt, duration=args.duration, overrides=args.set, ranks=args.ranks,
                       targets=targets, log=out, jobs=args.jobs)
        ev.update(index=i, parameters=values, why=why)
        evals.append(ev)
        gps, post, pooled = emulate(evals, targets, params)
        record["progress"].append(state_line(gps, post, targets, params))
        record["pooled_variance"] = pooled
        save_record(out_dir, record)
        out("  " + ", ".join(f"{t.name} {ev['measures'][t.name]['mean']:.4g} (sd "
                             f"{ev['measures'][t.name]['sd']:.2g}, {ev['measures'][t.name]['n']}"
                             " seeds)" for t in targets)
            + f"; best so far (posterior mode) {record['progress'][-1]['text']}; "
            f"{args.budget - len(evals)} evaluation(s) left")
    record["gps"], record["posterior"] = gps, post
    return record


def confirm(args, source, scene, targets, params, best: dict, reduction, dt, out_dir, log):
    """The confirmation members at ``best`` (module docstring): one entry per stiffness."""
    n = args.seeds if args.confirm_seeds is None else args.confirm_seeds
    if n <= 0:
        return []
    runs = []
    for red in [reduction] + [r for r in args.confirm_reduction if r != reduction]:
        step = dt if red == reduction else scaled_step(scene, red)
        log(f"calibrate: confirming at reduction {red:g} (dt = {step:g} s) with {n} fresh seeds")
        # one folder per calibrated point: a resumed calibration may end at another one
        tag = ",".join(f"{k}={v:g}" for k, v in best.items())
        res = run_point(source, best, params, out_dir / "confirm" / tag / f"r{red:g}",
                        [CONFIRM_OFFSET + k for k in range(n)], reduction=red, dt=step,
                        duration=args.duration, overrides=args.set, ranks=args.ranks,
                        targets=targets, log=log, jobs=args.jobs)
        res.update(reduction=red, dt=step, calibration=red == reduction)
        runs.append(res)
    return runs


def main(args, out, comm_factory) -> int:
    """``python -m pdem calibrate``; the members run as subprocesses (``--ranks``), so the
    command itself must not be started under mpiexec."""
    from decomposition import launcher_size
    from pdem.app.launch import mpiexec_path
    from pdem.app.calibrate_report import load_record, new_record, write_outputs
    from pdem.scene import load_scene, read_scene_source
    from pdem.scene.overrides import apply_overrides
    try:
        import tomllib
    except ModuleNotFoundError:  # pragma: no cover
        import tomli as tomllib  # type: ignore[no-redef]

    if (launcher_size() or 1) > 1:
        raise UsageError("run `pdem calibrate` without mpiexec; --ranks N runs each member on "
                         "N ranks")
    for flag, v in (("seeds", args.seeds), ("budget", args.budget), ("ranks", args.ranks),
                    ("jobs", args.jobs)):
        if v < 1:
            raise UsageError(f"--{flag} = {v}: must be >= 1")
    if args.confirm_seeds is not None and args.confirm_seeds < 0:
        raise UsageError(f"--confirm-seeds = {args.confirm_seeds}: must be >= 0")
    positive("duration", args.duration)
    positive("dt", args.dt)
    positive("reduction", args.reduction)
    for r in args.confirm_reduction:
        positive("confirm-reduction", r, allow_none=False)
    if args.ranks > 1 and mpiexec_path() is None:
        raise UsageError(f"--ranks {args.ranks}: no mpiexec next to {sys.executable} or on PATH")
    scene = load_scene(args.scene, overrides=args.set)
    text = read_scene_source(args.scene)[0]
    doc = apply_overrides(tomllib.loads(text), args.set, str(args.scene))
    if not args.target:
        raise UsageError("--target: give at least one, e.g. --target angle_of_repose=32+-1")
    if not 1 <= len(args.vary) <= 3:
        raise UsageError(f"--vary: give 1 to 3 parameters (got {len(args.vary)})")
    targets = [parse_target(t, scene) for t in args.target]
    if len({t.name for t in targets}) < len(targets):
        raise UsageError("--target: each measure may be given once")
    params = [parse_vary(v, doc, scene) for v in args.vary]
    if len({p.name for p in params}) < len(params) or \
            len({k for p in params for k in p.keys}) < sum(len(p.keys) for p in params):
        raise UsageError("--vary: the parameters overlap (each scene key may be varied once)")
    reduction = args.reduction if args.reduction is not None else scene.contact.stiffness_reduction
    if args.reduction is not None and args.reduction < 1:
        raise UsageError(f"--reduction = {args.reduction:g}: must be >= 1")
    dt = args.dt if args.dt is not None else scaled_step(scene, reduction)
    _check_step(scene, reduction, dt, "--reduction")
    for r in args.confirm_reduction:
        if r < 1:
            raise UsageError(f"--confirm-reduction = {r:g}: must be >= 1")
        _check_step(scene, r, scaled_step(scene, r), "--confirm-reduction")
    out_dir = args.out if args.out is not None else \
        Path("pdem-out") / f"calibrate-{Path(str(args.scene)).stem}"
    if args.remeasure and not args.resume:
        raise UsageError("--remeasure: only with --resume (it measures a recorded calibration's "
                         "members again)")
    settings = settings_of(args, doc, targets, params, reduction, dt)
    record = load_record(out_dir, settings, resume=args.resume)
    if record is None:
        if args.remeasure:
            raise UsageError(f"--remeasure: {out_dir} holds no calibration.json to measure again")
        record = new_record(settings, scene)
    out_dir.mkdir(parents=True, exist_ok=True)
    source = str(args.scene)
    try:
        if args.remeasure:
            from pdem.app.calibrate_report import save_record
            n = len(remeasure(record, targets, out))
            out(f"calibrate: remeasured {len(record['evaluations'])} evaluation(s), "
                f"{n} changed")
            save_record(out_dir, record)
        record = calibrate(args, out, source, scene, doc, targets, params, reduction, dt, record,
                           out_dir)
        best = {p.name: _round(float(v), 3) for p, v in
                zip(params, record["posterior"]["mode_values"])}
        record["confirmation"] = confirm(args, source, scene, targets, params, best, reduction,
                                         dt, out_dir, out)
    except MemberError as exc:
        raise UsageError(str(exc)) from None
    written = write_outputs(out_dir, record, scene, doc, targets, params, best, args)
    out("wrote " + ", ".join(str(out_dir / w) for w in written))
    return EXIT_OK
