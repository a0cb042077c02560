"""The members of a sweep setting: one ``pdem run`` per seed offset, resumable, and their numbers.

Member k of a setting (stiffness reduction R, time step dt) is the scene with
``contact.stiffness_reduction = R``, ``simulation.dt = dt``, every inlet's and generated
block's ``seed`` increased by k (k = 0 is the scene itself), ``simulation.duration`` replaced
when the sweep is shortened, and ``output.checkpoint_interval`` set to
:data:`CHECKPOINT_INTERVAL` unless the scene sets one. It runs as a subprocess
``[mpiexec -n M] python -m pdem run DIR/scene.toml --out DIR`` in its own folder ``DIR``
(``OUT/runs/<setting>/seed<k>``), an ordinary run folder (scene.toml, diagnostics.csv,
particles.h5/.xmf, checkpoint.h5, pile.json) plus ``run.log`` and, once the run has ended,
``member.json`` with its numbers (:func:`member_numbers`).

Resuming (:func:`run_member`): a folder with ``member.json`` is done and only read, and so is
a run folder whose diagnostics reach the member's last step and whose ``run.log`` (if any) ends
with ``done:``, not ``unstable:`` (a run started by hand that ended: :func:`read_member`); one
whose diagnostics changed in the last :data:`BUSY_SECONDS` may be running and is left alone
(:class:`MemberBusy`); one with a checkpoint continues with ``--restart DIR/checkpoint.h5`` (bit
for bit: the continuation ends as an uninterrupted run would); else the member starts. A folder
is adopted only when its ``scene.toml`` parses to the member's scene (the
:class:`pdem.scene.Scene` dataclasses equal apart from source, name and description), whatever
its text; a folder holding another scene is an error naming it, never overwritten.
"""
from __future__ import annotations

import dataclasses
import json
import math
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from pdem.analysis.piles import frame_index, measure_piles, pile_geometry, read_frame
from pdem.analysis.settled import packing_fraction, pile_angles, time_to_rest
from pdem.app.launch import mpiexec_path
from pdem.io import read_diagnostics
from pdem.scene import SceneError, load_scene, read_scene_source
from pdem.scene.overrides import apply_overrides
from pdem.scene.writer import dump_toml

__all__ = ["CHECKPOINT_INTERVAL", "REST_KINETIC_ENERGY", "MemberError", "MemberBusy", "member_doc",
           "member_scene", "same_scene", "check_folder", "read_member", "run_member",
           "member_numbers", "wall_seconds"]

CHECKPOINT_INTERVAL = 0.1      # s of simulated time between a member's checkpoints (default)
REST_KINETIC_ENERGY = 1e-6     # J: the pile is at rest once the largest particle KE stays below
BUSY_SECONDS = 120.0           # a folder whose diagnostics changed this recently may be running


class MemberError(Exception):
    """A member that cannot be run or adopted (the sweep stops with exit 2)."""


class MemberBusy(MemberError):
    """A member folder whose diagnostics changed in the last :data:`BUSY_SECONDS`: a run may
    still be going on there."""


def member_doc(source: str, reduction: float, dt: float, seed_offset: int,
               duration: float | None = None, overrides=()) -> dict:
    """The TOML document of member ``seed_offset`` of a setting (see the module docstring);
    ``overrides`` (``--set KEY=VALUE`` items) change the scene first, the setting's stiffness
    reduction and step then replace theirs."""
    try:
        import tomllib
    except ModuleNotFoundError:  # pragma: no cover
        import tomli as tomllib  # type: ignore[no-redef]
    doc = apply_overrides(tomllib.loads(read_scene_source(source)[0]), overrides, str(source))
    doc.setdefault("contact", {})["stiffness_reduction"] = float(reduction)
    doc.setdefault("simulation", {})["dt"] = float(dt)
    if duration is not None:
        doc["simulation"]["duration"] = float(duration)
    for key in ("inlets", "particles"):
        for block in doc.get(key, []):
            if key == "inlets" or "count" in block:     # inlets and generated blocks
                block["seed"] = int(block.get("seed", 0)) + int(seed_offset)
    doc.setdefault("output", {}).setdefault("checkpoint_interval", CHECKPOINT_INTERVAL)
    return doc


def _bare(scene):
    return dataclasses.replace(scene, source="", name="", description="")


def same_scene(a, b) -> bool:
    """Whether two parsed scenes describe the same run (source, name, description aside)."""
    return _bare(a) == _bare(b)


def _difference(a, b) -> str:
    a, b = _bare(a), _bare(b)
    for f in dataclasses.fields(a):
        if getattr(a, f.name) != getattr(b, f.name):
            return f"[{f.name}] differs"
    return "no difference"


def _mpiexec() -> str:
    found = mpiexec_path()
    if not found:
        raise MemberError("--ranks > 1 needs mpiexec next to the Python interpreter or on PATH")
    return found


def wall_seconds(diag: dict) -> float:
    """Wall time [s] of the stepping loop over every segment of a run (each ``--restart``
    starts the ``wall_seconds`` column again from 0; the rows a killed segment wrote after its
    last checkpoint were dropped with the steps they timed)."""
    w = np.asarray(diag.get("wall_seconds", ()), float)
    if len(w) == 0:
        return math.nan
    ends = np.nonzero(np.diff(w) < 0)[0]
    return float(np.sum(w[ends]) + w[-1])


def member_numbers(folder: Path, scene, rest_threshold: float = REST_KINETIC_ENERGY) -> dict:
    """The numbers of an ended member from its folder: wall time, steps, particle-steps/s
    (sum over diagnostics intervals of the particle count times the steps), final max KE,
    removed particles, largest overlap, time to rest, and from the last frame the angles
    (:func:`pile_angles`) and the packing fraction of every compartment."""
    path = folder / "diagnostics.csv"
    diag = read_diagnostics(path) if path.is_file() else {}
    out = {"steps": 0, "time": math.nan, "wall_seconds": math.nan,
           "particle_steps_per_second": math.nan, "final_max_kinetic_energy": math.nan,
           "removed": 0, "max_overlap_ratio": math.nan, "time_to_rest": math.nan,
           "rest_threshold": rest_threshold, "angle_of_repose": math.nan, "angle_note": "",
           "packing_fraction": math.nan, "compartments": {}}
    if len(diag.get("step", ())):
        steps = np.asarray(diag["step"], float)
        wall = wall_seconds(diag)
        particle_steps = float(np.sum(np.asarray(diag["particles"], float)[1:] * np.diff(steps)))
        out.update(steps=int(steps[-1]), time=float(diag["time"][-1]), wall_seconds=wall,
                   particle_steps_per_second=particle_steps / wall if wall > 0 else math.nan,
                   final_max_kinetic_energy=float(diag["max_kinetic_energy"][-1]),
                   removed=int(diag["removed"][-1]),
                   max_overlap_ratio=float(np.max(diag["max_overlap_ratio"])),
                   time_to_rest=time_to_rest(diag["time"], diag["max_kinetic_energy"],
                                             rest_threshold))
    frames = frame_index(folder / "particles.h5")
    if not frames or frames[-1][2] == 0:
        out["angle_note"] = "no particle frame written" if not frames else "no particles left"
        return out
    angles = pile_angles(measure_piles(folder, scene, frames))
    fr = read_frame(folder / "particles.h5", frames[-1][0])
    for comp in pile_geometry(scene)["compartments"]:
        entry = dict(angles["compartments"].get(comp["key"], {}))
        try:
            entry["packing_fraction"] = packing_fraction(fr["position"], fr["radius"], scene,
                                                         comp["bounds"])
        except ValueError:
            entry["packing_fraction"] = math.nan
        out["compartments"][comp["key"]] = entry
    out.update(angle_of_repose=angles["angle_of_repose"], angle_note=angles["note"],
               main_compartment=angles["main"],
               packing_fraction=out["compartments"].get(angles["main"], {}).get(
                   "packing_fraction", math.nan))
    return out


def _json_safe(x):
    if isinstance(x, dict):
        return {k: _json_safe(v) for k, v in x.items()}
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def _from_json(x):
    if isinstance(x, dict):
        return {k: _from_json(v) for k, v in x.items()}
    return math.nan if x is None else x


def member_scene(doc: dict, folder: Path):
    """The parsed scene of member ``doc`` as its folder's ``scene.toml`` would hold it."""
    from pdem.scene import parse_scene
    return parse_scene(dump_toml(doc), source=str(folder / "scene.toml"), name="scene")


def check_folder(folder: Path, scene) -> None:
    """MemberError unless ``folder/scene.toml`` parses to ``scene`` (:func:`same_scene`)."""
    try:
        there = load_scene(folder / "scene.toml")
    except (SceneError, OSError) as exc:
        raise MemberError(f"{folder}: its scene.toml cannot be read ({exc}); move the folder "
                          "away to run this member") from None
    if not same_scene(there, scene):
        raise MemberError(f"{folder}: holds a different scene than this member "
                          f"({_difference(there, scene)}); move the folder away or choose "
                          "another --out")


def _last_verdict(folder: Path) -> str:
    """The last ``done:`` or ``unstable: ...`` line of ``run.log`` ('' without either)."""
    path = folder / "run.log"
    if not path.is_file():
        return ""
    last = ""
    with open(path, encoding="utf-8", errors="replace") as fh:
        for line in fh:
            if line.startswith(("done:", "unstable: ")):
                last = line.rstrip()
    return last


def _ended(folder: Path, scene) -> bool:
    """Whether the run in ``folder`` reached the member's last step and ended there (its
    run.log, if any, says ``done:`` last)."""
    path = folder / "diagnostics.csv"
    if not path.is_file():
        return False
    diag = read_diagnostics(path)
    if not len(diag.get("step", ())):
        return False
    last = int(round(scene.simulation.duration / scene.simulation.dt))
    return int(diag["step"][-1]) >= last and not _last_verdict(folder).startswith("unstable")


def read_member(doc: dict, folder: Path, *, rest_threshold: float = REST_KINETIC_ENERGY,
                record: bool = True):
    """The numbers of member ``doc`` if ``folder`` holds it ended (``member.json``, or a run
    that reached its last step: see the module docstring; ``record`` writes ``member.json``
    for the latter), else None. MemberError for a folder of another scene, MemberBusy for
    one that may be running."""
    scene = member_scene(doc, folder)
    if not (folder / "scene.toml").is_file():
        return None
    check_folder(folder, scene)
    marker = folder / "member.json"
    if marker.is_file():
        done = _from_json(json.loads(marker.read_text(encoding="utf-8")))
        done["resumed"] = "done"
        return done
    diag = folder / "diagnostics.csv"
    if diag.is_file() and time.time() - diag.stat().st_mtime < BUSY_SECONDS:
        raise MemberBusy(f"{folder}: its diagnostics.csv was written "
                         f"{time.time() - diag.stat().st_mtime:.0f} s ago: a run may still "
                         "be going on there; wait for it or stop it, then run the sweep again")
    if not _ended(folder, scene):
        return None
    numbers = member_numbers(folder, load_scene(folder / "scene.toml"), rest_threshold)
    numbers.update(stable=True, reason="")
    if record:
        marker.write_text(json.dumps(_json_safe(numbers), indent=2), encoding="utf-8")
    numbers["resumed"] = "done"
    return numbers


def run_member(doc: dict, folder: Path, *, ranks: int = 1, log=print,
               rest_threshold: float = REST_KINETIC_ENERGY, force: bool = False) -> dict:
    """Run, continue or read member ``doc`` in ``folder`` (see the module docstring); returns
    its numbers plus ``stable``, ``reason`` and ``resumed`` ("done", "restart" or "").
    ``force``: the run passes ``--force`` (a step the start-up check refuses runs anyway)."""
    done = read_member(doc, folder, rest_threshold=rest_threshold)
    if done is not None:
        return done
    marker = folder / "member.json"
    resumed = ""
    if (folder / "scene.toml").is_file():
        if (folder / "checkpoint.h5").is_file():
            resumed = "restart"
    else:
        if folder.exists() and any(folder.iterdir()):
            raise MemberError(f"{folder}: exists without a scene.toml; move it away or choose "
                              "another --out")
        folder.mkdir(parents=True, exist_ok=True)
        (folder / "scene.toml").write_text(dump_toml(doc), encoding="utf-8")
    cmd = [sys.executable, "-m", "pdem", "run", str(folder / "scene.toml"), "--out", str(folder)]
    if resumed:
        cmd += ["--restart", str(folder / "checkpoint.h5")]
    if force:
        cmd.append("--force")
    if ranks > 1:
        cmd = [_mpiexec(), "-n", str(ranks)] + cmd
    log(f"    {'continuing from ' + str(folder / 'checkpoint.h5') if resumed else 'running ' + str(folder)}")
    with open(folder / "run.log", "a", encoding="utf-8") as fh:
        fh.write(f"$ {' '.join(cmd)}\n")
        fh.flush()
        proc = subprocess.run(cmd, stdout=fh, stderr=subprocess.PIPE, text=True)
        fh.write(proc.stderr)
    stable, reason = True, ""
    if proc.returncode == 3:
        stable = False
        reason = next((ln[len("unstable: "):] for ln in proc.stderr.splitlines()
                       if ln.startswith("unstable: ")), proc.stderr.strip()[-300:])
    elif proc.returncode != 0:
        raise MemberError(f"{folder}: `{' '.join(cmd)}` failed (exit {proc.returncode}): "
                          f"{proc.stderr.strip()[-500:]}")
    numbers = member_numbers(folder, load_scene(folder / "scene.toml"), rest_threshold)
    numbers.update(stable=stable, reason=reason)
    marker.write_text(json.dumps(_json_safe(numbers), indent=2), encoding="utf-8")
    numbers["resumed"] = resumed
    return numbers
