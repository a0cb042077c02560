"""Simulation: owns the order of one time step and the state of the particles on this rank.

One step (velocity Verlet, pdem.core.integrate):
1. half kick + drift of the owned rows (also yields the largest displacement since the last
   neighbour-list build);
2. one small reduction: rebuild needed? (max displacement > skin/2), worst overlap, NaN seen,
   a particle gone through a wall (its centre found behind a plane, or a step across a
   rectangle, tested on rebuild steps: ``_check_rectangle_crossing``);
3. on rebuild: store contact springs per particle, remove particles that left the domain,
   rebalance slabs if needed, migrate, build ghosts, rebuild the pair list and restore springs;
   otherwise refresh only the ghost fields that change every step;
4. pair forces (each pair once, canonical orientation) and per-particle accumulation in partner
   id order, walls, gravity;
5. second half kick;
6. on trigger steps: diagnostics (one gather of partials), frames.

This is the only pdem module that talks to ``decomposition`` (through the communicator object
it is given); it never imports mpi4py.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from decomposition import SelfComm, SlabDecomposition, SlabLayout, uniform_cuts

from pdem.core.contact import pair_forces
from pdem.model.contact import ContactModel
from pdem.core.forces import accumulate_forces, wall_forces
from pdem.engine.generate import build_particles
from pdem.engine.monitor import InstabilityError
from pdem.core.integrate import gravity_potential, kick, kick_drift, kinetic_energy_stats
from pdem.core.materials import material_index
from pdem.core.neighbor import (build_adjacency, build_pair_list, count_history_per_particle,
                       restore_history, store_history)
from pdem.core.timestep import choose_time_step
from pdem.core.walls import (WALL_PLANE, WallSet, build_wall_list, check_regions_in_front,
                    describe_wall, lowest_centre_level, rectangle_crossing)
from pdem.scene import source_text

DIAGNOSTIC_COLUMNS = ["step", "time", "particles", "contacts", "wall_contacts",
                      "max_kinetic_energy", "max_kinetic_energy_id", "total_kinetic_energy",
                      "max_overlap_ratio", "removed", "imbalance", "wall_seconds"]

AXES = {"x": 0, "y": 1, "z": 2}


@dataclass
class RunSummary:
    steps: int
    time: float
    wall_seconds: float
    particles: int
    removed: int
    removed_ids: list
    rank_counts: list
    last_diagnostics: dict = field(default_factory=dict)
    timers: dict = field(default_factory=dict)

    @property
    def particle_steps_per_second(self) -> float:
        return self.particles * self.steps / self.wall_seconds if self.wall_seconds > 0 else 0.0


def decomposition_axis(scene) -> int:
    """The slab axis: the scene's choice, or the longest domain axis normal to gravity."""
    choice = scene.decomposition.axis
    if choice != "auto":
        return AXES[choice]
    extent = np.asarray(scene.domain.hi, float) - np.asarray(scene.domain.lo, float)
    g = np.abs(np.asarray(scene.simulation.gravity, float))
    candidates = [k for k in range(3) if g[k] <= 1e-12 * max(g.max(), 1e-300)] if g.max() > 0 else [0, 1, 2]
    if not candidates:
        candidates = [0, 1, 2]
    return max(candidates, key=lambda k: (extent[k], -k))


class Simulation:
    """A scene running on one rank of a communicator (``decomposition.SelfComm`` for serial)."""

    def __init__(self, scene, comm=None, *, dt=None, log=None, restart=None, force=False,
                 check_impacts=True):
        """``restart``: a state dict as returned by :meth:`global_state` (plus ``step``,
        ``time``, ``dt`` and the bookkeeping of :meth:`restart_metadata`) to continue from,
        bit for bit, on any number of ranks; forces are taken from it, not recomputed
        (they depend on half-step velocities that the state no longer holds).

        The time step is checked first (pdem.engine.startcheck: the max_dt_ratio ceiling and one
        impact of every contact pair at that step); a refused step raises
        ``pdem.engine.startcheck.TimeStepError`` (a SceneError) unless ``force`` (the library
        equivalent of ``pdem run --force``). The measured rows are in ``impact_rows``.
        ``check_impacts = False`` skips the measurement (pdem's own micro-impacts)."""
        self.scene = scene
        self.comm = comm if comm is not None else SelfComm()
        self.rank = self.comm.rank
        self.log = log if log is not None else (lambda msg: None)
        self.model = ContactModel.from_scene(scene)
        self.params = self.model.kernel_params()
        self.mat_index = material_index(scene)
        self.walls = WallSet.from_scene(scene, self.mat_index)
        self.wall_geometry = self.walls.geometry
        self.gravity = np.asarray(scene.simulation.gravity, float)
        self.rotation = self.model.rotation
        self.with_history = self.model.history_width > 0
        self.domain_lo = np.asarray(scene.domain.lo, float)
        self.domain_hi = np.asarray(scene.domain.hi, float)

        if restart is None:
            initial = build_particles(scene)
            self.n_total_initial = len(initial["radius"])
            densities = np.array([m.density for m in scene.materials])
            initial["mass"] = (4.0 / 3.0 * math.pi * initial["radius"] ** 3
                               * densities[initial["material"]])
        else:
            initial = {"position": restart["position"], "velocity": restart["v"],
                       "angular_velocity": restart["omega"], "radius": restart["radius"],
                       "material": restart["type"].astype(np.int32),
                       "gid": restart["id"].astype(np.int64), "mass": restart["mass"],
                       "force": restart["f"], "torque": restart["torque"]}
            self.n_total_initial = int(restart["n_total_initial"])
            if dt is None:
                dt = float(restart["dt"])
        self.timestep = choose_time_step(scene, initial, dt, self.model.linear_stiffness)
        self.dt = self.timestep.dt
        self.impact_rows = []
        if check_impacts:
            from pdem.engine.startcheck import check_time_step
            self.impact_rows = check_time_step(scene, self.timestep, simulation_class=type(self),
                                               force=force, log=self.log)
        # the largest sphere present or yet to be poured sets the skin and the ghost width
        radii = [float(initial["radius"].max())] if len(initial["radius"]) else []
        radii += [i.radius for i in getattr(scene, "inlets", ())]
        r_max = max(radii, default=0.0)
        skin = scene.neighbor.skin if scene.neighbor.skin is not None else 0.3 * r_max
        self.skin = float(skin) if skin > 0 else 1e-6
        self.ghost_width = 2.0 * r_max + self.skin
        if restart is not None:
            # the run's own skin and ghost width: the spheres that set them may have left the
            # domain since, and the skin decides the rebuild (and so the removal) schedule
            self.skin = float(restart["skin"])
            self.ghost_width = float(restart["ghost_width"])
        # A step crossing a rectangle (two-sided plate) without the overlap limit noticing moves
        # the centre >= 2 R (1 - max_overlap_ratio); a neighbour-list rebuild follows any step
        # whose displacement since the last build exceeds skin/2, so the crossing test runs on
        # rebuild steps, or on every step when the skin is wide enough to hide such a step.
        radii_min = [float(initial["radius"].min())] if len(initial["radius"]) else []
        r_min = min(radii_min + [i.radius for i in getattr(scene, "inlets", ())], default=0.0)
        self._rectangles = bool(np.any(self.walls.kind != WALL_PLANE))
        self._cross_every_step = self._rectangles and (
            0.5 * self.skin >= 2.0 * r_min * (1.0 - scene.stability.max_overlap_ratio))

        axis = decomposition_axis(scene)
        self.axis = axis
        cuts = uniform_cuts(self.domain_lo[axis], self.domain_hi[axis], self.comm.size)
        saved_cuts = restart.get("slab_cuts") if restart is not None else None
        if saved_cuts is not None and len(saved_cuts) == self.comm.size + 1:
            # the same rank count: the balanced slabs of the run continued, so that every rank
            # owns what it owned there (the results do not depend on it, the imbalance does)
            cuts = np.asarray(saved_cuts, float)
        self.decomp = SlabDecomposition(self.comm, SlabLayout(axis, cuts), self.ghost_width)

        # a continuation takes up the state of the last neighbour-list build: ownership, ghosts
        # and lists from the positions of that build (then the current positions), so that the
        # rebuild criterion (displacement since that build) fires at the very same steps
        build_position = (np.asarray(restart["position_at_build"], float) if restart is not None
                          else initial["position"])
        owner = self.decomp.layout.owner(build_position[:, axis])
        mine = np.nonzero(owner == self.rank)[0]
        owned = {k: np.ascontiguousarray(initial[k][mine]) for k in
                 ("position", "velocity", "radius", "mass", "material", "gid")}
        owned["material"] = owned["material"].astype(np.int32)
        owned["gid"] = owned["gid"].astype(np.int64)
        n = len(mine)
        owned["force"] = (np.ascontiguousarray(initial["force"][mine]) if restart is not None
                          else np.zeros((n, 3)))
        if self.rotation:
            owned["angular_velocity"] = np.ascontiguousarray(initial["angular_velocity"][mine])
            owned["torque"] = (np.ascontiguousarray(initial["torque"][mine]) if restart is not None
                               else np.zeros((n, 3)))
            owned["inertia"] = 0.4 * owned["mass"] * owned["radius"] ** 2
        if self.with_history:
            H = self.model.history_width
            owned["contact_partner"] = np.full((n, 1), -1, np.int64)
            owned["contact_spring"] = np.zeros((n, 1, H))
            owned["wall_spring"] = np.zeros((n, self.walls.count, H))
            if restart is not None:
                self._restore_springs(owned, restart, mine)
        self._owned_only = [k for k in owned if k not in self.model.ghost_fields]
        if restart is not None:
            owned["position_at_build"] = np.ascontiguousarray(build_position[mine])

        self.step = 0
        self.time = 0.0
        self.removed = 0
        self.removed_ids: list[int] = []
        # energy each removed particle carried out [J], in the order of removed_ids: exact per
        # particle whatever the rank count, unlike the running sum removed_energy below
        self.removed_energies: list[float] = []
        self.rebuilds = 0
        self.last_contacts = 0
        self.last_wall_contacts = 0
        self.last_overlap_ratio = 0.0
        # a particle found behind a (one-sided) plane, i.e. gone through it: its report, taken
        # on the state that showed it and raised collectively at the next reduction
        self._pending_tunnel = None
        # per-step reduction buffers: (largest squared displacement, overlap ratio, NaN flag,
        # particle behind a plane flag)
        self._flags_in = np.zeros(4)
        self._flags_out = np.zeros(4)
        self.timers = {k: 0.0 for k in ("integrate", "rebuild", "ghosts", "pairs", "walls",
                                        "accumulate", "diagnostics", "output")}
        # pour insertion (pdem.engine.insertion), None when the scene has no inlet; an inlet region
        # behind a plane wall is refused first (its particles would start behind it)
        check_regions_in_front(scene)
        from pdem.engine.insertion import Inserter
        self.inserter = Inserter(self) if getattr(scene, "inlets", ()) else None
        self._energy_reference = None
        self._last_energy = None
        self.removed_energy = 0.0
        # largest (energy - reference) / releasable seen by check_energy (reported at the end)
        self.energy_growth_max = -math.inf
        self._g_norm = float(np.linalg.norm(self.gravity))
        self._up = -self.gravity / self._g_norm if self._g_norm > 0 else np.zeros(3)
        self._level_cache: dict[float, float] = {}
        # neighbours close in memory from the first step (a settled bed may not rebuild for
        # thousands of steps; measured 1.35x faster than id order on a 32000-sphere bed)
        owned = self._sort_for_locality(owned)
        self._install(owned, initial=True, build_position=owned.pop("position_at_build", None))
        if restart is None:
            self._compute_forces()
        else:
            self.step = int(restart["step"])
            self.time = float(restart["time"])
            # rank 0 carries the totals so far; every count and energy is summed over ranks
            self.removed = int(restart["removed"]) if self.rank == 0 else 0
            self.removed_ids = [int(i) for i in restart["removed_ids"]] if self.rank == 0 else []
            self.removed_energies = ([float(e) for e in restart["removed_energies"]]
                                     if self.rank == 0 else [])
            self.removed_energy = float(restart["removed_energy"]) if self.rank == 0 else 0.0
            self.rebuilds = int(restart["rebuilds"])
            self.last_overlap_ratio = float(restart["last_overlap_ratio"])
            if restart.get("energy_reference") is not None and len(restart["energy_reference"]):
                self._energy_reference = tuple(float(x) for x in restart["energy_reference"])
            # per-rank contact counts are only used in diagnostics, which recomputes after a step
            self.last_contacts = int(restart["last_contacts"]) if self.rank == 0 else 0
            self.last_wall_contacts = int(restart["last_wall_contacts"]) if self.rank == 0 else 0

    def _restore_springs(self, owned: dict, restart: dict, mine: np.ndarray) -> None:
        """Fill the per-particle spring tables of the owned rows from a global state."""
        n = len(mine)
        gid = owned["gid"]
        row_of = np.full(int(restart["id"].max()) + 1 if len(restart["id"]) else 1, -1, np.int64)
        row_of[gid] = np.arange(n)
        keys = np.asarray(restart["pair_ids"], np.int64).reshape(-1, 2)
        H = self.model.history_width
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
        K = int(self.comm.allreduce(int(max(counts.max() if n else 0, 1)), "max"))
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
        if self.walls.count:
            owned["wall_spring"] = np.ascontiguousarray(
                np.asarray(restart["wall_springs"], float).reshape(-1, self.walls.count, H)[mine])

    def restart_metadata(self) -> dict:
        """Bookkeeping a checkpoint needs besides the particle state (collective)."""
        mine = (list(self.removed_ids), list(self.removed_energies))
        pieces = self.comm.gather(mine, root=0) if self.comm.size > 1 else [mine]
        ids = np.array([i for p in (pieces or []) for i in p[0]], np.int64)
        energies = np.array([e for p in (pieces or []) for e in p[1]], float)
        by_id = np.argsort(ids, kind="stable")
        removed_energy = self.comm.allreduce(float(self.removed_energy), "sum")
        ratio = self.comm.allreduce(float(self.last_overlap_ratio), "max")
        contacts = self.comm.allreduce(int(self.last_contacts), "sum")
        wall_contacts = self.comm.allreduce(int(self.last_wall_contacts), "sum")
        removed = self.comm.allreduce(int(self.removed), "sum")
        return {
            "step": self.step, "time": self.time, "dt": self.dt,
            "n_total_initial": self.n_total_initial, "removed": removed,
            "removed_ids": ids[by_id], "removed_energies": energies[by_id],
            "removed_energy": removed_energy, "rebuilds": self.rebuilds,
            "skin": self.skin, "ghost_width": self.ghost_width,
            "slab_cuts": np.asarray(self.decomp.layout.cuts, float),
            "last_overlap_ratio": ratio, "last_contacts": contacts,
            "last_wall_contacts": wall_contacts,
            "energy_reference": np.array(self._energy_reference if self._energy_reference else [],
                                         float),
        }

    # ------------------------------------------------------------------ state layout
    def _install(self, owned: dict, initial: bool = False, build_position=None) -> None:
        """Make ``owned`` the owned rows, build ghosts, the pair list and restore springs.

        ``build_position`` (n_owned, 3) [m], on a restart: the positions of the last build of the
        run continued. Ghosts and lists are built from them, exactly as that build made them
        (lists valid until the displacement since then exceeds skin / 2), then the current
        positions are put in and sent to the ghosts."""
        fields = self.model.ghost_fields
        current = None
        if build_position is not None:
            current = owned["position"]
            owned = dict(owned, position=np.ascontiguousarray(build_position))
        ghosts = self.decomp.build_ghosts(owned, "position", fields)
        self.n_owned = n_owned = len(owned["gid"])
        local = {}
        for f in fields:
            g = ghosts.get(f) if ghosts else None
            if g is None or len(g) == 0:
                local[f] = np.ascontiguousarray(owned[f])
            else:
                local[f] = np.ascontiguousarray(np.concatenate([owned[f], g]))
        self.local = local
        self.n_local = len(local["gid"])
        self.owned_only = {k: owned[k] for k in self._owned_only}
        # views into the local arrays for ghost refreshes
        self._owned_views = {f: local[f][:n_owned] for f in fields}
        self._ghost_views = {f: local[f][n_owned:] for f in fields}
        pair_lo, pair_hi = build_pair_list(local["position"], local["radius"], local["gid"],
                                           n_owned, self.skin)
        self.pair_lo, self.pair_hi = pair_lo, pair_hi
        self.adj_start, self.adj_pair, self.adj_mid = build_adjacency(pair_lo, pair_hi,
                                                                       local["gid"], n_owned)
        n_pairs = len(pair_lo)
        self.pair_force = np.zeros((n_pairs, 3))
        # 1 = "may hold non-zero force or spring": every pair starts so, the pair kernel keeps it
        self.pair_touch = np.ones(n_pairs, np.int8)
        self.pair_scratch = np.empty(n_pairs, np.uint32)
        H = self.model.history_width
        self.pair_torque = np.zeros((n_pairs if self.model.tangential != "none" else 0, 3))
        self.pair_roll = np.zeros((n_pairs if self.model.rolling != "none" else 0, 3))
        if self.with_history:
            self.pair_hist = np.zeros((n_pairs, H))
            restore_history(pair_lo, pair_hi, local["gid"], n_owned,
                            self.owned_only["contact_partner"], self.owned_only["contact_spring"],
                            self.pair_hist)
            # the tables only carry springs across a rebuild (and a migration): free them now,
            # _collect_owned writes fresh ones from the pair list at the next rebuild
            del self.owned_only["contact_partner"], self.owned_only["contact_spring"]
            ws = self.owned_only["wall_spring"]
            self.wall_hist_flat = ws.reshape(n_owned * self.walls.count, H)
        else:
            self.pair_hist = np.zeros((0, 0))  # no history: zero columns, so no kernel writes
            self.wall_hist_flat = np.zeros((0, 0))
        self.pos_at_build = local["position"][:n_owned].copy()
        self.wall_start, self.wall_index = build_wall_list(
            local["position"], local["radius"], n_owned, self.wall_geometry, self.skin,
            self.wall_hist_flat)
        if current is not None:
            local["position"][:n_owned] = current
            self.decomp.refresh_ghosts(self._owned_views, self.model.ghost_refresh_fields,
                                       self._ghost_views)
        self.wall_force = np.zeros((len(self.wall_index), 6))
        self._omega = local["angular_velocity"] if self.rotation else np.zeros((0, 3))
        self._torque = self.owned_only["torque"] if self.rotation else np.zeros((0, 3))
        self._inertia = self.owned_only["inertia"] if self.rotation else np.zeros(0)

    def _free_lists(self) -> None:
        empty3 = np.zeros((0, 3))
        self.pair_lo = self.pair_hi = np.zeros(0, np.uint32)
        self.pair_force = self.pair_torque = self.pair_roll = empty3
        self.pair_hist = np.zeros((0, 0))
        self.pair_touch = np.zeros(0, np.int8)
        self.pair_scratch = np.zeros(0, np.uint32)
        self.adj_pair = np.zeros(0, np.uint32)
        self.wall_index = np.zeros(0, np.int32)
        self.wall_force = np.zeros((0, 6))

    def _collect_owned(self) -> dict:
        """The owned rows as a dict of arrays (copies), with springs written into the tables."""
        n = self.n_owned
        owned = {f: self.local[f][:n].copy() for f in self.model.ghost_fields}
        owned.update(self.owned_only)
        if self.with_history:
            need = count_history_per_particle(self.pair_lo, self.pair_hi, self.pair_hist, n)
            K = int(self.comm.allreduce(int(max(need, 1)), "max"))
            partner = np.full((n, K), -1, np.int64)
            spring = np.zeros((n, K, self.model.history_width))
            store_history(self.pair_lo, self.pair_hi, self.pair_hist, self.local["gid"], n,
                          partner, spring)
            owned["contact_partner"] = partner
            owned["contact_spring"] = spring
        return owned

    def _rebuild(self) -> None:
        owned = self._collect_owned()
        # the springs now live in the per-particle tables: free the pair and wall-list arrays
        # (~330 of ~710 B per particle at N = 32000) before the copies that migration, sorting
        # and the new lists make, rather than holding both generations at once
        self._free_lists()
        # particles that left the open domain box are removed and counted
        pos = owned["position"]
        outside = np.any((pos < self.domain_lo) | (pos > self.domain_hi), axis=1)
        if outside.any():
            if self._pending_tunnel is None:
                self._pending_tunnel = self._tunnel_report(owned, np.flatnonzero(outside),
                                                           removed=True)
            self.removed_ids.extend(int(g) for g in owned["gid"][outside])
            self.removed += int(outside.sum())
            # the energy they carry out still counts in the energy balance
            m = owned["mass"][outside]
            v = owned["velocity"][outside]
            e = 0.5 * m * np.einsum("ij,ij->i", v, v) - m * (pos[outside] @ self.gravity)
            if self.rotation:
                w = owned["angular_velocity"][outside]
                e += 0.5 * owned["inertia"][outside] * np.einsum("ij,ij->i", w, w)
            self.removed_energies.extend(float(x) for x in e)
            self.removed_energy += float(e.sum())
            keep = ~outside
            owned = {k: np.ascontiguousarray(v[keep]) for k, v in owned.items()}
        if self.inserter is not None and self.inserter.due(self.step + 1, self.time + self.dt):
            # new rows for the particles this rank owns; ids continue after every id used so far
            owned = self.inserter.insert(owned, self)
        weights = None
        self.decomp.rebalance(owned["position"][:, self.axis], weights,
                              self.scene.decomposition.imbalance_threshold)
        owned = self.decomp.migrate(owned, "position", "gid")
        owned = self._sort_for_locality(owned)
        self._install(owned)
        self.rebuilds += 1

    def _sort_for_locality(self, owned: dict) -> dict:
        """Reorder owned rows by cell of a coarse grid (then id), so that neighbours sit close in
        memory. Row order never changes results: sums run in partner-id order."""
        n = len(owned["gid"])
        if n < 2:
            return owned
        cell = self.ghost_width
        c = np.floor((owned["position"] - self.domain_lo) / cell).astype(np.int64)
        c = np.clip(c, 0, None)
        dims = c.max(axis=0) + 1
        key = (c[:, 0] * dims[1] + c[:, 1]) * dims[2] + c[:, 2]
        order = np.lexsort((owned["gid"], key))
        if np.all(order[1:] > order[:-1]):
            return owned
        return {k: np.ascontiguousarray(v[order]) for k, v in owned.items()}

    # ------------------------------------------------------------------ physics
    def _compute_forces(self) -> None:
        t0 = time.perf_counter()
        loc = self.local
        contacts, ratio = pair_forces(self.pair_lo, self.pair_hi, loc["position"], loc["velocity"],
                                      self._omega, loc["radius"], loc["mass"], loc["material"],
                                      self.params, self.model.normal_id, self.model.tangential_id,
                                      self.model.rolling_id, self.dt, self.pair_hist,
                                      self.pair_force, self.pair_torque, self.pair_roll,
                                      self.pair_touch, self.pair_scratch, self.n_owned)
        t1 = time.perf_counter()
        wall_contacts, wratio = wall_forces(
            self.n_owned, self.wall_start, self.wall_index, loc["position"], loc["velocity"],
            self._omega, loc["radius"], loc["mass"], loc["material"], self.params,
            self.model.normal_id, self.model.tangential_id, self.model.rolling_id, self.dt,
            self.wall_geometry, self.wall_hist_flat, self.wall_force)
        t2 = time.perf_counter()
        accumulate_forces(
            self.n_owned, self.adj_start, self.adj_pair, self.adj_mid, self.pair_force,
            self.pair_torque, self.pair_roll, loc["radius"], loc["mass"],
            self.model.tangential_id, self.model.rolling_id, self.wall_start, self.wall_force,
            self.gravity, self.owned_only["force"], self._torque)
        self.timers["pairs"] += t1 - t0
        self.timers["walls"] += t2 - t1
        self.timers["accumulate"] += time.perf_counter() - t2
        self.last_contacts = contacts
        self.last_wall_contacts = wall_contacts
        self.last_overlap_ratio = max(ratio, wratio)
        if wratio > 1.0 and self._pending_tunnel is None:
            # wall overlap above the radius: only a centre behind a plane (rectangle distances
            # are >= 0); the search runs only then
            n = self.n_owned
            self._pending_tunnel = self._tunnel_report(
                {"position": loc["position"][:n], "velocity": loc["velocity"][:n],
                 "radius": loc["radius"][:n], "gid": loc["gid"][:n]}, np.arange(n))

    def advance(self) -> None:
        """One velocity-Verlet step."""
        t0 = time.perf_counter()
        loc = self.local
        worst = kick_drift(self.n_owned, self.dt, loc["position"], loc["velocity"],
                           self.owned_only["force"], loc["mass"], self._omega, self._torque,
                           self._inertia, self.rotation, self.pos_at_build)
        t1 = time.perf_counter()
        self.timers["integrate"] += t1 - t0
        flags = self._flags_out
        send = self._flags_in
        send[0] = worst
        send[1] = self.last_overlap_ratio
        send[2] = 0.0 if math.isfinite(worst) else 1.0
        send[3] = 0.0 if self._pending_tunnel is None else 1.0
        self.comm.allreduce_into(send, flags, "max")
        if not math.isfinite(flags[0]) or flags[2] > 0:
            raise InstabilityError(f"step {self.step}, t = {self.time:.6g} s: non-finite particle "
                                   f"positions; {self._dt_advice()}")
        if flags[3] > 0:
            self._raise_tunnel()
        self._check_overlap(flags[1])
        # insertion is scheduled by time alone, so every rank takes the same decision
        insert_due = self.inserter is not None and self.inserter.due(self.step + 1, self.time + self.dt)
        rebuild = flags[0] > (0.5 * self.skin) ** 2 or insert_due
        if (rebuild or self._cross_every_step) and self._rectangles:
            self._check_rectangle_crossing()
        if rebuild:
            self._rebuild()
            self.timers["rebuild"] += time.perf_counter() - t1
        else:
            self.decomp.refresh_ghosts(self._owned_views, self.model.ghost_refresh_fields,
                                       self._ghost_views)
            self.timers["ghosts"] += time.perf_counter() - t1
        loc = self.local  # a rebuild installs new arrays
        self._compute_forces()
        t2 = time.perf_counter()
        kick(self.n_owned, self.dt, loc["velocity"], self.owned_only["force"], loc["mass"],
             self._omega, self._torque, self._inertia, self.rotation)
        self.timers["integrate"] += time.perf_counter() - t2
        self.step += 1
        self.time = self.step * self.dt

    def _safe_dt(self) -> float:
        return 0.2 * min(self.timestep.limits.values())

    # ------------------------------------------------------------------ diagnostics, frames
    def diagnostics(self) -> dict:
        """Global diagnostics row (collective: every rank must call it).

        Also records the energy balance that ``check_energy`` tests."""
        t0 = time.perf_counter()
        loc = self.local
        n = self.n_owned
        kmax, krow, ktot = kinetic_energy_stats(n, loc["velocity"], loc["mass"],
                                                self._omega, self._inertia, self.rotation)
        kid = int(loc["gid"][krow]) if krow >= 0 else -1
        potential, total_mass = gravity_potential(n, loc["position"], loc["mass"], self.gravity)
        # the releasable energy is only needed for the monitor's reference (check_energy)
        releasable = (ktot + potential - self._lowest_potential(loc["radius"][:n], loc["mass"][:n])
                      if self._energy_reference is None else 0.0)
        sums = self.comm.allreduce_array(
            np.array([float(n), float(self.last_contacts), float(self.last_wall_contacts),
                      ktot, float(self.removed), potential, releasable, self.removed_energy]),
            "sum")
        best, best_id = self.comm.maxloc(float(kmax), kid)
        ratio = self.comm.allreduce(float(self.last_overlap_ratio), "max")
        counts = self.comm.allgather(n)
        mean = sum(counts) / len(counts)
        imbalance = max(counts) / mean if mean > 0 else 1.0
        self.timers["diagnostics"] += time.perf_counter() - t0
        row = {
            "step": self.step, "time": self.time, "particles": int(sums[0]),
            "contacts": int(sums[1]), "wall_contacts": int(sums[2]),
            "max_kinetic_energy": max(best, 0.0), "max_kinetic_energy_id": int(best_id),
            "total_kinetic_energy": float(sums[3]), "max_overlap_ratio": ratio,
            "removed": int(sums[4]), "imbalance": imbalance,
        }
        expected = self.n_total_initial - int(sums[4])
        if int(sums[0]) != expected:
            self._report_lost_particles(expected, int(sums[0]))
        energy = float(sums[3] + sums[5] + sums[7])
        self._last_energy = (energy, float(sums[6]), best, best_id)
        return row

    def lowest_level(self, radius: float) -> float:
        """Lowest height [m] along -g a sphere centre of ``radius`` can reach in this scene
        (pdem.core.walls.lowest_centre_level; cached per radius)."""
        key = float(radius)
        level = self._level_cache.get(key)
        if level is None:
            level = lowest_centre_level(self.walls, self._up, self.domain_lo, self.domain_hi, key)
            self._level_cache[key] = level
        return level

    def _lowest_potential(self, radius: np.ndarray, mass: np.ndarray) -> float:
        """sum m |g| h_min(R) [J] over the given rows: the gravitational energy (same gauge as
        ``gravity_potential``, -m x . g) the particles keep at the lowest level each can reach."""
        if self._g_norm == 0.0 or len(radius) == 0:
            return 0.0
        values, inverse = np.unique(radius, return_inverse=True)
        levels = np.array([self.lowest_level(v) for v in values])
        return float(self._g_norm * (mass @ levels[inverse]))

    def _report_lost_particles(self, expected: int, found: int) -> None:
        """Collective: find which ids are missing or duplicated across ranks and raise."""
        pieces = self.comm.allgather(self.local["gid"][:self.n_owned].copy())
        removed = set(i for part in self.comm.allgather(list(self.removed_ids)) for i in part)
        owner = {}
        duplicated = []
        for rank, ids in enumerate(pieces):
            for i in ids.tolist():
                if i in owner:
                    duplicated.append((i, owner[i], rank))
                owner[i] = rank
        missing = [i for i in range(self.n_total_initial) if i not in owner and i not in removed]
        parts = []
        if missing:
            parts.append("missing ids " + ", ".join(str(i) for i in missing[:10]))
        if duplicated:
            parts.append("ids owned twice " + ", ".join(f"{i} (ranks {a} and {b})"
                                                      for i, a, b in duplicated[:10]))
        raise RuntimeError(f"step {self.step}: particle count {found} != {expected} expected "
                           f"(initial minus removed): {'; '.join(parts) or 'unknown'}; this is a "
                           "bug in the decomposition, please report it")

    def check_energy(self) -> None:
        """Energy monitor on the last diagnostics row (collective values, so every rank agrees).

        Quantities (J), summed over all particles: E = kinetic (translation + rotation) +
        gravitational (-m x . g) energy of the particles present, plus what removed particles
        carried out, minus what inserted particles brought in (``removed_energy``). The
        releasable energy of a particle is its kinetic energy plus m |g| (h - h_min), h its
        height along -g and h_min the lowest level its centre can reach (``lowest_level``: the
        domain bottom or the floor planes plus its radius), i.e. what it could still turn into
        motion. The reference, taken at the first row, is (E_0, B_0): B_0 the releasable energy
        then; every inserted particle adds its releasable energy at insertion to B
        (``book_inserted_energy``), so B is the releasable energy initially present plus all
        supplied since.

        Argument (work-energy theorem, e.g. Goldstein, Poole & Safko 2002, Classical Mechanics,
        3rd ed., sec. 1.2): gravity is conservative and the contact laws are an elastic part plus
        a dashpot and a Coulomb slider that only do negative work (Cundall & Strack 1979,
        Geotechnique 29:47-65), so E + U_el never rises, U_el >= 0 the elastic energy stored in
        the contacts. At the reference no contact is loaded (initial and inserted particles
        touch nothing; a restart carries the reference over), so E(t) <= E_0 at all times: the
        test is cumulative, E(t) - E_0 > ``stability.energy_growth`` x B -> InstabilityError.
        A windowed test (E between two rows) would need U_el at the window's start, which a
        contact in mid-impact legitimately returns as kinetic energy, so it cannot be made
        free of false alarms without summing the contact springs. The tolerance covers
        round-off, the static overlaps that put resting centres slightly below h_min and the
        incremental tangential spring, whose energy is not exactly conserved when its stiffness
        changes with the overlap. Because B counts only what can still be released (not
        m |g| times the domain height), a few per cent created per impact in a scene whose
        energy is mostly kinetic or stored above the floor stops the run; creation hidden by
        larger dissipation elsewhere (a pile absorbing more than the step creates) is not seen
        (that is the start-up impact check's job, pdem.engine.startcheck)."""
        if self._last_energy is None:
            return
        energy, releasable, best, best_id = self._last_energy
        if not math.isfinite(energy) or not math.isfinite(best):
            raise InstabilityError(f"step {self.step}, t = {self.time:.6g} s: non-finite kinetic "
                                   f"energy (particle {best_id}); {self._dt_advice()}")
        if self._energy_reference is None:
            self._energy_reference = (energy, releasable)
            return
        e0, scale = self._energy_reference
        if scale <= 0:
            return
        growth = self.scene.stability.energy_growth
        ratio = (energy - e0) / scale
        self.energy_growth_max = max(self.energy_growth_max, ratio)
        if ratio > growth:
            raise InstabilityError(
                f"step {self.step}, t = {self.time:.6g} s: kinetic + gravitational energy rose by "
                f"{energy - e0:.3g} J above its start, {ratio:.1%} of the {scale:.3g} J the "
                f"particles could release (present at the start or supplied since; limit "
                f"stability.energy_growth = {growth}); contacts cannot create energy, so the "
                f"integration is unstable (particle {best_id} has the most kinetic energy, "
                f"{best:.3g} J); {self._dt_advice()}")

    def book_inserted_energy(self, energy_here: float, releasable: float) -> None:
        """Keep the energy monitor's balance when particles are inserted (pdem.engine.insertion).

        energy_here [J]: kinetic + gravitational energy (-m x . g) of the new particles this
        rank owns; it is booked like negative removal. releasable [J]: the releasable energy
        (check_energy) of all new particles, the same on every rank; it raises the monitor's
        budget B, as energy supplied to the scene."""
        self.removed_energy -= energy_here
        if self._energy_reference is not None:
            e0, scale = self._energy_reference
            self._energy_reference = (e0, scale + releasable)

    def check_stability(self) -> None:
        """Collective check of the last force evaluation (used after the final step)."""
        tunnel = 0.0 if self._pending_tunnel is None else 1.0
        worst = self.comm.allreduce_array(np.array([float(self.last_overlap_ratio), tunnel]),
                                          "max")
        if worst[1] > 0:
            self._raise_tunnel()
        self._check_overlap(float(worst[0]))

    def _tunnel_report(self, arrays: dict, rows: np.ndarray, removed: bool = False):
        """The row among ``rows`` whose centre lies deepest behind a plane wall, as a dict
        (id, wall, depth [m], position, velocity, radius, removed), or None if none is behind.

        ``arrays``: position, velocity, radius, gid of the rows (owned rows or those being
        removed). Only planes: a rectangle is two-sided (pdem.core.walls), its distance is >= 0."""
        best = None
        if len(rows) == 0:
            return None
        pos = arrays["position"][rows]
        rad = arrays["radius"][rows]
        walls = self.walls
        for w in range(walls.count):
            if walls.kind[w] != WALL_PLANE:
                continue
            d = (pos - walls.point[w]) @ walls.normal[w]
            k = int(np.argmax(-d / rad))
            if d[k] < 0.0 and (best is None or -d[k] / rad[k] > best["ratio"]):
                i = int(rows[k])
                best = {"ratio": float(-d[k] / rad[k]), "id": int(arrays["gid"][i]), "wall": w,
                        "depth": float(-d[k]), "position": arrays["position"][i].copy(),
                        "velocity": arrays["velocity"][i].copy(), "radius": float(rad[k]),
                        "removed": removed}
        return best

    def _check_rectangle_crossing(self) -> None:
        """Local: record (for the next reduction) an owned particle whose last step crossed a
        rectangle wall (pdem.core.walls.rectangle_crossing)."""
        if self._pending_tunnel is not None:
            return
        loc = self.local
        i, w = rectangle_crossing(loc["position"], loc["velocity"], self.n_owned, self.dt,
                                  self.wall_geometry)
        if i >= 0:
            self._pending_tunnel = {
                "ratio": math.inf, "id": int(loc["gid"][i]), "wall": int(w), "depth": 0.0,
                "position": loc["position"][i].copy(), "velocity": loc["velocity"][i].copy(),
                "radius": float(loc["radius"][i]), "removed": False}

    def _raise_tunnel(self) -> None:
        """Collective: name the particle deepest behind a plane wall and raise.

        Called when the per-step reduction saw a report on some rank: a wall overlap above the
        radius in the last force evaluation (a centre behind a one-sided plane) or a particle
        removed from behind a plane."""
        reports = [r for r in self.comm.allgather(self._pending_tunnel) if r is not None]
        t = max(reports, key=lambda r: (r["ratio"], -r["id"]))
        speed = float(np.linalg.norm(t["velocity"]))
        per_step = speed * self.dt
        r = t["radius"]
        wall = describe_wall(self.scene.walls[t["wall"]], t["wall"])
        if self.walls.kind[t["wall"]] == WALL_PLANE:
            where = (f"its centre is {t['depth']:.3g} m ({t['ratio']:.2f} radii) behind the plane"
                     + ("; it then left the domain and was removed" if t["removed"] else ""))
        else:
            where = "in one step its centre crossed the plate from one face to the other"
        if per_step > 0.2 * r:
            cause = (f"it moves {per_step:.3g} m = {per_step / r:.2f} radii per step at "
                     f"{speed:.3g} m/s, too far for the wall's contact force to stop it within "
                     "the few steps a contact lasts: the step is too coarse for this velocity "
                     "(lower dt, or check where the velocity comes from: initial or inlet "
                     "velocities, or an instability upstream)")
        else:
            cause = (f"it moves only {per_step:.3g} m = {per_step / r:.2f} radii per step "
                     f"({speed:.3g} m/s), so the wall's contact did not hold it: the step is "
                     "too coarse for the contact stiffness or the particle was driven into the "
                     "wall by an instability")
        raise InstabilityError(
            f"step {self.step}, t = {self.time:.6g} s: particle {t['id']} (centre "
            f"{_fmt_vec(t['position'])}, radius {r:.3g} m) has gone through {wall}: {where}; "
            f"{cause}; {self._dt_advice()}")

    def _check_overlap(self, ratio: float) -> None:
        limit = self.scene.stability.max_overlap_ratio
        if ratio > limit:
            raise InstabilityError(
                f"step {self.step}, t = {self.time:.6g} s: overlap reached {ratio:.3g} of the "
                f"smaller radius (limit stability.max_overlap_ratio = {limit}); {self._dt_advice()}")

    def _dt_advice(self) -> str:
        ts = self.timestep
        return (f"dt = {self.dt:.3g} s is {self.dt / ts.rayleigh:.2f} t_Rayleigh and "
                f"{self.dt / ts.hertz:.2f} t_Hertz; the limits suggest dt <= {self._safe_dt():.3g} s "
                "(0.2 x the smallest)")

    def gather_frame(self, dynamics: bool = False) -> dict | None:
        """Every particle once (no ghosts), sorted by id, on rank 0 (None elsewhere).

        ``dynamics``: also the force ``f`` and ``torque`` of the last step (for checkpoints)."""
        n = self.n_owned
        loc = self.local
        part = {
            "position": loc["position"][:n], "id": loc["gid"][:n],
            "type": loc["material"][:n].astype(np.int32), "radius": loc["radius"][:n],
            "mass": loc["mass"][:n], "v": loc["velocity"][:n],
            "omega": loc["angular_velocity"][:n] if self.rotation else np.zeros((n, 3)),
        }
        if dynamics:
            part["position_at_build"] = self.pos_at_build
            part["f"] = self.owned_only["force"]
            part["torque"] = self.owned_only["torque"] if self.rotation else np.zeros((n, 3))
        if self.comm.size == 1:
            order = np.argsort(part["id"], kind="stable")
            return {k: np.ascontiguousarray(v[order]) for k, v in part.items()}
        pieces = self.comm.gather(part, root=0)
        if pieces is None:
            return None
        merged = {k: np.concatenate([p[k] for p in pieces]) for k in part}
        order = np.argsort(merged["id"], kind="stable")
        return {k: np.ascontiguousarray(v[order]) for k, v in merged.items()}

    def global_state(self) -> dict | None:
        """Full per-particle state by id on rank 0 (for tests and checkpoints): the frame fields
        plus the contact springs as (id_lo, id_hi, spring) rows sorted by key."""
        frame = self.gather_frame(dynamics=True)
        pairs = None
        if self.with_history:
            n = self.n_owned
            gid = self.local["gid"]
            nz = np.any(self.pair_hist != 0.0, axis=1) & (self.pair_lo < n)
            keys = np.stack([gid[self.pair_lo[nz]], gid[self.pair_hi[nz]]], axis=1)
            springs = self.pair_hist[nz]
            wall = self.owned_only["wall_spring"]
            wall_rows = np.repeat(gid[:n], self.walls.count) if self.walls.count else np.zeros(0, np.int64)
            H = self.model.history_width
            piece = (keys, springs, wall_rows, wall.reshape(-1, H))
            pieces = self.comm.gather(piece, root=0) if self.comm.size > 1 else [piece]
            if pieces is not None:
                keys = np.concatenate([p[0] for p in pieces]) if pieces else np.zeros((0, 2), np.int64)
                springs = np.concatenate([p[1] for p in pieces])
                order = np.lexsort((keys[:, 1], keys[:, 0])) if len(keys) else np.zeros(0, int)
                wr = np.concatenate([p[2] for p in pieces])
                wv = np.concatenate([p[3] for p in pieces])
                nw = max(self.walls.count, 1)
                worder = np.argsort(wr, kind="stable")
                pairs = {"pair_ids": keys[order], "pair_springs": springs[order],
                         "wall_springs": wv[worder].reshape(-1, nw, H) if self.walls.count else wv}
        if frame is None:
            return None
        if pairs:
            frame.update(pairs)
        return frame


def _fmt_vec(v) -> str:
    return "[" + ", ".join(f"{float(c):.6g}" for c in v) + "]"


def format_progress(row: dict, steps_per_second: float, eta: float) -> str:
    """One progress line: step, time, particles, max KE, total KE, contacts, overlap, speed, ETA."""
    return (f"step {row['step']:>8d}  t = {row['time']:.4f} s  particles {row['particles']:>7d}  "
            f"max KE {row['max_kinetic_energy']:.3e} J  total KE {row['total_kinetic_energy']:.3e} J  "
            f"contacts {row['contacts'] + row['wall_contacts']:>7d}  overlap {row['max_overlap_ratio']:.2e}  "
            f"imbalance {row['imbalance']:.2f}  {steps_per_second:,.0f} steps/s  ETA {eta:,.0f} s")


def run_simulation(sim: Simulation, n_steps: int, out_dir: Path | None, *, log=print,
                   write_frames: bool = True, restarted: bool = False,
                   checkpoints: bool = True, handle_signals: bool = True) -> RunSummary:
    """Advance ``sim`` by ``n_steps`` steps, writing diagnostics.csv, particle frames,
    walls.vtu and checkpoint.h5 to ``out_dir`` (rank 0 writes; every rank must call this).

    Frames (formats ``output.formats``: XDMF 3 + HDF5 and/or VTU + PVD, gathered to rank 0,
    no ghosts, sorted by id) at the first step, every ``output.interval`` and at the end; a
    diagnostics row every ``output.diagnostics_every`` steps and at the end; a checkpoint every
    ``output.checkpoint_interval`` (if set) and at the end (``checkpoints=False``: none).

    ``restarted``: ``sim`` continues a checkpoint; the diagnostics log and the frame files in
    ``out_dir`` are kept up to (not including) the checkpoint's step and appended to, and the
    first row/frame is only written where an uninterrupted run would have written one, so the
    output equals that of an uninterrupted run.

    ``handle_signals``: while running, SIGINT/SIGTERM (main thread only) set a flag that is
    checked, collectively, at every diagnostics step; the run then writes a last row, frame and
    checkpoint and stops early. The summary (a :class:`RunOutcome`) tells which signal."""
    from pdem.io import DiagnosticsLog, VtuParticleWriter, XdmfParticleWriter, write_walls_vtu

    scene = sim.scene
    root = sim.rank == 0
    comm = sim.comm
    out_dir = Path(out_dir) if out_dir is not None else None
    frame_every = max(1, int(round(scene.output.interval / sim.dt)))
    diag_every = scene.output.diagnostics_every
    ckpt_interval = scene.output.checkpoint_interval
    ckpt_every = (max(1, int(round(ckpt_interval / sim.dt))) if ckpt_interval is not None
                  else None)
    extra = tuple(scene.output.extra_fields)
    do_frames = write_frames and out_dir is not None
    start_step = sim.step
    end_step = start_step + n_steps
    writers = []
    log_csv = None
    if root and out_dir is not None:
        out_dir.mkdir(parents=True, exist_ok=True)
        log_csv = DiagnosticsLog(out_dir / "diagnostics.csv", DIAGNOSTIC_COLUMNS,
                                 append=restarted, restart_step=start_step - 1 if restarted else None)
        if do_frames:
            cut = sim.time if restarted else None
            for fmt in scene.output.formats:
                cls = XdmfParticleWriter if fmt == "xdmf" else VtuParticleWriter
                writers.append(_open_frame_writer(cls, out_dir, cut, log))
            walls = sim.walls.as_dicts()
            if walls:
                write_walls_vtu(out_dir / "walls.vtu", walls, scene.domain.lo, scene.domain.hi)
    ckpt_path = out_dir / "checkpoint.h5" if (out_dir is not None and checkpoints) else None
    ckpt_text = source_text(scene) if ckpt_path is not None and root else ""
    t_start = time.perf_counter()
    last_print = t_start
    last_row = None
    last_ckpt_step = None

    def diagnostics_row():
        row = sim.diagnostics()
        row["wall_seconds"] = time.perf_counter() - t_start
        if log_csv is not None:
            log_csv.write_row(row)
        sim.check_energy()  # after the row is on disk, so the evidence survives the stop
        return row

    def frame():
        t0 = time.perf_counter()
        data = frame_fields(sim, extra)
        if data is not None:
            for w in writers:
                w.write_frame(sim.step, sim.time, data)
        sim.timers["output"] += time.perf_counter() - t0

    def checkpoint():
        nonlocal last_ckpt_step
        if ckpt_path is None or last_ckpt_step == sim.step:
            return
        t0 = time.perf_counter()
        write_checkpoint_collective(sim, ckpt_path, ckpt_text)
        sim.timers["output"] += time.perf_counter() - t0
        last_ckpt_step = sim.step

    stop = _StopFlag(handle_signals)
    interrupted = None
    with stop:
        if not restarted or start_step % diag_every == 0:
            last_row = diagnostics_row()
        if do_frames and (not restarted or start_step % frame_every == 0):
            frame()
        while sim.step < end_step:
            sim.advance()
            at_end = sim.step == end_step
            diag_step = sim.step % diag_every == 0 or at_end
            if diag_step:
                last_row = diagnostics_row()
                if handle_signals:
                    signum = stop.signum if comm.size == 1 else comm.allreduce(stop.signum, "max")
                    if signum and not at_end:
                        interrupted = int(signum)
                        at_end = True
                now = time.perf_counter()
                if root and (now - last_print >= scene.output.progress_every or at_end):
                    done = sim.step - start_step
                    rate = done / (now - t_start)
                    log(format_progress(last_row, rate, (end_step - sim.step) / rate if rate else 0.0))
                    last_print = now
            if do_frames and (sim.step % frame_every == 0 or at_end):
                frame()
            if ckpt_every is not None and sim.step % ckpt_every == 0 and not at_end:
                checkpoint()
            if interrupted:
                break
        if last_row is None:  # a restart with 0 steps off the diagnostics grid: no row to log
            last_row = sim.diagnostics()
        sim.check_stability()
        checkpoint()
    if root and math.isfinite(sim.energy_growth_max):
        log(f"  energy monitor: largest rise of kinetic + gravitational energy above its start "
            f"{sim.energy_growth_max:+.3g} of the releasable energy (stops above "
            f"{scene.stability.energy_growth:g})")
    wall = time.perf_counter() - t_start
    counts = comm.allgather(sim.n_owned)
    removed_ids = comm.gather(list(sim.removed_ids), root=0) if comm.size > 1 else [sim.removed_ids]
    all_removed = sorted(i for part in (removed_ids or []) for i in part)
    return RunOutcome(steps=sim.step - start_step, time=sim.time, wall_seconds=wall,
                      particles=int(sum(counts)), removed=int(last_row["removed"]),
                      removed_ids=all_removed, rank_counts=counts, last_diagnostics=last_row,
                      timers=dict(sim.timers), interrupted=interrupted,
                      checkpoint=ckpt_path if last_ckpt_step is not None else None)


@dataclass
class RunOutcome(RunSummary):
    """:class:`RunSummary` plus how the run ended: ``interrupted`` is the signal number
    (``signal.SIGINT``/``SIGTERM``) that stopped it early, or None; ``checkpoint`` the
    checkpoint file written last (None if none)."""
    interrupted: int | None = None
    checkpoint: Path | None = None


def _open_frame_writer(cls, out_dir: Path, cut: float | None, log):
    """A frame writer; on a restart whose frame files were damaged (a run killed while writing
    a frame), those are moved aside (``NAME.damaged``) with a warning and a new series starts."""
    import os
    try:
        return cls(out_dir, append_after_time=cut)
    except Exception as exc:  # noqa: BLE001 - h5py/XML errors of a damaged file
        if cut is None:
            raise
        index = getattr(cls, "__name__", "")
        damaged = [out_dir / "particles.h5"] if index == "XdmfParticleWriter" else \
            [out_dir / "particles.pvd"]
        for p in damaged:
            if p.exists():
                os.replace(p, p.with_name(p.name + ".damaged"))
        log(f"  warning: could not append to the frames in {out_dir} ({type(exc).__name__}: "
            f"{exc}); moved {', '.join(p.name for p in damaged)} aside (*.damaged) and started "
            "a new frame series")
        return cls(out_dir, append_after_time=cut)


class _StopFlag:
    """SIGINT/SIGTERM handlers that only record the signal (restored on exit).

    A second signal of the same kind while the first is pending raises KeyboardInterrupt
    (SIGINT) or SystemExit(143) (SIGTERM), for a user who does not want to wait for the
    checkpoint. Outside the main thread no handler can be installed; then nothing is done."""

    def __init__(self, enabled: bool = True):
        self.enabled = enabled
        self.signum = 0
        self._old = {}

    def _handler(self, signum, frame):
        import signal
        if self.signum == signum:
            if signum == signal.SIGINT:
                raise KeyboardInterrupt
            raise SystemExit(128 + signum)
        self.signum = max(self.signum, int(signum))

    def __enter__(self):
        import signal
        import threading
        if self.enabled and threading.current_thread() is threading.main_thread():
            for s in (signal.SIGINT, signal.SIGTERM):
                self._old[s] = signal.signal(s, self._handler)
        return self

    def __exit__(self, *exc):
        import signal
        for s, h in self._old.items():
            signal.signal(s, h)
        self._old.clear()
        return False


def frame_fields(sim: Simulation, extra: tuple = ()) -> dict | None:
    """One particle frame on rank 0 (None elsewhere; collective): position, id, type, radius,
    mass, v, omega, plus ``f`` [N] and/or ``rank`` (int32, the owning rank) if in ``extra``."""
    data = sim.gather_frame(dynamics="f" in extra)
    if data is not None:
        data.pop("torque", None)
        data.pop("position_at_build", None)  # restart bookkeeping, not a frame field
    if "rank" in extra:
        gid = sim.local["gid"][:sim.n_owned]
        pieces = sim.comm.gather(gid.copy(), root=0) if sim.comm.size > 1 else [gid]
        if data is not None:
            ids = np.concatenate(pieces)
            owner = np.concatenate([np.full(len(p), r, np.int32) for r, p in enumerate(pieces)])
            order = np.argsort(ids, kind="stable")
            data["rank"] = np.ascontiguousarray(owner[order])
    return data


def checkpoint_state(sim: Simulation) -> dict | None:
    """``global_state()`` merged with ``restart_metadata()`` on rank 0 (None elsewhere;
    collective): exactly what ``Simulation(restart=...)`` takes."""
    state = sim.global_state()
    meta = sim.restart_metadata()
    if state is None:
        return None
    inserter = getattr(sim, "inserter", None)
    extra = {"insertion_state": inserter.state_json()} if inserter is not None else {}
    return {**state, **meta, **extra}


def write_checkpoint_collective(sim: Simulation, path: Path, scene_text: str | None = None) -> Path:
    """Gather the state to rank 0 and write ``path`` atomically there (collective)."""
    from pdem import __version__
    from pdem.io.checkpoint import resolved_scene, write_checkpoint
    state = checkpoint_state(sim)
    ok, err = True, ""
    if state is not None:
        try:
            write_checkpoint(path, state, scene_toml=scene_text if scene_text is not None
                             else source_text(sim.scene),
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


def restore_insertion(sim: Simulation, state: dict) -> None:
    """Give ``sim``'s inserter the progress and random-generator state of a checkpoint (every
    rank; the state is the same everywhere). Raises :class:`pdem.io.CheckpointError` when the
    scene has inlets but the checkpoint holds no insertion state."""
    from pdem.io.checkpoint import CheckpointError
    inserter = getattr(sim, "inserter", None)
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
    from pdem.io.checkpoint import (Checkpoint, CheckpointError, physics_digest, read_checkpoint,
                                resolved_scene, scene_differences)
    result = None
    if comm.rank == 0:
        try:
            ck = read_checkpoint(path)
            mine = resolved_scene(scene)
            if ck.physics_sha256 != physics_digest(mine):
                diffs = "; ".join(scene_differences(ck.scene_resolved, mine))
                raise CheckpointError(
                    f"{path}: checkpoint belongs to another scene: it was written for scene "
                    f"{ck.scene_name!r} ({ck.scene_source}, physics hash "
                    f"{ck.physics_sha256[:12]}), but the scene given is {scene.name!r} "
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
