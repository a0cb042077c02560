"""Simulation: owns the order of one time step and the state of the particles on this rank.

One step (velocity Verlet, pdem.core.integrate):
1. half kick + drift of the owned rows (also yields the largest displacement since the last build);
2. one small reduction: rebuild needed? (max displacement > skin/2), worst overlap, NaN seen,
   a particle gone through a wall (its centre found behind a plane, or a step across a
   rectangle, tested on rebuild steps: ``Monitor.note_rectangle_crossing``);
3. on rebuild: store contact springs per particle, remove particles that left the domain,
   rebalance the bricks if needed, migrate, build ghosts, rebuild the pair list and restore springs;
   otherwise refresh only the ghost fields that change every step;
4. pair forces (each pair once, canonical orientation) and per-particle accumulation in partner
   id order, walls, gravity;
5. second half kick;
6. on trigger steps: diagnostics (one gather of partials), frames.

The steps between two such events that need no Python (no rebuild, insertion or failed check)
run in one compiled call (``advance_up_to``, pdem.engine.stepping), exchanges included.

The stability checks live in pdem.engine.monitor (``sim.monitor``), the state by id (frames,
checkpoints, restart installation) in pdem.engine.state, the run loop in pdem.engine.driver.
Bricks, ghosts and migration come from ``decomposition`` (a BrickDecomposition over the given
communicator, its grid from ``Model.decomposition_grid``; insertion asks its layout which rank
owns a new particle; the app builds the communicator). pdem never imports mpi4py.
"""
from __future__ import annotations

import copy
import math
import time

import numpy as np

from decomposition import BrickDecomposition, SelfComm

from pdem.core.contact import pair_forces
from pdem.core.forces import accumulate_forces, wall_forces
from pdem.engine.generate import build_particles, check_regions_in_front
from pdem.engine.loads import install_wall_loads
from pdem.engine.monitor import Monitor
from pdem.engine.periodic import image_shifts, wrap_into_box
from pdem.engine.state import (DIAGNOSTIC_COLUMNS, decomposition_layout, diagnostics_row,
                               gather_frame, global_state, remove_escaped, restart_arrays,
                               restart_metadata, restore_bookkeeping, restore_springs,
                               sorted_for_locality)
from pdem.engine.stepping import advance_up_to, fusable
from pdem.core.integrate import hold_fixed, kick, kick_drift
from pdem.core.neighbor import (build_adjacency, build_pair_list, count_history_per_particle,
                                restore_history, store_history)
from pdem.core.mesh_walls import mesh_wall_forces
from pdem.core.moving_walls import WallMotion, moving_wall_forces
from pdem.core.walls import build_wall_list
from pdem.model import Model

# neighbour-list rebuilds between re-sorts of the owned rows into cell order (locality only)
SORT_EVERY = 16


class Simulation:
    """A scene running on one rank of a communicator (``decomposition.SelfComm`` for serial)."""

    def __init__(self, scene, comm=None, *, dt=None, log=None, restart=None, force=False,
                 check_impacts=True, fused_steps=True):
        """``scene``: a :class:`pdem.model.Model`, or a :class:`pdem.scene.Scene` (resolved into
        one here). ``restart``: a state dict as returned by :meth:`global_state` (plus ``step``,
        ``time``, ``dt`` and the bookkeeping of :meth:`restart_metadata`) to continue from,
        bit for bit, on any number of ranks; forces are taken from it, not recomputed
        (they depend on half-step velocities that the state no longer holds).

        The time step is checked first (pdem.engine.startcheck: the max_dt_ratio ceiling and one
        impact of every contact pair at that step); a refused step raises
        ``pdem.engine.startcheck.TimeStepError`` (a SceneError) unless ``force`` (the library
        equivalent of ``pdem run --force``). The measured rows are in ``impact_rows``.
        ``check_impacts = False`` skips the measurement (pdem's own micro-impacts).
        ``fused_steps = False`` keeps every step in Python (``advance_up_to``), so that the
        timers split the time by kernel."""
        model = scene if isinstance(scene, Model) else Model.from_scene(scene)
        scene = model.scene
        self.model = model
        self.scene = scene
        self.comm = comm if comm is not None else SelfComm()
        self.rank = self.comm.rank
        self.log = log if log is not None else (lambda msg: None)
        self.contact = model.contact
        self.params = model.params
        self.mat_index = model.mat_index
        self.walls = model.walls
        self.wall_geometry = self.walls.geometry
        # moving walls (pdem.core.moving_walls) or None; their WallSet is this run's own copy
        self.wall_motion = WallMotion.of_scene(scene, self.walls)
        if self.wall_motion is not None:
            self.walls = copy.deepcopy(self.walls)
        self.gravity = model.gravity
        self.rotation = model.rotation
        self.with_history = model.with_history
        self.domain_lo = model.domain_lo
        self.domain_hi = model.domain_hi
        # walls with a name get force and torque columns in the diagnostics (pdem.engine.loads)
        install_wall_loads(self, DIAGNOSTIC_COLUMNS)
        self._periodic = model.is_periodic

        if restart is None:
            initial = build_particles(scene)
            # one past the largest id given so far: the ids 0 .. next_id - 1 exist or were
            # removed (the diagnostics audit), and pour insertion numbers on from it
            self.next_id = len(initial["radius"])
            initial["mass"] = (4.0 / 3.0 * math.pi * initial["radius"] ** 3
                               * model.densities[initial["material"]])
        else:
            initial = restart_arrays(restart)
            self.next_id = int(restart["n_total_initial"])   # the checkpoint's name for it
            if dt is None and restart.get("dt") is not None:  # None: a stage's own step
                dt = float(restart["dt"])
        self.timestep = model.time_step(initial, dt)
        self.dt = self.timestep.dt
        self.monitor = Monitor(scene, self.walls, self.timestep, self.comm, self.gravity,
                               self.domain_lo, self.domain_hi)
        self.impact_rows = []
        if check_impacts:
            from pdem.engine.startcheck import check_time_step
            self.impact_rows = check_time_step(model, self.timestep, simulation_class=type(self),
                                               force=force, log=self.log)
        self.skin, self.ghost_width = model.neighbour_widths(initial["radius"])
        if restart is not None and restart.get("skin") is not None:
            # the run's own skin and ghost width: the spheres that set them may have left the
            # domain since, and the skin decides the rebuild (and so the removal) schedule
            self.skin = float(restart["skin"])
            self.ghost_width = float(restart["ghost_width"])
        model.check_periodic(self.ghost_width)
        # A step crossing a rectangle (two-sided plate) without the overlap limit noticing moves
        # the centre >= 2 R (1 - max_overlap_ratio); a neighbour-list rebuild follows any step
        # whose displacement since the last build exceeds skin/2, so the crossing test runs on
        # rebuild steps, or on every step when the skin is wide enough to hide such a step.
        r_min = model.smallest_radius(initial["radius"])
        self._rectangles = model.has_rectangles
        self._cross_every_step = self._rectangles and (
            0.5 * self.skin >= 2.0 * r_min * (1.0 - scene.stability.max_overlap_ratio))
        # quiet steps in one compiled call (pdem.engine.stepping says which scenes and runs)
        self._fused = fused_steps and fusable(self)
        self._meshes = model.has_meshes
        self._wall_kernel = mesh_wall_forces if self._meshes else wall_forces
        # gates (the only walls that move beside a mesh, pdem.scene.parse_bodies) do no work:
        # the kernel of walls at rest (the moving one's with zero surface velocity, same bits)
        self._static_kernel = self.wall_motion is None or self.wall_motion.gates_only
        self._no_batch_until = -1
        self.particle_steps = 0   # owned particles summed over this rank's steps (after each)

        grid = model.decomposition_grid(self.comm.size, self.ghost_width)
        self.decomp = BrickDecomposition(
            self.comm, decomposition_layout(grid, self.domain_lo, self.domain_hi, restart,
                                            model.periodic),
            self.ghost_width)

        # a continuation takes up the state of the last neighbour-list build: ownership, ghosts
        # and lists from the positions of that build (then the current positions), so that the
        # rebuild criterion (displacement since that build) fires at the very same steps
        build_position = (np.asarray(restart["position_at_build"], float) if restart is not None
                          else initial["position"])
        owner = self.decomp.layout.owner(build_position)
        mine = np.nonzero(owner == self.rank)[0]
        owned = {k: np.ascontiguousarray(initial[k][mine]) for k in
                 ("position", "velocity", "radius", "mass", "material", "gid")}
        owned["material"] = owned["material"].astype(np.int32)
        # fixed particles ([[particles]] fixed = true): a per-row flag only when there are any
        self._has_fixed = "fixed" in initial
        if self._has_fixed:
            owned["fixed"] = np.ascontiguousarray(np.asarray(initial["fixed"], bool)[mine])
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
            H = self.contact.history_width
            owned["contact_partner"] = np.full((n, 1), -1, np.int64)
            owned["contact_spring"] = np.zeros((n, 1, H))
            owned["wall_spring"] = np.zeros((n, self.walls.count, H))
            if restart is not None:
                restore_springs(self, owned, restart, mine)
        self._owned_only = [k for k in owned if k not in self.contact.ghost_fields]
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
        # per-step reduction buffers: (max squared displacement, overlap ratio, NaN, tunnel)
        self._flags_in = np.zeros(4)
        self._flags_out = np.zeros(4)
        self.timers = {k: 0.0 for k in ("integrate", "rebuild", "ghosts", "pairs", "walls", "steps",
                                        "accumulate", "diagnostics", "output", "insertion")}
        # pour insertion (pdem.engine.insertion), None when the scene has no inlet; an inlet region
        # behind a plane wall is refused first (its particles would start behind it)
        check_regions_in_front(scene)
        from pdem.engine.insertion import Inserter
        self.inserter = Inserter(self) if scene.inlets else None
        self.removed_energy = 0.0
        # neighbours close in memory from the first step: a settled bed may not rebuild for
        # thousands of steps, each of which would otherwise pay for the scattered memory
        # access of rows in id (pour, spatially random) order
        owned = sorted_for_locality(owned, self.domain_lo, self.ghost_width)
        self._install(owned, initial=True, build_position=owned.pop("position_at_build", None))
        if restart is None:
            self._move_walls(0.0)
            self._compute_forces()
        else:
            restore_bookkeeping(self, restart)
            self._move_walls(self.time)

    def _install(self, owned: dict, initial: bool = False, build_position=None) -> None:
        """Make ``owned`` the owned rows, build ghosts, the pair list and restore springs.

        ``build_position`` (n_owned, 3) [m], on a restart: the positions of the last build of the
        run continued. Ghosts and lists are built from them, exactly as that build made them
        (lists valid until the displacement since then exceeds skin / 2), then the current
        positions are put in and sent to the ghosts."""
        fields = self.contact.ghost_fields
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
        # the fused steps' ghost refresh (image sources; tables on several ranks), when needed
        self._ghost_src = self._ghost_tables = None
        shift = image_shifts(self.decomp.ghost_images, n_owned, self.domain_hi - self.domain_lo)
        search = local["position"] if shift is None else local["position"] + shift
        pair_lo, pair_hi = build_pair_list(search, local["radius"], local["gid"],
                                           n_owned, self.skin)
        self.pair_lo, self.pair_hi = pair_lo, pair_hi
        # per pair, the period multiple between raw and touching image offsets (None: not periodic)
        self.pair_shift = (None if shift is None
                           else np.ascontiguousarray(shift[pair_lo] - shift[pair_hi]))
        self.adj_start, self.adj_pair, self.adj_mid = build_adjacency(pair_lo, pair_hi,
                                                                       local["gid"], n_owned)
        n_pairs = len(pair_lo)
        self.pair_force = np.zeros((n_pairs, 3))
        # 1 = "may hold non-zero force or spring": every pair starts so, the pair kernel keeps it
        self.pair_touch = np.ones(n_pairs, np.int8)
        self.pair_scratch = np.empty(n_pairs, np.uint32)
        H = self.contact.history_width
        self.pair_torque = np.zeros((n_pairs if self.contact.tangential != "none" else 0, 3))
        self.pair_roll = np.zeros((n_pairs if self.contact.rolling != "none" else 0, 3))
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
        build = build_wall_list if self.wall_motion is None else self.wall_motion.wall_list
        self.wall_start, self.wall_index = build(
            local["position"], local["radius"], n_owned, self.wall_geometry, self.skin,
            self.wall_hist_flat)
        if current is not None:
            local["position"][:n_owned] = current
            self.decomp.refresh_ghosts(self._owned_views, self.contact.ghost_refresh_fields,
                                       self._ghost_views)
        self.wall_force = np.zeros((len(self.wall_index), 6))
        self._fixed_rows = (np.flatnonzero(self.owned_only["fixed"]) if self._has_fixed
                            else np.zeros(0, np.int64))
        self._omega = local["angular_velocity"] if self.rotation else np.zeros((0, 3))
        self._torque = self.owned_only["torque"] if self.rotation else np.zeros((0, 3))
        self._inertia = self.owned_only["inertia"] if self.rotation else np.zeros(0)

    def _free_lists(self) -> None:
        empty3 = np.zeros((0, 3))
        self.pair_lo = self.pair_hi = np.zeros(0, np.uint32)
        self.pair_shift = None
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
        owned = {f: self.local[f][:n].copy() for f in self.contact.ghost_fields}
        owned.update(self.owned_only)
        if self.with_history:
            need = count_history_per_particle(self.pair_lo, self.pair_hi, self.pair_hist, n)
            K = int(self.comm.allreduce(int(max(need, 1)), "max"))
            partner = np.full((n, K), -1, np.int64)
            spring = np.zeros((n, K, self.contact.history_width))
            store_history(self.pair_lo, self.pair_hi, self.pair_hist, self.local["gid"], n,
                          partner, spring)
            owned["contact_partner"] = partner
            owned["contact_spring"] = spring
        return owned

    def _rebuild(self) -> None:
        owned = self._collect_owned()
        # the springs now live in the per-particle tables: free the pair and wall-list arrays
        # (close to half the memory per particle) before the copies that migration, sorting
        # and the new lists make, rather than holding both generations at once
        self._free_lists()
        if self._periodic:
            # the energy a wrap changes is booked like removal (pdem.engine.periodic)
            self.removed_energy += wrap_into_box(owned, self.domain_lo, self.domain_hi,
                                                 self.model.periodic, self.gravity)
        # particles that left the open domain box (along an axis that does not wrap) are removed
        owned = remove_escaped(self, owned)
        inserted = False
        if self.inserter is not None and self.inserter.due(self.step + 1, self.time + self.dt):
            # new rows for the particles this rank owns; ids continue after every id used so far
            t0 = time.perf_counter()
            owned = self.inserter.insert(owned, self)
            self.timers["insertion"] += time.perf_counter() - t0
            inserted = True
        weights = None
        self.decomp.rebalance(owned["position"], weights,
                              self.scene.decomposition.imbalance_threshold)
        owned = self.decomp.migrate(owned, "position", "gid")
        # rows drift out of cell order only by what moves in skin/2 per rebuild: re-sort when a
        # batch arrives (appended rows) and every SORT_EVERY rebuilds, not at each rebuild
        if inserted or self.rebuilds % SORT_EVERY == 0:
            owned = sorted_for_locality(owned, self.domain_lo, self.ghost_width)
        self._install(owned)
        self.rebuilds += 1

    # ------------------------------------------------------------------ physics
    def _compute_forces(self) -> None:
        t0 = time.perf_counter()
        loc = self.local
        contacts, ratio = pair_forces(self.pair_lo, self.pair_hi, loc["position"], loc["velocity"],
                                      self._omega, loc["radius"], loc["mass"], loc["material"],
                                      self.params, self.contact.normal_id, self.contact.tangential_id,
                                      self.contact.rolling_id, self.dt, self.pair_hist,
                                      self.pair_force, self.pair_torque, self.pair_roll,
                                      self.pair_touch, self.pair_scratch, self.n_owned,
                                      self.pair_shift)
        t1 = time.perf_counter()
        args = (self.n_owned, self.wall_start, self.wall_index, loc["position"], loc["velocity"],
                self._omega, loc["radius"], loc["mass"], loc["material"], self.params,
                self.contact.normal_id, self.contact.tangential_id, self.contact.rolling_id,
                self.dt, self.wall_geometry, self.wall_hist_flat, self.wall_force)
        if self._static_kernel:
            wall_contacts, wratio = self._wall_kernel(*args)
        else:   # the walls' work over the step is booked like inserted energy (Monitor)
            wall_contacts, wratio, power = moving_wall_forces(*args, self.wall_motion.table)
            self.removed_energy -= power * self.dt
        t2 = time.perf_counter()
        accumulate_forces(
            self.n_owned, self.adj_start, self.adj_pair, self.adj_mid, self.pair_force,
            self.pair_torque, self.pair_roll, loc["radius"], loc["mass"],
            self.contact.tangential_id, self.contact.rolling_id, self.wall_start, self.wall_force,
            self.gravity, self.owned_only["force"], self._torque)
        hold_fixed(self._fixed_rows, self.owned_only["force"], self._torque, self.rotation)
        self.timers["pairs"] += t1 - t0
        self.timers["walls"] += t2 - t1
        self.timers["accumulate"] += time.perf_counter() - t2
        self.last_contacts = contacts
        self.last_wall_contacts = wall_contacts
        self.last_overlap_ratio = max(ratio, wratio)
        self._note_wall_tunnel(wratio)

    def _note_wall_tunnel(self, wratio: float) -> None:
        if wratio > 1.0 and self.monitor.pending_tunnel is None:
            # wall overlap above the radius: only a centre behind a plane (rectangle distances
            # are >= 0); the search runs only then
            n = self.n_owned
            loc = self.local
            self.monitor.note_tunnel(
                {"position": loc["position"][:n], "velocity": loc["velocity"][:n],
                 "radius": loc["radius"][:n], "gid": loc["gid"][:n]}, np.arange(n))

    def _move_walls(self, t: float) -> None:
        """Moving walls to time t [s] (pdem.core.moving_walls.WallMotion.update)."""
        if self.wall_motion is not None:
            self.wall_motion.update(self.wall_geometry, self.walls, t, self.dt)

    def advance(self) -> None:
        """One velocity-Verlet step."""
        t0 = time.perf_counter()
        loc = self.local
        worst = kick_drift(self.n_owned, self.dt, loc["position"], loc["velocity"],
                           self.owned_only["force"], loc["mass"], self._omega, self._torque,
                           self._inertia, self.rotation, self.pos_at_build)
        self.timers["integrate"] += time.perf_counter() - t0
        self._finish_step(worst)

    def advance_up_to(self, n_max: int) -> int:
        """Advance by 1 to ``n_max`` steps, the same steps as as many ``advance()`` calls; returns
        how many (pdem.engine.stepping: quiet steps in one compiled call)."""
        return advance_up_to(self, n_max)

    def _finish_step(self, worst: float, reduced: bool = False) -> None:
        """The step after its kick-drift (``worst``: its largest squared displacement): checks,
        rebuild or ghost refresh, forces, second kick (``reduced``: flags in ``_flags_out``)."""
        t1 = time.perf_counter()
        self._move_walls((self.step + 1) * self.dt)
        flags = self._flags_out
        if not reduced:
            send = self._flags_in
            send[0] = worst
            send[1] = self.last_overlap_ratio
            send[2] = 0.0 if math.isfinite(worst) else 1.0
            send[3] = 0.0 if self.monitor.pending_tunnel is None else 1.0
            self.comm.allreduce_into(send, flags, "max")
        self.monitor.check_step(flags, self.step, self.time)
        # insertion is scheduled by time alone, so every rank takes the same decision
        insert_due = self.inserter is not None and self.inserter.due(self.step + 1, self.time + self.dt)
        rebuild = flags[0] > (0.5 * self.skin) ** 2 or insert_due
        if (rebuild or self._cross_every_step) and self._rectangles:
            self.monitor.note_rectangle_crossing(self.local, self.n_owned, self.dt,
                                                 self.wall_geometry)
        if rebuild:
            self._rebuild()
            self.timers["rebuild"] += time.perf_counter() - t1
        else:
            self.decomp.refresh_ghosts(self._owned_views, self.contact.ghost_refresh_fields,
                                       self._ghost_views)
            self.timers["ghosts"] += time.perf_counter() - t1
        self._compute_forces()
        self._kick()

    def _kick(self) -> None:
        t2 = time.perf_counter()
        loc = self.local  # a rebuild installs new arrays
        kick(self.n_owned, self.dt, loc["velocity"], self.owned_only["force"], loc["mass"],
             self._omega, self._torque, self._inertia, self.rotation)
        self.timers["integrate"] += time.perf_counter() - t2
        self.step += 1
        self.time = self.step * self.dt
        self.particle_steps += self.n_owned

    # ------------------------------------------------------------------ diagnostics, frames
    def diagnostics(self) -> dict:
        """Global diagnostics row (collective: every rank must call it); also records the energy
        balance that ``check_energy`` tests (pdem.engine.state.diagnostics_row)."""
        return diagnostics_row(self)

    # ------------------------------------------------------------------ checks, state by id
    def check_energy(self) -> None:
        """The energy budget on the last diagnostics row (Monitor.check_energy; collective)."""
        self.monitor.check_energy(self.step, self.time)

    def check_stability(self) -> None:
        """Collective check of the last force evaluation (used after the final step)."""
        self.monitor.check_final(self.last_overlap_ratio, self.step, self.time)

    def lowest_level(self, radius: float) -> float:
        """Lowest height [m] along -g a sphere centre of ``radius`` can reach (Monitor)."""
        return self.monitor.lowest_level(radius)

    def book_inserted_energy(self, energy_here: float, releasable: float) -> None:
        """Keep the energy monitor's balance when particles are inserted (pdem.engine.insertion).

        energy_here [J]: kinetic + gravitational energy (-m x . g) of the new particles this
        rank owns; it is booked like negative removal. releasable [J]: the releasable energy
        (Monitor.check_energy) of all new particles, the same on every rank; it raises the
        monitor's budget B, as energy supplied to the scene."""
        self.removed_energy -= energy_here
        self.monitor.book_inserted(releasable)

    def gather_frame(self, dynamics: bool = False) -> dict | None:
        """Every particle once, sorted by id, on rank 0 (pdem.engine.state.gather_frame)."""
        return gather_frame(self, dynamics)

    def global_state(self) -> dict | None:
        """Full per-particle state by id on rank 0 (pdem.engine.state.global_state)."""
        return global_state(self)

    def restart_metadata(self) -> dict:
        """Bookkeeping a checkpoint needs besides the particles (pdem.engine.state)."""
        return restart_metadata(self)
