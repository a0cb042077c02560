"""The state of a simulation by particle id, independent of the rank count: frames and the full
state gathered to rank 0, the checkpoint written from it, and the helpers that install a
checkpoint's state into a new :class:`pdem.engine.simulation.Simulation` (springs, bookkeeping,
insertion progress), and the diagnostics row reduced over ranks. Every function taking ``sim``
is collective unless it says otherwise."""
from __future__ import annotations

import time
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from decomposition import BrickLayout

from pdem.core.integrate import gravity_potential, kinetic_energy_stats
from pdem.core.neighbor import locality_order
from pdem.engine.loads import wall_load_row, wall_loads
from pdem.engine.monitor import report_lost_particles
from pdem.engine.periodic import outside_box

if TYPE_CHECKING:
    from pdem.io.checkpoint import Checkpoint


DIAGNOSTIC_COLUMNS = ["step", "time", "particles", "contacts", "wall_contacts",
                      "max_kinetic_energy", "max_kinetic_energy_id", "total_kinetic_energy",
                      "max_overlap_ratio", "removed", "imbalance", "wall_seconds"]


def restart_arrays(restart: dict) -> dict:
    """The per-particle arrays of a checkpoint state under the Simulation's row names."""
    out = {"position": restart["position"], "velocity": restart["v"],
           "angular_velocity": restart["omega"], "radius": restart["radius"],
           "material": restart["type"].astype(np.int32),
           "gid": restart["id"].astype(np.int64), "mass": restart["mass"],
           "force": restart["f"], "torque": restart["torque"]}
    if restart.get("fixed") is not None:
        out["fixed"] = np.asarray(restart["fixed"], bool)
    return out


def restore_springs(sim, owned: dict, restart: dict, mine: np.ndarray) -> None:
    """Fill the per-particle spring tables of the owned rows from a global state."""
    n = len(mine)
    gid = owned["gid"]
    row_of = np.full(int(restart["id"].max()) + 1 if len(restart["id"]) else 1, -1, np.int64)
    row_of[gid] = np.arange(n)
    keys = np.asarray(restart["pair_ids"], np.int64).reshape(-1, 2)
    H = sim.contact.history_width
    springs = np.asarray(restart["pair_springs"], float).reshape(-1, H)
    rows, partners, values = [], [], []
    for end, other in ((0, 1), (1, 0)):
        r = row_of[keys[:, end]]
        sel = r >= 0
        rows.append(r[sel])
        partners.append(keys[sel, other])
        values.append(springs[sel])
    rows = np.concatenate(rows)
    partners = np.concatenate(partners)
    values = np.concatenate(values)
    counts = np.bincount(rows, minlength=n) if len(rows) else np.zeros(n, np.int64)
    K = int(sim.comm.allreduce(int(max(counts.max() if n else 0, 1)), "max"))
    table_partner = np.full((n, K), -1, np.int64)
    table_spring = np.zeros((n, K, H))
    order = np.argsort(rows, kind="stable")
    rows, partners, values = rows[order], partners[order], values[order]
    starts = np.searchsorted(rows, np.arange(n))
    slot = np.arange(len(rows)) - starts[rows] if len(rows) else np.zeros(0, np.int64)
    table_partner[rows, slot] = partners
    table_spring[rows, slot] = values
    owned["contact_partner"] = table_partner
    owned["contact_spring"] = table_spring
    if sim.walls.count:
        owned["wall_spring"] = np.ascontiguousarray(
            np.asarray(restart["wall_springs"], float).reshape(-1, sim.walls.count, H)[mine])


def saved_cuts(restart: dict | None) -> tuple | None:
    """The cuts of every axis (x, y, z arrays [m]) a checkpoint's run ended with, or None:
    ``decomposition_grid`` (3,) with ``decomposition_cuts`` (the px + 1, py + 1, pz + 1 cuts
    one after the other), or in a checkpoint written before bricks ``slab_cuts`` (ranks + 1
    cuts along the slab axis, which it does not name: returned as a 1-tuple)."""
    if restart is None:
        return None
    grid = restart.get("decomposition_grid")
    if grid is not None and len(grid) == 3:
        flat = np.asarray(restart["decomposition_cuts"], float)
        return tuple(np.split(flat, np.cumsum(np.asarray(grid, np.int64) + 1)[:2]))
    cuts = restart.get("slab_cuts")
    return None if cuts is None or len(cuts) < 2 else (np.asarray(cuts, float),)


def decomposition_layout(grid, lo, hi, restart: dict | None,
                         periodic=(False, False, False)) -> BrickLayout:
    """Bricks ``grid`` over the domain ``lo``..``hi`` [m], wrapping along the ``periodic`` axes:
    uniform, or on a restart with the same grid the cuts the load balancer had moved there, so
    that every rank owns what it owned in the run continued (the results do not depend on it,
    the imbalance does). Cuts of a checkpoint written before bricks serve a grid of slabs over
    as many ranks along an axis they span."""
    layout = BrickLayout.uniform(grid, lo, hi, periodic)
    saved = saved_cuts(restart)
    if saved is None:
        return layout
    if len(saved) == 3 and tuple(len(c) - 1 for c in saved) == tuple(grid):
        return BrickLayout(saved, periodic)
    cut = [a for a in range(3) if grid[a] > 1]
    if len(saved) == 1 and len(cut) == 1:
        # the slab axis is not stored: cuts that span the domain along it are taken for it
        a, cuts = cut[0], saved[0]
        if len(cuts) == grid[a] + 1 and cuts[0] == lo[a] and cuts[-1] == hi[a]:
            return layout.with_cuts(a, cuts)
    return layout


def restart_metadata(sim) -> dict:
    """Bookkeeping a checkpoint needs besides the particle state (collective)."""
    mine = (list(sim.removed_ids), list(sim.removed_energies))
    pieces = sim.comm.gather(mine, root=0) if sim.comm.size > 1 else [mine]
    ids = np.array([i for p in (pieces or []) for i in p[0]], np.int64)
    energies = np.array([e for p in (pieces or []) for e in p[1]], float)
    by_id = np.argsort(ids, kind="stable")
    removed_energy = sim.comm.allreduce(float(sim.removed_energy), "sum")
    ratio = sim.comm.allreduce(float(sim.last_overlap_ratio), "max")
    contacts = sim.comm.allreduce(int(sim.last_contacts), "sum")
    wall_contacts = sim.comm.allreduce(int(sim.last_wall_contacts), "sum")
    removed = sim.comm.allreduce(int(sim.removed), "sum")
    reference = sim.monitor.energy_reference
    # the named walls' loads at this step: a continuation cannot recompute them
    loads = {"wall_loads": wall_loads(sim)} if sim.named_walls else {}
    return {**loads,
        "step": sim.step, "time": sim.time, "dt": sim.dt,
        "n_total_initial": sim.next_id, "removed": removed,
        "removed_ids": ids[by_id], "removed_energies": energies[by_id],
        "removed_energy": removed_energy, "rebuilds": sim.rebuilds,
        "skin": sim.skin, "ghost_width": sim.ghost_width,
        "decomposition_grid": np.asarray(sim.decomp.layout.grid, np.int64),
        "decomposition_cuts": np.concatenate(sim.decomp.layout.cuts).astype(float),
        "last_overlap_ratio": ratio, "last_contacts": contacts,
        "last_wall_contacts": wall_contacts,
        "energy_reference": np.array(reference if reference else [], float),
    }


def gather_frame(sim, dynamics: bool = False) -> dict | None:
    """Every particle once (no ghosts), sorted by id, on rank 0 (None elsewhere).

    ``dynamics``: also the force ``f`` and ``torque`` of the last step (for checkpoints)."""
    n = sim.n_owned
    loc = sim.local
    part = {
        "position": loc["position"][:n], "id": loc["gid"][:n],
        "type": loc["material"][:n].astype(np.int32), "radius": loc["radius"][:n],
        "mass": loc["mass"][:n], "v": loc["velocity"][:n],
        "omega": loc["angular_velocity"][:n] if sim.rotation else np.zeros((n, 3)),
    }
    if dynamics:
        part["position_at_build"] = sim.pos_at_build
        part["f"] = sim.owned_only["force"]
        part["torque"] = sim.owned_only["torque"] if sim.rotation else np.zeros((n, 3))
        if sim._has_fixed:
            part["fixed"] = sim.owned_only["fixed"]
    if sim.comm.size == 1:
        order = np.argsort(part["id"], kind="stable")
        return {k: np.ascontiguousarray(v[order]) for k, v in part.items()}
    pieces = sim.comm.gather(part, root=0)
    if pieces is None:
        return None
    merged = {k: np.concatenate([p[k] for p in pieces]) for k in part}
    order = np.argsort(merged["id"], kind="stable")
    return {k: np.ascontiguousarray(v[order]) for k, v in merged.items()}


def global_state(sim) -> dict | None:
    """Full per-particle state by id on rank 0 (for tests and checkpoints): the frame fields
    plus the contact springs as (id_lo, id_hi, spring) rows sorted by key."""
    frame = gather_frame(sim, dynamics=True)
    pairs = None
    if sim.with_history:
        n = sim.n_owned
        gid = sim.local["gid"]
        nz = np.any(sim.pair_hist != 0.0, axis=1) & (sim.pair_lo < n)
        keys = np.stack([gid[sim.pair_lo[nz]], gid[sim.pair_hi[nz]]], axis=1)
        springs = sim.pair_hist[nz]
        wall = sim.owned_only["wall_spring"]
        wall_rows = np.repeat(gid[:n], sim.walls.count) if sim.walls.count else np.zeros(0, np.int64)
        H = sim.contact.history_width
        piece = (keys, springs, wall_rows, wall.reshape(-1, H))
        pieces = sim.comm.gather(piece, root=0) if sim.comm.size > 1 else [piece]
        if pieces is not None:
            keys = np.concatenate([p[0] for p in pieces]) if pieces else np.zeros((0, 2), np.int64)
            springs = np.concatenate([p[1] for p in pieces])
            order = np.lexsort((keys[:, 1], keys[:, 0])) if len(keys) else np.zeros(0, int)
            wr = np.concatenate([p[2] for p in pieces])
            wv = np.concatenate([p[3] for p in pieces])
            nw = max(sim.walls.count, 1)
            worder = np.argsort(wr, kind="stable")
            pairs = {"pair_ids": keys[order], "pair_springs": springs[order],
                     "wall_springs": wv[worder].reshape(-1, nw, H) if sim.walls.count else wv}
    if frame is None:
        return None
    if pairs:
        frame.update(pairs)
    return frame


def frame_fields(sim, extra: tuple = ()) -> dict | None:
    """One particle frame on rank 0 (None elsewhere; collective): position, id, type, radius,
    mass, v, omega, plus ``f`` [N] and/or ``rank`` (int32, the owning rank) if in ``extra``."""
    data = gather_frame(sim, dynamics="f" in extra)
    if data is not None:
        data.pop("torque", None)
        data.pop("position_at_build", None)  # restart bookkeeping, not a frame field
        data.pop("fixed", None)
    if "rank" in extra:
        gid = sim.local["gid"][:sim.n_owned]
        pieces = sim.comm.gather(gid.copy(), root=0) if sim.comm.size > 1 else [gid]
        if data is not None:
            ids = np.concatenate(pieces)
            owner = np.concatenate([np.full(len(p), r, np.int32) for r, p in enumerate(pieces)])
            order = np.argsort(ids, kind="stable")
            data["rank"] = np.ascontiguousarray(owner[order])
    return data


def checkpoint_state(sim) -> dict | None:
    """``global_state()`` merged with ``restart_metadata()`` on rank 0 (None elsewhere;
    collective): exactly what ``Simulation(restart=...)`` takes."""
    state = global_state(sim)
    meta = restart_metadata(sim)
    if state is None:
        return None
    inserter = sim.inserter
    extra = {"insertion_state": inserter.state_json()} if inserter is not None else {}
    return {**state, **meta, **extra}


def write_checkpoint_collective(sim, path: Path, scene_text: str) -> Path:
    """Gather the state to rank 0 and write ``path`` atomically there (collective);
    ``scene_text``: the TOML text of the scene, stored with it."""
    from pdem import __version__
    from pdem.io.checkpoint import resolved_scene, write_checkpoint
    state = checkpoint_state(sim)
    ok, err = True, ""
    if state is not None:
        try:
            write_checkpoint(path, state, scene_toml=scene_text,
                             scene_resolved=resolved_scene(sim.scene), scene_name=sim.scene.name,
                             scene_source=str(sim.scene.source), pdem_version=__version__,
                             ranks=sim.comm.size)
        except Exception as exc:  # noqa: BLE001 - reported on every rank below
            ok, err = False, f"{type(exc).__name__}: {exc}"
    if sim.comm.size > 1:
        ok, err = sim.comm.bcast((ok, err), root=0)
    if not ok:
        raise RuntimeError(f"writing checkpoint {path} failed: {err}")
    return Path(path)


def restore_insertion(sim, state: dict) -> None:
    """Give ``sim``'s inserter the progress and random-generator state of a checkpoint (every
    rank; the state is the same everywhere). Raises :class:`pdem.io.CheckpointError` when the
    scene has inlets but the checkpoint holds no insertion state."""
    from pdem.io.checkpoint import CheckpointError
    inserter = sim.inserter
    saved = state.get("insertion_state")
    if inserter is None:
        return
    if saved is None:
        raise CheckpointError("the scene has inlets but the checkpoint holds no insertion state")
    try:
        inserter.restore(saved)
    except (ValueError, KeyError) as exc:
        raise CheckpointError(f"insertion state: {exc}") from None


def load_checkpoint_collective(path: Path, scene, comm) -> "Checkpoint":
    """Read and verify checkpoint ``path`` on rank 0, check it belongs to ``scene``, and hand it
    to every rank (collective). Raises :class:`pdem.io.CheckpointError` on every rank."""
    from pdem.io.checkpoint import (CheckpointError, physics_digest, read_checkpoint,
                                    resolved_scene, scene_differences)
    result = None
    if comm.rank == 0:
        try:
            ck = read_checkpoint(path)
            mine = resolved_scene(scene)
            # recomputed from the stored scene (which the checkpoint's digest covers) rather
            # than taken from the stored hash: which keys count as physics is this pdem's rule,
            # not the writer's
            theirs = physics_digest(ck.scene_resolved)
            if theirs != physics_digest(mine):
                diffs = "; ".join(scene_differences(ck.scene_resolved, mine))
                raise CheckpointError(
                    f"{path}: checkpoint belongs to another scene: it was written for scene "
                    f"{ck.scene_name!r} ({ck.scene_source}, physics hash "
                    f"{theirs[:12]}), but the scene given is {scene.name!r} "
                    f"({scene.source}, physics hash {physics_digest(mine)[:12]}); they differ in "
                    f"{diffs or 'their physics settings'}; restart with the scene the checkpoint "
                    "was written for (its text is stored in the checkpoint, /scene/toml)")
            result = ("ok", ck)
        except CheckpointError as exc:
            result = ("error", str(exc))
    if comm.size > 1:
        result = comm.bcast(result, root=0)
    if result[0] == "error":
        raise CheckpointError(result[1])
    return result[1]


def restore_bookkeeping(sim, restart: dict) -> None:
    """Step, time, removals, rebuild count, overlap and energy reference of a checkpoint, put
    into a freshly installed ``sim``: rank 0 carries the totals so far (every count and energy is
    summed over ranks)."""
    root = sim.rank == 0
    sim.step = int(restart["step"])
    sim.time = float(restart["time"])
    sim.removed = int(restart["removed"]) if root else 0
    sim.removed_ids = [int(i) for i in restart["removed_ids"]] if root else []
    sim.removed_energies = [float(e) for e in restart["removed_energies"]] if root else []
    sim.removed_energy = float(restart["removed_energy"]) if root else 0.0
    sim.rebuilds = int(restart["rebuilds"])
    sim.last_overlap_ratio = float(restart["last_overlap_ratio"])
    if restart.get("energy_reference") is not None and len(restart["energy_reference"]):
        sim.monitor.energy_reference = tuple(float(x) for x in restart["energy_reference"])
    # per-rank contact counts are only used in diagnostics, which recomputes after a step
    sim.last_contacts = int(restart["last_contacts"]) if root else 0
    sim.last_wall_contacts = int(restart["last_wall_contacts"]) if root else 0
    if sim.named_walls:
        # a checkpoint without them (written before wall loads existed, or for other names):
        # the continuation's first row says "not known" (nan) rather than a wrong zero
        loads = restart.get("wall_loads")
        known = loads is not None and np.size(loads) == 6 * len(sim.named_walls)
        sim.restored_wall_loads = (sim.step, np.asarray(loads, float) if known
                                   else np.full((len(sim.named_walls), 6), np.nan))


def diagnostics_row(sim) -> dict:
    """Global diagnostics row (collective: every rank must call it).

    Also records the energy balance that ``check_energy`` tests."""
    t0 = time.perf_counter()
    loc = sim.local
    n = sim.n_owned
    kmax, krow, ktot = kinetic_energy_stats(n, loc["velocity"], loc["mass"],
                                            sim._omega, sim._inertia, sim.rotation)
    kid = int(loc["gid"][krow]) if krow >= 0 else -1
    potential, total_mass = gravity_potential(n, loc["position"], loc["mass"], sim.gravity)
    # the releasable energy is only needed for the monitor's reference (check_energy)
    releasable = (ktot + potential
                  - sim.monitor.lowest_potential(loc["radius"][:n], loc["mass"][:n])
                  if sim.monitor.energy_reference is None else 0.0)
    rows = sim._fixed_rows
    if len(rows) and sim.monitor.energy_reference is None:
        # a fixed particle can release nothing: its height does not count in the budget
        fixed_potential = -float(loc["mass"][rows] @ (loc["position"][rows] @ sim.gravity))
        releasable -= fixed_potential - sim.monitor.lowest_potential(loc["radius"][rows],
                                                                     loc["mass"][rows])
    sums = sim.comm.allreduce_array(
        np.array([float(n), float(sim.last_contacts), float(sim.last_wall_contacts),
                  ktot, float(sim.removed), potential, releasable, sim.removed_energy]),
        "sum")
    best, best_id = sim.comm.maxloc(float(kmax), kid)
    ratio = sim.comm.allreduce(float(sim.last_overlap_ratio), "max")
    counts = sim.comm.allgather(n)
    mean = sum(counts) / len(counts)
    imbalance = max(counts) / mean if mean > 0 else 1.0
    loads = wall_load_row(sim)
    sim.timers["diagnostics"] += time.perf_counter() - t0
    row = {
        "step": sim.step, "time": sim.time, "particles": int(sums[0]),
        "contacts": int(sums[1]), "wall_contacts": int(sums[2]),
        "max_kinetic_energy": max(best, 0.0), "max_kinetic_energy_id": int(best_id),
        "total_kinetic_energy": float(sums[3]), "max_overlap_ratio": ratio,
        "removed": int(sums[4]), "imbalance": imbalance,
    }
    row.update(loads)
    expected = sim.next_id - int(sums[4])
    if int(sums[0]) != expected:
        report_lost_particles(sim.comm, sim.local["gid"][:n], sim.removed_ids,
                              sim.next_id, sim.step, expected, int(sums[0]))
    energy = float(sums[3] + sums[5] + sums[7])
    sim.monitor.last_energy = (energy, float(sums[6]), best, best_id)
    return row


def remove_escaped(sim, owned: dict) -> dict:
    """``owned`` without the rows whose centre left the open domain box (along an axis that
    does not wrap); their ids, count and the energy each carries out (kinetic + gravitational,
    -m x . g, + rotational) are booked in ``sim`` for the energy balance and the audit (this
    rank only)."""
    pos = owned["position"]
    outside = outside_box(pos, sim.domain_lo, sim.domain_hi, sim.model.periodic)
    if not outside.any():
        return owned
    sim.monitor.note_tunnel(owned, np.flatnonzero(outside), removed=True)
    sim.removed_ids.extend(int(g) for g in owned["gid"][outside])
    sim.removed += int(outside.sum())
    m = owned["mass"][outside]
    v = owned["velocity"][outside]
    e = 0.5 * m * np.einsum("ij,ij->i", v, v) - m * (pos[outside] @ sim.gravity)
    if sim.rotation:
        w = owned["angular_velocity"][outside]
        e += 0.5 * owned["inertia"][outside] * np.einsum("ij,ij->i", w, w)
    sim.removed_energies.extend(float(x) for x in e)
    sim.removed_energy += float(e.sum())
    keep = ~outside
    return {k: np.ascontiguousarray(a[keep]) for k, a in owned.items()}


def sorted_for_locality(owned: dict, domain_lo, ghost_width: float) -> dict:
    """Owned rows in cell order (pdem.core.neighbor.locality_order); order changes no result."""
    order = locality_order(owned["position"], owned["gid"], domain_lo, ghost_width)
    if order is None:
        return owned
    return {k: np.ascontiguousarray(v[order]) for k, v in owned.items()}
