"""The ``pdem`` command (``python -m pdem``): run, params, scenes, scene.

Exit status: see ``EXIT_STATUS_HELP``. Under MPI every rank runs this; only rank 0 prints, and
an error on any rank ends every rank promptly.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
import traceback
from pathlib import Path

from pdem import __version__

EXIT_OK = 0
EXIT_ERROR = 1
EXIT_INPUT = 2
EXIT_UNSTABLE = 3
EXIT_SIGINT = 130    # 128 + SIGINT (2), the shells' convention for "ended by signal N"
EXIT_SIGTERM = 143   # 128 + SIGTERM (15)

EXIT_STATUS_HELP = (
    "exit status: 0 success; 2 bad input (scene, options, checkpoint; the message names the "
    "file, the key and the allowed range); 3 stopped as numerically unstable; 130 stopped by "
    "SIGINT (Ctrl-C), 143 stopped by SIGTERM (in the step loop after writing a last "
    "checkpoint to continue from with --restart; a second signal stops at once); 1 anything "
    "else. Under MPI every rank ends with the same status and rank 0 prints.")


class UsageError(Exception):
    """Bad command-line input (exit 2)."""


class AgreedError(Exception):
    """Raised on every rank at once, after the ranks agreed that one or more of them failed
    (see :func:`_agree`); ``code`` is the exit status, the message names the failed rank(s)."""

    def __init__(self, message: str, code: int):
        super().__init__(message)
        self.code = code


def _agree(comm, work):
    """Run ``work()`` on this rank and let every rank know how every other rank fared before
    any goes on: one allgather of (exit status, message) or None per rank. Where a step can
    fail on some ranks only (each rank reads the scene file itself; rank 0 alone creates the
    output folder), the ranks that did not fail would otherwise walk into the next collective
    and wait there for ever. On one rank the error is simply raised."""
    from pdem.io import CheckpointError
    from pdem.scene import SceneError
    if getattr(comm, "size", 1) <= 1:
        return work()
    value, failure = None, None
    try:
        value = work()
    except (SceneError, UsageError, CheckpointError) as exc:
        failure = (EXIT_INPUT, f"error: {exc}")
    except Exception as exc:  # noqa: BLE001 - reported by every rank below
        failure = (EXIT_ERROR, f"error: {type(exc).__name__}: {exc}")
    outcomes = comm.allgather(failure)
    failed = [(r, f) for r, f in enumerate(outcomes) if f is not None]
    if not failed:
        return value
    if len(failed) == len(outcomes) and len({f for _, f in failed}) == 1:
        raise AgreedError(failed[0][1][1], failed[0][1][0])  # every rank: the same error
    lines = [f"[rank {r}] {msg}" for r, (_, msg) in failed]
    raise AgreedError("\n".join(lines), failed[0][1][0])


# Subcommands that live in their own modules. Each module provides
# ``add_arguments(parser)`` and ``main(args, out, comm_factory) -> int`` (exit status);
# ``comm_factory()`` returns the MPI communicator when the command needs one.
PLUGIN_COMMANDS = {
    "plot": ("pdem.app.plot", "redraw kinetic_energy.png of one or more run folders (overlay)"),
    "sweep": ("pdem.app.sweep", "measure the speed-accuracy trade over stiffness reductions and time steps"),
    "study": ("pdem.app.study", "reproduce the paper's comparison (initial vs reduction 1)"),
}


def _plugin(module: str):
    import importlib
    return importlib.import_module(module)


def _build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m pdem",
        description="pdem: MPI-parallel discrete element method for granular materials "
                    "(Hertz-Mindlin soft spheres, Rayleigh time step). Run serial with "
                    "`python -m pdem run`, parallel with `mpirun -n 2 python -m pdem run`.")
    p.add_argument("--version", action="version", version=f"pdem {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")

    r = sub.add_parser("run", help="run a scene (default: the embedded sandpile)",
                       epilog=EXIT_STATUS_HELP)
    r.add_argument("scene", nargs="?", default="sandpile",
                   help="scene file (TOML) or embedded scene name (see `scenes`); default sandpile")
    r.add_argument("--out", type=Path, default=None,
                   help="output folder (default pdem-out/<scene>)")
    g = r.add_mutually_exclusive_group()
    g.add_argument("--duration", type=float, default=None, help="simulated seconds to run")
    g.add_argument("--steps", type=int, default=None, help="number of time steps to run")
    r.add_argument("--dt", type=float, default=None, help="time step [s], overrides the scene")
    r.add_argument("--no-frames", action="store_true", help="write diagnostics only")
    r.add_argument("--restart", type=Path, default=None, metavar="CHECKPOINT",
                   help="continue from a checkpoint (DIR/checkpoint.h5) of this scene, bit for "
                        "bit, on any number of ranks: --steps N / --duration T more, or without "
                        "either to the scene's duration; output is appended in the checkpoint's "
                        "folder unless --out is given")
    r.add_argument("--force", action="store_true",
                   help="run even if dt exceeds [stability] max_dt_ratio x t_Rayleigh or the "
                        "start-up impact check finds the restitution of some contact pair off "
                        "by more than [stability] max_restitution_error or energy created "
                        "beyond max_energy_gain (library: Simulation(..., force=True))")

    q = sub.add_parser("params", help="print the calibration table (stiffness, damping, time-step limits)")
    q.add_argument("scene", nargs="?", default="sandpile")
    q.add_argument("--json", action="store_true", help="print JSON instead of a table")
    q.add_argument("--reference-overlap", type=float, default=1e-3,
                   help="reference overlap as a fraction of the smaller radius (default 1e-3 = 0.1 %%)")
    q.add_argument("--dt", type=float, default=None, help="time step [s] to report against")

    for name, (module, help_text) in PLUGIN_COMMANDS.items():
        sp = sub.add_parser(name, help=help_text)
        _plugin(module).add_arguments(sp)

    sub.add_parser("scenes", help="list the embedded scenes")
    s = sub.add_parser("scene", help="print an embedded scene as TOML (to copy and edit)")
    s.add_argument("name")
    return p


def _positive(name, value, allow_none=True):
    if value is None and allow_none:
        return value
    if value is None or not math.isfinite(value) or value <= 0:
        raise UsageError(f"--{name} = {value}: must be a positive number")
    return value


def _comm():
    from decomposition import world_comm
    return world_comm()


def _cmd_scenes(args, out) -> int:
    from pdem.scene import list_embedded_scenes
    for name, desc in list_embedded_scenes():
        out(f"{name:<18s} {desc}")
    return EXIT_OK


def _cmd_scene(args, out) -> int:
    from pdem.scene import embedded_scene_text, list_embedded_scenes
    names = [n for n, _ in list_embedded_scenes()]
    if args.name not in names:
        raise UsageError(f"no embedded scene {args.name!r}; available: {', '.join(names)}")
    sys.stdout.write(embedded_scene_text(args.name))
    return EXIT_OK


def _cmd_params(args, out) -> int:
    from pdem.engine.generate import build_particles
    from pdem.analysis.params import calibration_table, format_table
    from pdem.scene import load_scene
    _positive("dt", args.dt)
    _positive("reference-overlap", args.reference_overlap, allow_none=False)
    scene = load_scene(args.scene)
    particles = build_particles(scene)
    table = calibration_table(scene, particles, args.reference_overlap, args.dt)
    out(json.dumps(table, indent=2) if args.json else format_table(table))
    return EXIT_OK


def _cmd_run(args, out, comm) -> int:
    import signal

    from pdem.io import CheckpointError, plot_kinetic_energy
    from pdem.scene import load_scene
    from pdem.engine.driver import run_simulation
    from pdem.engine.simulation import Simulation
    from pdem.engine.state import load_checkpoint_collective, restore_insertion

    def read_input():
        _positive("dt", args.dt)
        _positive("duration", args.duration)
        if args.steps is not None and args.steps < 0:
            raise UsageError(f"--steps = {args.steps}: must be >= 0")
        return load_scene(args.scene)

    scene = _agree(comm, read_input)  # every rank reads the scene file for itself
    root = comm.rank == 0
    say = out if root else (lambda *a, **k: None)
    t0 = time.perf_counter()
    ck = None
    if args.restart is not None:
        try:
            ck = load_checkpoint_collective(args.restart, scene, comm)
        except CheckpointError as exc:
            raise UsageError(f"cannot restart: {exc}") from None
        if args.dt is not None and args.dt != ck.state["dt"]:
            raise UsageError(f"--dt = {args.dt:g} s differs from the checkpoint's dt = "
                             f"{ck.state['dt']!r} s; a continuation must keep the time step "
                             "(leave --dt out)")
    # the time step is checked as the simulation is built (pdem.engine.startcheck: max_dt_ratio
    # ceiling and every contact pair's impact); a refusal is a SceneError (exit 2)
    from pdem.engine.startcheck import format_rows
    sim = Simulation(scene, comm, dt=args.dt, log=say,
                     restart=ck.state if ck is not None else None,
                     force=getattr(args, "force", False))
    if ck is not None:
        try:
            restore_insertion(sim, ck.state)
        except CheckpointError as exc:
            raise UsageError(f"cannot restart: {args.restart}: {exc}") from None
    setup = time.perf_counter() - t0
    impacts = sim.impact_rows
    bad = [r for r in impacts if not r["passed"]]
    ts = sim.timestep
    if args.steps is not None:
        n_steps = args.steps
    elif args.duration is not None:
        n_steps = int(round(args.duration / ts.dt))
    elif ck is not None:  # to the scene's end
        n_steps = max(0, int(round(scene.simulation.duration / ts.dt)) - sim.step)
    else:
        n_steps = int(round(scene.simulation.duration / ts.dt))
    if args.out is not None:
        out_dir = args.out
    elif ck is not None:
        out_dir = Path(args.restart).parent
    else:
        out_dir = Path("pdem-out") / scene.name

    def make_out_dir():  # rank 0 writes every output file
        if not root:
            return
        try:
            out_dir.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise UsageError(f"--out {out_dir}: cannot create the output folder: "
                             f"{exc.strerror or exc}") from None
        if not os.access(out_dir, os.W_OK | os.X_OK):
            raise UsageError(f"--out {out_dir}: the output folder is not writable")

    _agree(comm, make_out_dir)
    say(f"pdem {__version__}: scene {scene.name} ({scene.source}) on {comm.size} rank(s)")
    if ck is not None:
        say(f"  restart from {args.restart}: step {sim.step}, t = {sim.time:.6g} s (written by "
            f"pdem {ck.pdem_version} on {ck.ranks} rank(s))")
        if ck.pdem_version != __version__:
            say(f"  warning: the checkpoint was written by pdem {ck.pdem_version}, this is "
                f"{__version__}; same layout, but the continuation may not be bit-identical")
    say(f"  {sim.next_id} particles, {len(scene.walls)} walls; contact {scene.contact.normal}/"
        f"{scene.contact.damping}/{scene.contact.tangential}, stiffness reduction "
        f"{scene.contact.stiffness_reduction:g}")
    r = ts.ratios()
    say(f"  dt = {ts.dt:.3e} s ({'auto' if ts.auto else 'given'}) = {r['rayleigh']:.3f} t_Rayleigh "
        f"({ts.rayleigh:.3e} s), {r['hertz']:.3f} t_Hertz ({ts.hertz:.3e} s at "
        f"{scene.simulation.max_impact_speed:g} m/s), {r['geometric']:.3f} t_geometric "
        f"({ts.geometric:.3e} s)")
    if impacts:
        say(f"  impact check at {impacts[0]['speed']:g} m/s: {format_rows(impacts)}"
            + (f"  ({len(bad)} pair(s) over the limits: running because of --force)"
               if bad else ""))
    for w in ts.warnings():
        say(f"  warning: {w}")
    say(f"  {n_steps} steps to t = {(sim.step + n_steps) * ts.dt:.4g} s; output in {out_dir}; "
        f"setup {setup:.2f} s")
    summary = run_simulation(sim, n_steps, out_dir, log=say, write_frames=not args.no_frames,
                             restarted=ck is not None)
    say(f"done: {summary.steps} steps in {summary.wall_seconds:.2f} s "
        f"({summary.particle_steps_per_second:,.0f} particle-steps/s), {summary.particles} particles")
    if getattr(sim, "inserter", None) is not None:  # pour insertion: requested vs inserted
        for line in sim.inserter.summary().splitlines():
            say(f"  {line}")
    if summary.removed:
        ids = summary.removed_ids
        shown = ", ".join(str(i) for i in ids[:20]) + (" ..." if len(ids) > 20 else "")
        say(f"  {summary.removed} particle(s) left the domain and were removed: ids {shown}")
    if comm.size > 1:
        say("  particles per rank at the end: " + ", ".join(str(c) for c in summary.rank_counts))
    if root:
        try:
            plot_kinetic_energy([(scene.name, out_dir / "diagnostics.csv")],
                                out_dir / "kinetic_energy.png", max_col="max_kinetic_energy",
                                total_col="total_kinetic_energy")
        except Exception as exc:  # the plot is a convenience; never fail a finished run on it
            say(f"  (kinetic_energy.png not written: {exc})")
        if not args.no_frames and "xdmf" in scene.output.formats and any(scene.simulation.gravity):
            _report_pile(scene, out_dir, say)
        frames = {"xdmf": "particles.xmf", "vtu": "particles.pvd"}
        shown = ", ".join(str(out_dir / frames[f]) for f in scene.output.formats)
        say(f"  wrote {out_dir / 'diagnostics.csv'}"
            + ("" if args.no_frames else f", {shown} (open in ParaView)"))
        if summary.checkpoint is not None:
            say(f"  checkpoint {summary.checkpoint} (continue with --restart "
                f"{summary.checkpoint})")
    if summary.interrupted:
        name = signal.Signals(summary.interrupted).name
        say(f"interrupted by {name} at step {sim.step} (t = {sim.time:.6g} s); checkpoint "
            f"written to {summary.checkpoint}; continue with: python -m pdem run {args.scene} "
            f"--restart {summary.checkpoint}")
        return 128 + summary.interrupted
    return EXIT_OK


def _report_pile(scene, out_dir: Path, say) -> None:
    """Angle of repose of the final frame, per compartment (pdem.analysis.pile via pdem.app.study), in the
    run summary and in pile.json. A state that is not a pile says why instead."""
    from pdem.analysis.piles import frame_index, measure_piles
    h5 = out_dir / "particles.h5"
    if not h5.exists():
        return
    try:
        result = measure_piles(out_dir, scene, frame_index(h5))
    except Exception as exc:  # a convenience at the end of a finished run: never fail on it
        say(f"  (angle of repose not measured: {exc})")
        return
    comps = result.get("compartments", {})
    for key, c in comps.items():
        c.pop("_measurement", None)
        if "error" in c:
            say(f"  angle of repose, {c['name']}: not measured ({c['error']})")
        else:
            fmt = lambda a: "-" if a is None else f"{a:.1f} deg"
            say(f"  angle of repose, {c['name']}: left flank {fmt(c['left_angle_deg'])}, right "
                f"flank {fmt(c['right_angle_deg'])}, mean {fmt(c['mean_angle_deg'])} "
                f"(t = {result['time']:.3g} s)")
    (out_dir / "pile.json").write_text(json.dumps(result, indent=2, default=float))


def main(argv=None) -> int:
    """Entry point; returns the exit status (also used by ``python -m pdem``)."""
    from pdem.scene import SceneError
    from pdem.engine.monitor import InstabilityError

    parser = _build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return EXIT_INPUT

    def out(msg=""):
        print(msg, flush=True)

    comm = None
    try:
        if args.command == "run":
            comm = _comm()
            return _cmd_run(args, out, comm)
        if args.command in PLUGIN_COMMANDS:
            return _plugin(PLUGIN_COMMANDS[args.command][0]).main(args, out, _comm)
        if args.command == "params":
            return _cmd_params(args, out)
        if args.command == "scenes":
            return _cmd_scenes(args, out)
        if args.command == "scene":
            return _cmd_scene(args, out)
    except AgreedError as exc:
        return _fail(comm, exc.code, str(exc), collective=True)
    except (SceneError, UsageError) as exc:
        # outside _agree these come from data every rank holds alike (the parsed scene, the
        # options, the checkpoint rank 0 broadcast), so every rank raises them together
        return _fail(comm, EXIT_INPUT, f"error: {exc}", collective=True)
    except InstabilityError as exc:
        return _fail(comm, EXIT_UNSTABLE, f"unstable: {exc}", collective=True)
    except KeyboardInterrupt:  # Ctrl-C outside the step loop, or a second one inside it
        return _fail(comm, EXIT_SIGINT, "interrupted", collective=False)
    except Exception as exc:  # noqa: BLE001 - last line of defence: one message, all ranks end
        from decomposition import LauncherMismatchError, DecompositionError, MigrationError
        if isinstance(exc, LauncherMismatchError):
            return _fail(None, EXIT_INPUT, f"error: {exc}", collective=False)
        if isinstance(exc, (DecompositionError,)):
            return _fail(comm, EXIT_INPUT, f"error: {exc}", collective=True)
        if isinstance(exc, MigrationError):
            return _fail(comm, EXIT_UNSTABLE, f"unstable: {exc}", collective=True)
        if os.environ.get("PDEM_DEBUG"):
            traceback.print_exc()
        return _fail(comm, EXIT_ERROR, f"error: {type(exc).__name__}: {exc}", collective=False)
    return EXIT_ERROR


def _fail(comm, code: int, message: str, collective: bool) -> int:
    """Report an error once and make sure no rank is left hanging.

    ``collective``: every rank raised the error at the same point (a failure in a step that can
    fail on some ranks only is agreed by :func:`_agree`; instability and migration failures
    by a reduction), so rank 0 prints and all return normally. Otherwise only this rank knows: it prints (with its rank)
    and aborts the whole job."""
    size = getattr(comm, "size", 1) if comm is not None else 1
    if size <= 1:
        print(message, file=sys.stderr, flush=True)
        return code
    if collective:
        if comm.rank == 0:
            print(message, file=sys.stderr, flush=True)
        return code
    print(f"[rank {comm.rank}] {message}", file=sys.stderr, flush=True)
    comm.abort(code)
    return code
