"""Stages: continue a checkpoint's particles under a changed scene.

``python -m pdem run --restart CK --scene NEW.toml`` starts a new run of scene NEW from the
particles of checkpoint CK, which another scene (or NEW itself) wrote: a wall removed, a friction
changed, an inlet added. Unlike a plain restart (:func:`pdem.engine.state.load_checkpoint_collective`,
which refuses any change of physics and continues bit for bit), a stage is a new run:

What carries over, by particle id:
    positions, velocities, spins, radii, masses, the forces and torques of the checkpoint's last
    step (they drive the first half kick; the stage's law acts from the first force evaluation,
    one half step later), and the contact history: the pair springs of every history sub-model
    that both scenes use (the Mindlin tangential spring, walton_braun's largest overlap, the
    epsd rolling spring), and the wall
    springs of the walls that are the same in both scenes (same kind, geometry and material,
    matched in order).
What starts afresh:
    the clock (step 0, t = 0: the stage scene's inlets, wall motions and duration count from the
    stage's start), the output folder, removal counts and the energy audit, the neighbour lists,
    skin, ghost width and decomposition (from the stage scene), the time step (the stage scene's
    or ``--dt``), springs of sub-models or walls the checkpoint's scene did not have (zero).
What must match, checked here (a :class:`StageError` names the problem):
    every material the checkpoint's particles use exists in the stage scene by name with the same
    density (masses carry over); every particle lies inside the stage scene's domain; no particle
    lies behind a plane wall or overlaps a wall that is new to the stage by more than
    ``[stability] max_overlap_ratio`` of its radius; the stage scene has no ``[[particles]]``
    blocks (particles added in a stage come from its inlets).
"""
from __future__ import annotations

import numpy as np

from pdem.core.walls import cylinder_distances, describe_wall


class StageError(ValueError):
    """A checkpoint that cannot start a stage of the given scene (the message says why)."""


#: floats of contact history per sub-model, in the order the contact kernels store them
#: (pdem.model.contact.ContactModel.history_width): the Mindlin spring, walton_braun's largest
#: overlap, the epsd rolling spring
_HISTORY_PARTS = (("tangential", "mindlin", 3), ("normal", "walton_braun", 1),
                  ("rolling", "epsd", 3))


def history_columns(contact: dict) -> dict[str, slice]:
    """Columns of the per-contact history row that each history sub-model of ``contact`` (a
    resolved ``[contact]`` section) occupies: {"tangential": slice(0, 3), ...}."""
    cols, start = {}, 0
    for key, model, width in _HISTORY_PARTS:
        if contact.get(key) == model:
            cols[key] = slice(start, start + width)
            start += width
    return cols


def _same_wall(a: dict, b: dict) -> bool:
    """Walls equal in kind, geometry and material (the name may change)."""
    return {k: v for k, v in a.items() if k != "name"} == {k: v for k, v in b.items() if k != "name"}


def match_walls(old: list[dict], new: list[dict]) -> list[int]:
    """For each wall of ``new`` (resolved dicts), the index of the equal wall of ``old`` it takes
    the springs of, or -1: matched in order, each old wall at most once."""
    used, match = set(), []
    for w in new:
        j = next((k for k, o in enumerate(old) if k not in used and _same_wall(o, w)), -1)
        if j >= 0:
            used.add(j)
        match.append(j)
    return match


def _wall_overlaps(wall, pos: np.ndarray, rad: np.ndarray) -> np.ndarray:
    """Overlap [m] of each sphere with ``wall`` (negative: a gap); a centre behind a plane or a
    one-sided cylinder gives an overlap above its radius."""
    if wall.kind == "plane":
        n = np.asarray(wall.normal, float)
        d = (pos - np.asarray(wall.point, float)) @ (n / np.linalg.norm(n))
    elif wall.kind == "cylinder":
        d = cylinder_distances(wall, pos)
    else:
        c = np.asarray(wall.corner, float)
        e1 = np.asarray(wall.edge1, float)
        e2 = np.asarray(wall.edge2, float)
        q = pos - c
        s = np.clip(q @ e1 / (e1 @ e1), 0.0, 1.0)
        t = np.clip(q @ e2 / (e2 @ e2), 0.0, 1.0)
        d = np.linalg.norm(pos - (c + s[:, None] * e1 + t[:, None] * e2), axis=1)
    return rad - d


def _check_stage_pairs(scene, used: list[str], counts: np.ndarray, old_names: list[str]) -> None:
    """Every pair the checkpoint's particles can form (with each other, with the stage's inlets
    and walls) needs an [[interactions]] entry of the stage scene."""
    have = {frozenset(it.materials) for it in scene.interactions}
    partners = [(m, "the checkpoint's particles") for m in used]
    partners += [(inl.material, f"inlets[{k}]") for k, inl in enumerate(scene.inlets)]
    partners += [(w.material, f"walls[{k}]") for k, w in enumerate(scene.walls)]
    for a in used:
        for b, label in partners:
            if a == b and label.startswith("the checkpoint") and counts[old_names.index(a)] < 2:
                continue
            if frozenset((a, b)) not in have:
                raise StageError(
                    f"{scene.source}: interactions: the checkpoint's {a!r} particles can touch "
                    f"{label} ({b!r}) but no [[interactions]] entry has materials = "
                    f"[{a!r}, {b!r}]; add one")


def stage_state(ck, scene) -> tuple[dict, list[str]]:
    """The ``Simulation(restart=...)`` dict that starts scene ``scene`` (a pdem.scene.Scene) from
    checkpoint ``ck`` (a pdem.io.Checkpoint) as a stage, and lines saying what carried over.
    Raises :class:`StageError`."""
    from pdem.io.checkpoint import resolved_scene

    st = ck.state
    old = ck.scene_resolved
    new = resolved_scene(scene)
    where = f"{scene.source}"
    if scene.particles:
        raise StageError(
            f"{where}: particles: a stage continues the particles of the checkpoint; its "
            f"scene's [[particles]] blocks ({len(scene.particles)}) would add to them, which "
            "stages do not do: add particles with an [[inlets]] entry, or remove the blocks")
    meshes = [f"walls[{k}]" for k, w in enumerate(scene.walls) if w.kind == "mesh"]
    meshes += [f"the checkpoint's walls[{k}]" for k, w in enumerate(old["walls"])
               if w.get("kind") == "mesh"]
    if meshes:
        raise StageError(f"{where}: {meshes[0]}: stages do not carry mesh walls yet (their "
                         "per-triangle springs are not matched between scenes)")
    ids = np.asarray(st["id"], np.int64)
    pos = np.asarray(st["position"], float)
    rad = np.asarray(st["radius"], float)
    mass = np.asarray(st["mass"], float)
    n = len(ids)

    # materials by name; the mass (from the old density) must agree with the new density
    old_names = [m["name"] for m in old["materials"]]
    new_index = {m.name: k for k, m in enumerate(scene.materials)}
    new_density = {m.name: m.density for m in scene.materials}
    old_type = np.asarray(st["type"], np.int64)
    new_type = np.zeros(n, np.int32)
    for t in np.unique(old_type):
        name = old_names[int(t)]
        if name not in new_index:
            raise StageError(
                f"{where}: materials: the checkpoint's particles are made of {name!r}, which "
                f"the stage scene does not define (it has {', '.join(map(repr, new_index))}); "
                f"add a [[materials]] entry named {name!r}")
        rho_old = next(m["density"] for m in old["materials"] if m["name"] == name)
        if rho_old != new_density[name]:
            raise StageError(
                f"{where}: materials ({name!r}).density = {new_density[name]:g} kg/m^3 "
                f"differs from the checkpoint's {rho_old:g} kg/m^3; the particles carry their "
                "masses into the stage, so the density must stay (give the changed material "
                "another name only for new particles)")
        new_type[old_type == t] = new_index[name]

    _check_stage_pairs(scene, [old_names[int(t)] for t in np.unique(old_type)],
                       np.bincount(old_type, minlength=len(old_names)), old_names)

    lo = np.asarray(scene.domain.lo, float)
    hi = np.asarray(scene.domain.hi, float)
    outside = np.flatnonzero(np.any((pos < lo) | (pos > hi), axis=1))
    if outside.size:
        i = int(outside[0])
        raise StageError(
            f"{where}: domain: {outside.size} of the checkpoint's particles lie outside the "
            f"stage scene's domain (lo {lo.tolist()}, hi {hi.tolist()}), the first id "
            f"{int(ids[i])} at {pos[i].tolist()}; enlarge [domain]")

    match = match_walls(old["walls"], new["walls"])
    ratio = scene.stability.max_overlap_ratio
    for w, wall in enumerate(scene.walls):
        if match[w] >= 0 or n == 0:
            continue
        ov = _wall_overlaps(wall, pos, rad)
        bad = np.flatnonzero(ov > ratio * rad)
        if bad.size:
            i = int(bad[np.argmax(ov[bad] / rad[bad])])
            raise StageError(
                f"{where}: walls[{w}]: {describe_wall(wall, w)} is new to the stage and "
                f"{bad.size} particle(s) overlap it by more than max_overlap_ratio = {ratio:g} "
                f"of their radius, the worst id {int(ids[i])} (centre {pos[i].tolist()}) by "
                f"{ov[i]:.3g} m; move the wall clear of the particles")

    # contact history: column blocks of the sub-models both scenes keep
    old_cols = history_columns(old["contact"])
    new_cols = history_columns(new["contact"])
    h_old = sum(s.stop - s.start for s in old_cols.values())
    h_new = sum(s.stop - s.start for s in new_cols.values())
    kept = [k for k in new_cols if k in old_cols]
    pair_ids = np.asarray(st.get("pair_ids", np.zeros((0, 2), np.int64)), np.int64).reshape(-1, 2)
    old_springs = np.asarray(st.get("pair_springs", np.zeros((0, max(h_old, 1)))), float)
    old_springs = old_springs.reshape(len(pair_ids), -1) if len(pair_ids) else np.zeros((0, h_old))
    springs = np.zeros((len(pair_ids), h_new))
    n_wo = len(old["walls"])
    old_wall = np.asarray(st.get("wall_springs", np.zeros(0)), float)
    old_wall = (old_wall.reshape(n, n_wo, h_old) if h_old and n_wo and old_wall.size
                else np.zeros((n, n_wo, h_old)))
    wall_springs = np.zeros((n, len(scene.walls), h_new))
    for k in kept:
        springs[:, new_cols[k]] = old_springs[:, old_cols[k]]
        for w, j in enumerate(match):
            if j >= 0:
                wall_springs[:, w, new_cols[k]] = old_wall[:, j, old_cols[k]]

    restart = {
        "id": ids, "position": pos, "v": np.asarray(st["v"], float),
        "omega": np.asarray(st["omega"], float), "radius": rad, "mass": mass,
        "type": new_type, "f": np.asarray(st["f"], float),
        "torque": np.asarray(st["torque"], float),
        # lists are built afresh from where the particles are now
        "position_at_build": pos.copy(),
        "pair_ids": pair_ids if h_new else np.zeros((0, 2), np.int64),
        "pair_springs": springs, "wall_springs": wall_springs,
        "n_total_initial": int(st["n_total_initial"]),
        # fixed particles ([[particles]] fixed = true) stay fixed
        **({"fixed": np.asarray(st["fixed"], bool)} if st.get("fixed") is not None else {}),
        # the stage's own clock, time step, widths and audit
        "step": 0, "time": 0.0, "dt": None, "skin": None, "ghost_width": None,
        "removed": 0, "removed_ids": np.zeros(0, np.int64),
        "removed_energies": np.zeros(0), "removed_energy": 0.0, "rebuilds": 0,
        "last_overlap_ratio": 0.0, "last_contacts": 0, "last_wall_contacts": 0,
        "energy_reference": np.zeros(0),
    }
    carried = ", ".join({"normal": "walton_braun largest overlaps"}.get(k, f"{k} springs")
                        for k in kept) or "no springs (no history sub-model in both)"
    dropped = [k for k in old_cols if k not in new_cols]
    walls_kept = sum(1 for j in match if j >= 0)
    notes = [f"stage: {n} particles from the checkpoint (step {int(st['step'])}, t = "
             f"{float(st['time']):.6g} s of scene {ck.scene_name!r}); the stage's clock starts at 0",
             f"stage: carried positions, velocities, spins, last forces, {carried}; wall springs "
             f"of {walls_kept} of {len(scene.walls)} wall(s) (the others are new or changed)"
             + (f"; dropped {', '.join(dropped)} springs (not in the stage's contact model)"
                if dropped and len(pair_ids) else "")]
    return restart, notes


def load_stage_collective(path, scene, comm) -> tuple:
    """Read checkpoint ``path`` on rank 0 and turn it into a stage of ``scene`` (collective):
    (restart dict, notes, checkpoint) on every rank. Raises :class:`StageError` or
    :class:`pdem.io.CheckpointError` on every rank."""
    from pdem.io.checkpoint import CheckpointError, read_checkpoint
    result = None
    if comm.rank == 0:
        try:
            ck = read_checkpoint(path)
            restart, notes = stage_state(ck, scene)
            result = ("ok", (restart, notes, ck))
        except (CheckpointError, StageError) as exc:
            result = (type(exc).__name__, str(exc))
    if comm.size > 1:
        result = comm.bcast(result, root=0)
    if result[0] == "CheckpointError":
        raise CheckpointError(result[1])
    if result[0] == "StageError":
        raise StageError(result[1])
    return result[1]
