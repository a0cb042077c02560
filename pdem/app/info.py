"""``python -m pdem scenes``, ``scene NAME`` and ``params [SCENE]``: what pdem holds and what a
scene resolves to, without running anything. Serial; no MPI."""
from __future__ import annotations

import json
import sys

from pdem.app.errors import EXIT_OK, UsageError, positive


def list_scenes(args, out) -> int:
    """``scenes``: the embedded scenes, one a line, with their descriptions."""
    from pdem.scene import list_embedded_scenes
    for name, desc in list_embedded_scenes():
        out(f"{name:<18s} {desc}")
    return EXIT_OK


def print_scene(args, out) -> int:
    """``scene NAME``: the embedded scene's TOML text, verbatim on stdout."""
    from pdem.scene import embedded_scene_text, list_embedded_scenes
    names = [n for n, _ in list_embedded_scenes()]
    if args.name not in names:
        raise UsageError(f"no embedded scene {args.name!r}; available: {', '.join(names)}")
    sys.stdout.write(embedded_scene_text(args.name))
    return EXIT_OK


def print_params(args, out) -> int:
    """``params``: the calibration table (stiffness, damping, time-step limits) of a scene."""
    from pdem.engine.generate import build_particles
    from pdem.analysis.params import calibration_table, format_table
    from pdem.scene import load_scene
    positive("dt", args.dt)
    positive("reference-overlap", args.reference_overlap, allow_none=False)
    scene = load_scene(args.scene)
    particles = build_particles(scene)
    table = calibration_table(scene, particles, args.reference_overlap, args.dt)
    out(json.dumps(table, indent=2) if args.json else format_table(table))
    return EXIT_OK
