"""Run-time stability monitor of a simulation: what stops a run, and why.

A :class:`Monitor` belongs to one :class:`pdem.engine.simulation.Simulation` (``sim.monitor``).
It holds the energy budget (reference, last balance, largest growth seen) and a pending report
of a particle gone through a wall, and raises :class:`InstabilityError` with the particle, the
wall, the likely cause and the time-step advice. Checks that need a reduction are collective:
every rank calls them with the values of its own rows and all ranks raise together."""
from __future__ import annotations

import math

import numpy as np

from pdem.core.wall_checks import (lowest_centre_level, lowest_centre_levels,
                                   rectangle_crossing, tube_crossing)
from pdem.core.walls import WALL_CYLINDER, WALL_PLANE, describe_wall
from pdem.engine.sizes import has_distributions

# distinct radii above which lowest_potential evaluates the levels in one array operation
# (lowest_centre_levels) instead of one linear programme per radius; only in scenes with a
# radius distribution, whose radii are all distinct (other scenes keep the per-radius values)
LEVELS_AT_ONCE = 32

__all__ = ["InstabilityError", "Monitor"]


class InstabilityError(RuntimeError):
    """The run became numerically unstable (NaN, runaway overlap, energy created, a particle
    through a wall). CLI exit status 3."""


def _fmt_vec(v) -> str:
    return "[" + ", ".join(f"{float(c):.6g}" for c in v) + "]"


def _where(step: int, time: float) -> str:
    return f"step {step}, t = {time:.6g} s"


class Monitor:
    """The stability checks of one simulation on one rank (see the module docstring).

    ``scene``: the scene (its ``stability`` limits and walls, for the messages); ``walls``: the
    resolved :class:`pdem.core.walls.WallSet`; ``timestep``: the
    :class:`pdem.core.timestep.TimeStepReport` of the run (dt and its limits, for the advice);
    ``comm``: the rank's communicator; ``gravity`` (3,) [m/s^2]; ``domain_lo``/``domain_hi``
    (3,) [m]."""

    def __init__(self, scene, walls, timestep, comm, gravity, domain_lo, domain_hi):
        self.stability = scene.stability
        self._sized = has_distributions(scene)
        self.scene_walls = scene.walls
        self.walls = walls
        self.timestep = timestep
        self.comm = comm
        self.domain_lo = domain_lo
        self.domain_hi = domain_hi
        # (E_0, B_0) of check_energy, taken at the first diagnostics row (or from a checkpoint)
        self.energy_reference = None
        # (E, B, largest kinetic energy, its id) of the last diagnostics row
        self.last_energy = None
        # largest (energy - reference) / releasable seen by check_energy (reported at the end)
        self.energy_growth_max = -math.inf
        # a particle found behind a (one-sided) plane, i.e. gone through it: its report, taken
        # on the state that showed it and raised collectively at the next reduction
        self.pending_tunnel = None
        self._g_norm = float(np.linalg.norm(gravity))
        self._up = -gravity / self._g_norm if self._g_norm > 0 else np.zeros(3)
        self._level_cache: dict[float, float] = {}

    # ------------------------------------------------------------------ energy budget
    def lowest_level(self, radius: float) -> float:
        """Lowest height [m] along -g a sphere centre of ``radius`` can reach in this scene
        (pdem.core.wall_checks.lowest_centre_level; cached per radius)."""
        key = float(radius)
        level = self._level_cache.get(key)
        if level is None:
            level = lowest_centre_level(self.walls, self._up, self.domain_lo, self.domain_hi, key)
            self._level_cache[key] = level
        return level

    def lowest_potential(self, radius: np.ndarray, mass: np.ndarray) -> float:
        """sum m |g| h_min(R) [J] over the given rows: the gravitational energy (same gauge as
        ``gravity_potential``, -m x . g) the particles keep at the lowest level each can reach."""
        if self._g_norm == 0.0 or len(radius) == 0:
            return 0.0
        values, inverse = np.unique(radius, return_inverse=True)
        if self._sized and len(values) > LEVELS_AT_ONCE:
            levels = self.lowest_levels(values)
        else:
            levels = np.array([self.lowest_level(v) for v in values])
        return float(self._g_norm * (mass @ levels[inverse]))

    def lowest_levels(self, radius: np.ndarray) -> np.ndarray:
        """``lowest_level`` of every radius of ``radius`` (n,) [m], computed at once
        (pdem.core.wall_checks.lowest_centre_levels; not cached)."""
        return lowest_centre_levels(self.walls, self._up, self.domain_lo, self.domain_hi, radius)

    def check_energy(self, step: int, time: float) -> None:
        """Energy monitor on the last diagnostics row (collective values, so every rank agrees).

        Quantities (J), summed over all particles: E = kinetic (translation + rotation) +
        gravitational (-m x . g) energy of the particles present, plus what removed particles
        carried out, minus what inserted particles brought in and the work moving walls did on
        the particles (``removed_energy``; pdem.core.moving_walls). The
        releasable energy of a particle is its kinetic energy plus m |g| (h - h_min), h its
        height along -g and h_min the lowest level its centre can reach (``lowest_level``: the
        domain bottom or the floor planes plus its radius), i.e. what it could still turn into
        motion. The reference, taken at the first row, is (E_0, B_0): B_0 the releasable energy
        then; every inserted particle adds its releasable energy at insertion to B
        (``book_inserted``), so B is the releasable energy initially present plus all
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
        if self.last_energy is None:
            return
        energy, releasable, best, best_id = self.last_energy
        if not math.isfinite(energy) or not math.isfinite(best):
            raise InstabilityError(f"{_where(step, time)}: non-finite kinetic "
                                   f"energy (particle {best_id}); {self.dt_advice()}")
        if self.energy_reference is None:
            self.energy_reference = (energy, releasable)
            return
        e0, scale = self.energy_reference
        if scale <= 0:
            return
        growth = self.stability.energy_growth
        ratio = (energy - e0) / scale
        self.energy_growth_max = max(self.energy_growth_max, ratio)
        if ratio > growth:
            raise InstabilityError(
                f"{_where(step, time)}: kinetic + gravitational energy rose by "
                f"{energy - e0:.3g} J above its start, {ratio:.1%} of the {scale:.3g} J the "
                f"particles could release (present at the start or supplied since; limit "
                f"stability.energy_growth = {growth}); contacts cannot create energy, so the "
                f"integration is unstable (particle {best_id} has the most kinetic energy, "
                f"{best:.3g} J); {self.dt_advice()}")

    def book_inserted(self, releasable: float) -> None:
        """Raise the budget B by the releasable energy [J] of newly inserted particles (the
        same on every rank): energy supplied to the scene."""
        if self.energy_reference is not None:
            e0, scale = self.energy_reference
            self.energy_reference = (e0, scale + releasable)

    # ------------------------------------------------------------------ walls and overlap
    def tunnel_report(self, arrays: dict, rows: np.ndarray, removed: bool = False):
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

    def note_tunnel(self, arrays: dict, rows: np.ndarray, removed: bool = False) -> None:
        """Local: keep the :meth:`tunnel_report` of ``rows`` for the next reduction, unless a
        report is already pending (the first one found is the one raised)."""
        if self.pending_tunnel is None:
            self.pending_tunnel = self.tunnel_report(arrays, rows, removed=removed)

    def note_rectangle_crossing(self, local: dict, n_owned: int, dt: float,
                                wall_geometry: np.ndarray) -> None:
        """Local: record (for the next reduction) an owned particle whose last step crossed a
        rectangle wall or a thin tube (pdem.core.wall_checks.rectangle_crossing, tube_crossing)."""
        if self.pending_tunnel is not None:
            return
        i, w = rectangle_crossing(local["position"], local["velocity"], n_owned, dt,
                                  wall_geometry)
        if i < 0:
            i, w = tube_crossing(local["position"], local["velocity"], n_owned, dt,
                                 wall_geometry)
        if i >= 0:
            self.pending_tunnel = {
                "ratio": math.inf, "id": int(local["gid"][i]), "wall": int(w), "depth": 0.0,
                "position": local["position"][i].copy(), "velocity": local["velocity"][i].copy(),
                "radius": float(local["radius"][i]), "removed": False}

    def raise_tunnel(self, step: int, time: float) -> None:
        """Collective: name the particle deepest behind a plane wall and raise.

        Called when the per-step reduction saw a report on some rank: a wall overlap above the
        radius in the last force evaluation (a centre behind a one-sided plane), a particle
        removed from behind a plane, or a step across a rectangle."""
        reports = [r for r in self.comm.allgather(self.pending_tunnel) if r is not None]
        t = max(reports, key=lambda r: (r["ratio"], -r["id"]))
        speed = float(np.linalg.norm(t["velocity"]))
        per_step = speed * self.timestep.dt
        r = t["radius"]
        wall = describe_wall(self.scene_walls[t["wall"]], t["wall"])
        if self.walls.kind[t["wall"]] == WALL_PLANE:
            where = (f"its centre is {t['depth']:.3g} m ({t['ratio']:.2f} radii) behind the plane"
                     + ("; it then left the domain and was removed" if t["removed"] else ""))
        elif self.walls.kind[t["wall"]] == WALL_CYLINDER:
            where = "in one step its centre crossed the tube's wall from one face to the other"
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
            f"{_where(step, time)}: particle {t['id']} (centre "
            f"{_fmt_vec(t['position'])}, radius {r:.3g} m) has gone through {wall}: {where}; "
            f"{cause}; {self.dt_advice()}")

    def check_overlap(self, ratio: float, step: int, time: float) -> None:
        """Raise if the largest overlap / smaller radius ``ratio`` (already reduced over ranks)
        exceeds ``stability.max_overlap_ratio``."""
        limit = self.stability.max_overlap_ratio
        if ratio > limit:
            raise InstabilityError(
                f"{_where(step, time)}: overlap reached {ratio:.3g} of the "
                f"smaller radius (limit stability.max_overlap_ratio = {limit}); {self.dt_advice()}")

    def check_step(self, flags: np.ndarray, step: int, time: float) -> None:
        """The per-step checks on the reduced flags (largest squared displacement, overlap ratio,
        NaN flag, particle-behind-a-wall flag; the same on every rank)."""
        if not math.isfinite(flags[0]) or flags[2] > 0:
            raise InstabilityError(f"{_where(step, time)}: non-finite particle "
                                   f"positions; {self.dt_advice()}")
        if flags[3] > 0:
            self.raise_tunnel(step, time)
        self.check_overlap(flags[1], step, time)

    def check_final(self, overlap_ratio: float, step: int, time: float) -> None:
        """Collective check of the last force evaluation (used after the final step)."""
        tunnel = 0.0 if self.pending_tunnel is None else 1.0
        worst = self.comm.allreduce_array(np.array([float(overlap_ratio), tunnel]), "max")
        if worst[1] > 0:
            self.raise_tunnel(step, time)
        self.check_overlap(float(worst[0]), step, time)

    # ------------------------------------------------------------------ advice
    def safe_dt(self) -> float:
        """0.2 x the smallest time-step limit [s]."""
        return 0.2 * min(self.timestep.limits.values())

    def dt_advice(self) -> str:
        """The step against its Rayleigh and Hertz limits, and a safe step, for the messages."""
        ts = self.timestep
        dt = ts.dt
        return (f"dt = {dt:.3g} s is {dt / ts.rayleigh:.2f} t_Rayleigh and "
                f"{dt / ts.hertz:.2f} t_Hertz; the limits suggest dt <= {self.safe_dt():.3g} s "
                "(0.2 x the smallest)")


def report_lost_particles(comm, owned_ids: np.ndarray, removed_ids: list, next_id: int,
                          step: int, expected: int, found: int) -> None:
    """Collective: find which ids are missing or duplicated across ranks and raise.

    ``owned_ids``: the ids this rank owns; ``removed_ids``: those it removed; ``next_id``: one
    past the largest id ever given, so every id below it exists or was removed."""
    pieces = comm.allgather(owned_ids.copy())
    removed = set(i for part in comm.allgather(list(removed_ids)) for i in part)
    owner = {}
    duplicated = []
    for rank, ids in enumerate(pieces):
        for i in ids.tolist():
            if i in owner:
                duplicated.append((i, owner[i], rank))
            owner[i] = rank
    missing = [i for i in range(next_id) if i not in owner and i not in removed]
    parts = []
    if missing:
        parts.append("missing ids " + ", ".join(str(i) for i in missing[:10]))
    if duplicated:
        parts.append("ids owned twice " + ", ".join(f"{i} (ranks {a} and {b})"
                                                  for i, a, b in duplicated[:10]))
    raise RuntimeError(f"step {step}: particle count {found} != {expected} expected "
                       f"(initial minus removed): {'; '.join(parts) or 'unknown'}; this is a "
                       "bug in the decomposition, please report it")
