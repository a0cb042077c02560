"""The ``pdem`` command (``python -m pdem``): the argument parser, and the dispatch to the
commands (``run``: :mod:`pdem.app.run`; ``params``, ``scenes``, ``scene``: :mod:`pdem.app.info`;
``plot``, ``sweep``, ``study``, ``calibrate``, ``export``: the modules of :data:`PLUGIN_COMMANDS`).

Exit status: see ``EXIT_STATUS_HELP``. Under MPI every rank runs this; only rank 0 prints, and
an error on any rank ends every rank promptly.
"""
from __future__ import annotations

import argparse
import os
import sys
import traceback
from pathlib import Path

from pdem import __version__
from pdem.app import info, run
from pdem.app.errors import (EXIT_ERROR, EXIT_INPUT, EXIT_SIGINT, EXIT_STATUS_HELP, EXIT_UNSTABLE,
                             AgreedError, UsageError)

# Subcommands that live in their own modules. Each module provides
# ``add_arguments(parser)`` and ``main(args, out, comm_factory) -> int`` (exit status);
# ``comm_factory()`` returns the MPI communicator when the command needs one.
PLUGIN_COMMANDS = {
    "plot": ("pdem.app.plot", "redraw kinetic_energy.png of one or more run folders (overlay)"),
    "sweep": ("pdem.app.sweep", "measure the speed-accuracy trade over stiffness reductions and time steps"),
    "study": ("pdem.app.study", "the paper's question over seeds: what a 10x and 100x stiffness "
                                "reduction change in the pile, against the scatter"),
    "calibrate": ("pdem.app.calibrate", "find the parameters that reproduce measured targets "
                                        "(angle of repose, packing fraction), with their "
                                        "uncertainty, over seeds"),
    "export": ("pdem.app.export", "write a frame of a run as a LAMMPS/LIGGGHTS data file or a CSV"),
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
    r.add_argument("scene", nargs="?", default=None,
                   help="scene file (TOML) or embedded scene name (see `scenes`); default sandpile")
    r.add_argument("--out", type=Path, default=None,
                   help="output folder (default pdem-out/<scene>)")
    g = r.add_mutually_exclusive_group()
    g.add_argument("--duration", type=float, default=None, help="simulated seconds to run")
    g.add_argument("--steps", type=int, default=None, help="number of time steps to run")
    r.add_argument("--dt", type=float, default=None, help="time step [s], overrides the scene")
    r.add_argument("--no-frames", action="store_true", help="write diagnostics only")
    r.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", dest="set",
                   help="change the scene before it is validated (repeatable): a dotted key "
                        "path and a TOML value, e.g. --set simulation.dt=2e-6 --set "
                        "interactions.0.friction=0.3 --set 'contact.normal=\"linear\"'; the "
                        "checkpoint stores the changed scene")
    r.add_argument("--restart", type=Path, default=None, metavar="CHECKPOINT",
                   help="continue from a checkpoint (DIR/checkpoint.h5) of this scene, bit for "
                        "bit, on any number of ranks: --steps N / --duration T more, or without "
                        "either to the scene's duration; output is appended in the checkpoint's "
                        "folder unless --out is given")
    r.add_argument("--scene", type=str, default=None, dest="stage_scene", metavar="SCENE",
                   help="with --restart: start a stage, a new run of SCENE (a changed scene: a "
                        "wall removed, a friction changed, an inlet added) from the checkpoint's "
                        "particles, velocities and contact springs, with its own clock from t = 0 "
                        "(README: Stages)")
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


def _comm():
    from decomposition import world_comm
    return world_comm()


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
            return run.main(args, out, comm)
        if args.command in PLUGIN_COMMANDS:
            return _plugin(PLUGIN_COMMANDS[args.command][0]).main(args, out, _comm)
        if args.command == "params":
            return info.print_params(args, out)
        if args.command == "scenes":
            return info.list_scenes(args, out)
        if args.command == "scene":
            return info.print_scene(args, out)
    except AgreedError as exc:
        return _fail(comm, exc.code, str(exc), collective=True)
    except (SceneError, UsageError) as exc:
        # outside agree() these come from data every rank holds alike (the parsed scene, the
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
        if isinstance(exc, DecompositionError):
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
    fail on some ranks only is agreed by :func:`pdem.app.errors.agree`; instability and
    migration failures by a reduction), so rank 0 prints and all return normally. Otherwise
    only this rank knows: it prints (with its rank) and aborts the whole job."""
    size = comm.size if comm is not None else 1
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
