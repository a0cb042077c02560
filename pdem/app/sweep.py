"""``python -m pdem sweep``: the speed-accuracy trade of stiffness reduction and time step, measured.

For every stiffness reduction R (E and G of every material of the scene, as the scene file gives
them, divided by R: this replaces the scene's own ``contact.stiffness_reduction``) and every time
step (a fraction of the Rayleigh time at that stiffness, or an absolute step written ``1e-5s``):

micro-benchmarks, at the scene's particle material, radius, interactions, contact model and
``simulation.max_impact_speed`` v (no gravity):
    * head-on particle-particle impact at relative speed v and particle-wall impact at v: measured
      restitution and its relative error against the requested one, each the worst of three
      phases of the first contact step within a step (at coarse steps the result depends on where
      the contact starts between two steps);
    * the largest overlap / radius ratio and the number of steps the contact lasts;
    * the energy error of the same head-on impact made elastic (``damping = "none"``,
      KE_after / KE_before - 1; > 0 is energy created by the integrator);
    * the tangential restitution -u_t'/u_t of the contact point of an oblique wall impact at 20 deg
      from the normal, and its absolute difference to the finest setting of the sweep;
the scene itself, ``--seeds N`` times (members, pdem.app.sweep_members: member k has every
inlet's and generated block's seed + k; each a ``pdem run`` subprocess, ``mpiexec -n M`` with
``--ranks M``, in ``runs/<setting>/seed<k>``, resumable), to the scene's duration unless
``--duration``: per member the wall time of the stepping loop, particle-steps/s, final maximum
kinetic energy, maximum overlap ratio, particles removed, time to rest, and from the last frame
the angle of repose per compartment and flank (``pdem.analysis.piles.measure_piles``) and the
packing fraction (``pdem.analysis.settled``); per setting their mean and 95 % Student-t
half-width over the seeds, and the angle's Welch difference to the reference setting (the
stiffest, finest) with a verdict and the smallest difference N seeds detect
(``pdem.analysis.tradeoff``, ``pdem.analysis.statistics``). The single-run columns
(``angle_of_repose``, ``wall_seconds`` ...) hold the means; ``stable`` is False when the
stability monitor stopped any member (``InstabilityError``, exit 3), with the reason. A setting that
pdem's start-up check of the time step refuses (pdem.engine.startcheck: the max_dt_ratio ceiling or
an impact of some contact pair of the scene off by more than max_restitution_error, or creating
energy) is recorded as refused = True with the refusal as its reason, and its scene part is not
run; its micro-benchmark columns still show what the step does to an impact.

Modules: this one parses the arguments and runs the settings; ``pdem.app.sweep_impacts`` the
micro-benchmarks, ``pdem.app.sweep_members`` the scene runs (members), ``pdem.analysis.tradeoff``
the tolerance checks, Pareto front, recommendation and seed statistics, ``pdem.app.sweep_report``
the csv and markdown, ``pdem.app.sweep_figures`` the pictures.

Outputs in ``--out``: ``sweep.csv`` (one row per setting), ``sweep.md`` (recommendation, the seed
statistics, the cost in accuracy of every coarser step, and the paragraph for the README on the
paper's configuration), the pictures ``sweep.png``, ``angle.png``, ``pareto.png``,
``kinetic_energy.png``, ``piles.png`` (pdem.app.sweep_figures), and ``runs/<setting>/seed<k>/``,
each member's run folder.
"""
from __future__ import annotations

import math
from pathlib import Path

from pdem.analysis.tradeoff import compare_to_reference, finalize, summarize_members
from pdem.app.sweep_impacts import micro_benchmarks, start_up_refusal
from pdem.model import rayleigh_time
from pdem.app.sweep_members import REST_KINETIC_ENERGY, MemberError, member_doc, run_member
from pdem.app.sweep_figures import plot, plot_angle, plot_kinetic_energy, plot_piles, plot_pareto
from pdem.app.sweep_report import fmt, paper_paragraph, short, write_csv, write_markdown
from pdem.engine.impacts import benchmark_setup

DEFAULT_TOLERANCE = "restitution=1%,overlap=1%,angle=1deg"
TOLERANCE_KEYS = {
    "restitution": "relative error of the restitution (worst of particle-particle and -wall)",
    "overlap": "largest overlap / radius (impacts and scene)",
    "angle": "angle of repose against the finest setting [deg]",
    "energy": "|energy error| of an elastic impact (relative)",
    "tangential": "|tangential restitution - finest setting's|",
}


REFUSED_NOTE = "scene not run where pdem refuses the step at start-up"


class SweepError(Exception):
    """Bad sweep input (the CLI turns it into exit 2)."""


def not_run(note: str) -> dict:
    """The scene columns of a setting whose scene part is not run (``note`` says why)."""
    return {"scene_steps": 0, "wall_seconds": math.nan, "stable_scene": True,
            "reason_scene": "", "angle_of_repose": math.nan, "angle_note": note,
            "particle_steps_per_second": math.nan, "final_max_kinetic_energy": math.nan,
            "max_overlap_ratio_scene": math.nan, "removed": 0, "scene_time": math.nan,
            "seeds": 0}


def add_arguments(parser) -> None:
    parser.add_argument("scene", nargs="?", default="sandpile",
                        help="scene file (TOML) or embedded scene name; default sandpile")
    parser.add_argument("--reduction", default="1,10,100",
                        help="comma-separated stiffness reductions >= 1 (E and G divided by each; "
                             "replaces the scene's contact.stiffness_reduction); default 1,10,100")
    parser.add_argument("--dt-fraction", default="0.05,0.1,0.2,0.5,1,2",
                        help="comma-separated time steps as fractions of the Rayleigh time at "
                             "each stiffness; an entry ending in 's' is an absolute step "
                             "(e.g. 1e-5s); default 0.05,0.1,0.2,0.5,1,2")
    parser.add_argument("--duration", type=float, default=None,
                        help="simulated seconds of the scene part (default: the scene's duration)")
    parser.add_argument("--ranks", type=int, default=1,
                        help="run each member under mpiexec -n N (default 1: serial)")
    parser.add_argument("--seeds", type=int, default=1,
                        help="members per setting: member k runs the scene with every inlet's "
                             "and generated block's seed + k (default 1: the scene itself)")
    parser.add_argument("--rest-ke", type=float, default=REST_KINETIC_ENERGY,
                        help="at rest once the largest particle kinetic energy stays below this "
                             f"[J] (default {REST_KINETIC_ENERGY:g})")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", dest="set",
                        help="change the scene before it is validated, as pdem run --set does "
                             "(repeatable); the sweep's reductions and steps then replace the "
                             "scene's")
    parser.add_argument("--adopt", action="append", default=[], metavar="SETTING=DIR",
                        help="take the members of SETTING (e.g. r1_dt1e-06) from DIR/seed<k> "
                             "(folders started by hand with pdem run; their scene.toml must "
                             "parse to the member's scene); repeatable")
    parser.add_argument("--tolerance", default=DEFAULT_TOLERANCE,
                        help="acceptance limits, e.g. restitution=1%%,overlap=1%%,angle=1deg "
                             "(also energy=, tangential=); default " + DEFAULT_TOLERANCE.replace("%", "%%"))
    parser.add_argument("--no-scene", action="store_true",
                        help="micro-benchmarks only (skip running the scene)")
    parser.add_argument("--out", type=Path, default=None,
                        help="output folder (default pdem-out/sweep-<scene>)")


def parse_list(text: str, name: str, minimum: float) -> list:
    out = []
    for item in str(text).split(","):
        item = item.strip()
        if not item:
            continue
        try:
            v = float(item)
        except ValueError:
            raise SweepError(f"--{name}: {item!r} is not a number") from None
        if not math.isfinite(v) or v < minimum or (minimum == 0 and v == 0):
            raise SweepError(f"--{name}: {item!r} must be a finite number "
                             + (f">= {minimum:g}" if minimum else "> 0"))
        out.append(v)
    if not out:
        raise SweepError(f"--{name}: empty list")
    return sorted(set(out))


def parse_steps(text: str) -> list:
    """``[(kind, value)]`` with kind "fraction" (of t_R) or "seconds"."""
    out = []
    for item in str(text).split(","):
        item = item.strip()
        if not item:
            continue
        kind = "fraction"
        raw = item
        if item.lower().endswith("s"):
            kind, raw = "seconds", item[:-1]
        try:
            v = float(raw)
        except ValueError:
            raise SweepError(f"--dt-fraction: {item!r} is neither a number nor a step in "
                             "seconds like 1e-5s") from None
        if not math.isfinite(v) or v <= 0:
            raise SweepError(f"--dt-fraction: {item!r} must be > 0")
        if (kind, v) not in out:
            out.append((kind, v))
    if not out:
        raise SweepError("--dt-fraction: empty list")
    return out


def parse_tolerance(text: str) -> dict:
    """``"restitution=1%,overlap=1%,angle=1deg"`` -> {"restitution": 0.01, ...} (angle in deg)."""
    tol = {}
    for item in str(text).split(","):
        item = item.strip()
        if not item:
            continue
        if "=" not in item:
            raise SweepError(f"--tolerance: {item!r}: expected KEY=VALUE, keys: "
                             + ", ".join(TOLERANCE_KEYS))
        key, raw = (s.strip() for s in item.split("=", 1))
        if key not in TOLERANCE_KEYS:
            raise SweepError(f"--tolerance: unknown key {key!r}; keys: " + ", ".join(TOLERANCE_KEYS))
        scale = 1.0
        if raw.endswith("%"):
            raw, scale = raw[:-1], 0.01
        elif raw.endswith("deg"):
            raw = raw[:-3]
            if key != "angle":
                raise SweepError(f"--tolerance: {key} takes a fraction or a percentage, not deg")
        try:
            v = float(raw) * scale
        except ValueError:
            raise SweepError(f"--tolerance: {item!r}: {raw!r} is not a number") from None
        if not math.isfinite(v) or v < 0:
            raise SweepError(f"--tolerance: {item!r} must be >= 0")
        tol[key] = v
    return tol


def setting_label(reduction: float, dt: float) -> str:
    """The folder name of a setting under ``OUT/runs``: ``r<reduction>_dt<dt>``."""
    return f"r{reduction:g}_dt{dt:.3g}".replace("+", "")


def parse_adopt(items) -> dict:
    """``["r1_dt1e-06=DIR", ...]`` -> {label: Path(DIR)}: the setting's members are
    DIR/seed<k> instead of OUT/runs/<label>/seed<k>."""
    out = {}
    for item in items or ():
        label, sep, folder = str(item).partition("=")
        if not sep or not label.strip() or not folder.strip():
            raise SweepError(f"--adopt {item!r}: expected SETTING=DIR, e.g. r1_dt1e-06=runs/initial")
        out[label.strip()] = Path(folder.strip())
    return out


def run_setting(source: str, row: dict, *, seeds: int, duration, ranks: int, folder: Path,
                rest_threshold: float, log, overrides=()) -> dict:
    """The scene columns of one setting from its ``seeds`` members (pdem.app.sweep_members):
    the per-seed means and 95 % half-widths (pdem.analysis.tradeoff.summarize_members), and
    the columns of a single run (angle, wall time, final max KE ...: their means)."""
    members = []
    for k in range(seeds):
        doc = member_doc(source, row["reduction"], row["dt"], k, duration, overrides)
        m = run_member(doc, folder / f"seed{k}", ranks=ranks, log=log,
                       rest_threshold=rest_threshold)
        log(f"    seed {k}{' (done before)' if m['resumed'] == 'done' else ''}: angle "
            f"{fmt(m['angle_of_repose'], '.2f')} deg, packing {fmt(m['packing_fraction'], '.3f')}, "
            f"rest at {fmt(m['time_to_rest'], '.3g')} s, wall {fmt(m['wall_seconds'], '.1f')} s"
            + ("" if m["stable"] else f", unstable ({short(m['reason'])})"))
        members.append(m)
    col = summarize_members(members)
    unstable = [m for m in members if not m["stable"]]
    notes = [m["angle_note"] for m in members if m.get("angle_note")]
    col.update(scene_steps=max(m["steps"] for m in members),
               scene_time=max(m["time"] for m in members),
               wall_seconds=col["wall_seconds_mean"],
               particle_steps_per_second=col["particle_steps_per_second_mean"],
               final_max_kinetic_energy=col["final_max_kinetic_energy_mean"],
               max_overlap_ratio_scene=max(m["max_overlap_ratio"] for m in members),
               removed=max(m["removed"] for m in members),
               angle_of_repose=col["angle_of_repose_mean"],
               angle_note=notes[0] if notes else "", stable_scene=not unstable,
               reason_scene=unstable[0]["reason"] if unstable else "", _members=members,
               _folder=folder)
    return col


def sweep(scene_source: str, reductions, steps, *, duration=None, ranks=1, tol=None,
          out_dir: Path, run_scene=True, seeds: int = 1, adopt=None,
          rest_threshold: float = REST_KINETIC_ENERGY, overrides=(), log=print) -> tuple:
    """Every setting of ``reductions`` x ``steps``: micro-benchmarks, the start-up check, and
    (``run_scene``) ``seeds`` members each; returns ``(rows, scene, notes, impact speed)``."""
    from pdem.scene import load_scene
    scene = load_scene(scene_source, overrides=overrides)
    tol = parse_tolerance(DEFAULT_TOLERANCE) if tol is None else tol
    adopt = adopt or {}
    setup = benchmark_setup(scene)
    out_dir.mkdir(parents=True, exist_ok=True)
    T = duration if duration is not None else scene.simulation.duration
    rows = []
    notes = []
    for red in reductions:
        t_r = rayleigh_time(scene, red)
        for kind, value in steps:
            dt = value * t_r if kind == "fraction" else value
            row = {"reduction": float(red), "dt": float(dt), "dt_fraction": dt / t_r,
                   "t_rayleigh": t_r}
            tag = setting_label(red, dt)
            log(f"sweep: reduction {red:g}, dt = {dt:.3g} s ({dt / t_r:.3g} t_R): impacts ...")
            row.update(micro_benchmarks(setup, red, dt))
            refusal = start_up_refusal(scene, red, dt)
            if refusal:
                log(f"  refused at start-up: {short(refusal)}")
                col = dict(not_run(REFUSED_NOTE), refused_scene=refusal)
            elif run_scene:
                log(f"  scene {scene.name}: {seeds} member(s) of {max(1, int(round(T / dt)))} "
                    f"steps to t = {T:.4g} s ...")
                col = run_setting(scene_source, row, seeds=seeds, duration=duration, ranks=ranks,
                                  overrides=overrides,
                                  folder=adopt.get(tag, out_dir / "runs" / tag),
                                  rest_threshold=rest_threshold, log=log)
            else:
                col = not_run("scene not run (--no-scene)")
            refused = col.pop("refused_scene", "")
            row.update(col)
            row["stable"] = bool(col["stable_scene"])
            row["refused"] = bool(refused)
            row["refusal"] = refused
            micro = row.pop("_micro_reason", "")
            reasons = [x for x in (f"refused at start-up: {refused}" if refused else "", micro,
                                   col.get("reason_scene", "")) if x]
            row["reason"] = "; ".join(reasons)
            row["reason_scene"] = col.get("reason_scene", "")
            row["_micro_reason"] = micro if not row["impacts_stable"] else ""
            if col.get("angle_note") and col["angle_note"] not in notes:
                notes.append(col["angle_note"])
            log(f"  e error {fmt(row['restitution_error'], pct=True)}, overlap "
                f"{fmt(row['max_overlap_ratio_impact'], pct=True)}, "
                f"{fmt(row['steps_per_contact'], '.0f')} steps/contact, scene "
                f"{fmt(row['wall_seconds'], '.2f')} s, stable {row['stable']}"
                + (f" ({row['reason'][:120]})" if row["reason"] else ""))
            rows.append(row)
    rows.sort(key=lambda r: (r["reduction"], r["dt"]))
    finalize(rows, tol)
    compare_to_reference(rows)
    return rows, scene, notes, setup["speed"]


def main(args, out, comm_factory) -> int:
    from pdem.app.errors import UsageError, check_member_options
    try:
        reductions = parse_list(args.reduction, "reduction", 1.0)
        steps = parse_steps(args.dt_fraction)
        tol = parse_tolerance(args.tolerance)
        check_member_options(args)
        adopt = parse_adopt(args.adopt)
    except SweepError as exc:
        raise UsageError(str(exc)) from None
    out_dir = args.out if args.out is not None else Path("pdem-out") / f"sweep-{Path(args.scene).stem}"
    try:
        rows, scene, notes, speed = sweep(args.scene, reductions, steps, duration=args.duration,
                                          ranks=args.ranks, tol=tol, out_dir=out_dir,
                                          run_scene=not args.no_scene, seeds=args.seeds,
                                          adopt=adopt, rest_threshold=args.rest_ke,
                                          overrides=args.set, log=out)
    except (SweepError, MemberError) as exc:
        raise UsageError(str(exc)) from None
    shortened = ""
    if args.no_scene:
        shortened = " (skipped with --no-scene)"
    elif args.duration is not None and args.duration < scene.simulation.duration:
        shortened = (f" (shortened with --duration to the first {args.duration:g} s of its "
                     f"{scene.simulation.duration:g} s)")
    command = "python -m pdem sweep " + " ".join(
        [args.scene, "--reduction", args.reduction, "--dt-fraction", args.dt_fraction]
        + (["--duration", f"{args.duration:g}"] if args.duration is not None else [])
        + (["--ranks", str(args.ranks)] if args.ranks != 1 else [])
        + (["--seeds", str(args.seeds)] if args.seeds != 1 else [])
        + (["--rest-ke", f"{args.rest_ke:g}"] if args.rest_ke != REST_KINETIC_ENERGY else [])
        + [f"--adopt={k}={v}" for k, v in adopt.items()]
        + (["--no-scene"] if args.no_scene else [])
        + ["--tolerance", args.tolerance, "--out", str(out_dir)])
    write_csv(rows, out_dir / "sweep.csv")
    written = [out_dir / "sweep.csv"]
    pictures = [("sweep.png", lambda p: plot(rows, p)), ("angle.png", lambda p: plot_angle(rows, p)),
                ("pareto.png", lambda p: plot_pareto(rows, p)),
                ("kinetic_energy.png", lambda p: plot_kinetic_energy(rows, p)),
                ("piles.png", lambda p: plot_piles(rows, scene, p))]
    for name, draw in pictures:
        try:
            if draw(out_dir / name):
                written.append(out_dir / name)
        except Exception as exc:  # noqa: BLE001 - the charts are a convenience
            notes.append(f"{name} not written: {type(exc).__name__}: {exc}")
    write_markdown(rows, out_dir / "sweep.md", scene=scene, command=command, tol=tol,
                   shortened=shortened, notes=notes, impact_speed=speed,
                   rest_threshold=args.rest_ke)
    written.append(out_dir / "sweep.md")
    out("wrote " + ", ".join(str(p) for p in written))
    out(paper_paragraph(rows, scene.name, shortened, speed))
    return 0
