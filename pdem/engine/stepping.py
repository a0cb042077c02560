"""Advancing a Simulation to its driver's next event: the quiet steps in between run in one
compiled call (pdem.core.steps.quiet_steps on one rank, pdem.core.rank_steps.quiet_steps_ranks
on several), with Python taking over exactly where the step-by-step path (Simulation.advance)
would act: a rebuild, an insertion, a gate's removal, a check that fails, a wall overlap above
a radius. Both paths give the same bits."""
from __future__ import annotations

import time

from decomposition import compiled_kernels

from pdem.core.steps import FINISH_IN_PYTHON, KICK_IN_PYTHON, quiet_steps
from pdem.engine.periodic import image_sources


def fusable(sim) -> bool:
    """Whether ``sim`` (being built) can run its quiet steps in one compiled call. Nothing in a
    quiet step needs Python: on one rank a periodic box's ghosts are its own images, copied
    from their owned rows in compiled code; on several the ghost refresh and the reduction of
    the step's flags run there too (decomposition.compiled, when ``compiled_kernels`` serves the
    communicator: an MPI library with C int handles, as MPICH); mesh walls have their kernel
    there, and a gate's removal is an event, at which Python removes it. Walls that translate
    or turn are moved in Python every step, and a skin wide enough to hide a step across a
    rectangle asks for the crossing test every step: those scenes take the step-by-step path, as do parallel
    runs without the compiled exchanges."""
    return ((sim.comm.size == 1 or compiled_kernels(sim.comm) is not None)
            and not sim._cross_every_step
            and (sim.wall_motion is None or sim.wall_motion.gates_only))


def advance_up_to(sim, n_max: int) -> int:
    """Advance by 1 to ``n_max`` steps, the same steps as as many ``advance()`` calls; returns
    how many. Steps in which Python has nothing to do (no rebuild, no insertion, no check that
    fails) run in one compiled call (pdem.core.steps on one rank, pdem.core.rank_steps on
    several, every rank calling with the same n); then the particle count is the same for all
    of them."""
    ranks = sim.comm.size > 1
    # on several ranks a pending report travels in the compiled call's first reduction, so
    # that all ranks enter it together (one rank stepping in Python would reduce alone)
    if not sim._fused or (sim.monitor.pending_tunnel is not None and not ranks):
        sim.advance()
        return 1
    # the same n on every rank: the driver's events, batches and gates go by step and time
    n = steps_before_insertion(sim, n_max)
    if sim.wall_motion is not None:   # gates only: the step that removes one runs in Python
        n = sim.wall_motion.steps_unchanged(sim.walls, sim.step, sim.dt, n)
    if n == 0:   # a batch is due on the next step (a rebuild), or a gate goes: in Python
        sim.advance()
        return 1
    if ranks:
        done, status, worst, contacts, wall_contacts, ratio, wratio = _rank_steps(sim, n)
    else:
        done, status, worst, contacts, wall_contacts, ratio, wratio = _serial_steps(sim, n)
    if contacts >= 0:
        sim.last_contacts, sim.last_wall_contacts = contacts, wall_contacts
        sim.last_overlap_ratio = ratio
    sim.step += done
    sim.time = sim.step * sim.dt
    sim.particle_steps += done * sim.n_owned
    if status == FINISH_IN_PYTHON:
        # on several ranks the flags are reduced already (sim._flags_out)
        sim._finish_step(worst, reduced=ranks)
        return done + 1
    if status == KICK_IN_PYTHON:
        sim._note_wall_tunnel(wratio)
        sim._kick()
        return done + 1
    return done


def _serial_steps(sim, n: int):
    """pdem.core.steps.quiet_steps on one rank's arrays, timed as ``steps``."""
    t0 = time.perf_counter()
    loc = sim.local
    if sim._ghost_src is None:   # the owned row each ghost copies, until the next rebuild
        sim._ghost_src = image_sources(loc["gid"], sim.n_owned)
    out = quiet_steps(
        n, sim.dt, (0.5 * sim.skin) ** 2, sim.scene.stability.max_overlap_ratio,
        sim.last_overlap_ratio, sim.n_owned, loc["position"], loc["velocity"],
        sim.owned_only["force"], loc["mass"], sim._omega, sim._torque, sim._inertia,
        sim.rotation, sim.pos_at_build, loc["radius"], loc["material"], sim.params,
        sim.contact.normal_id, sim.contact.tangential_id, sim.contact.rolling_id,
        sim.pair_lo, sim.pair_hi, sim.pair_hist, sim.pair_force, sim.pair_torque,
        sim.pair_roll, sim.pair_touch, sim.pair_scratch, sim.wall_start,
        sim.wall_index, sim.wall_geometry, sim.wall_hist_flat, sim.wall_force,
        sim.adj_start, sim.adj_pair, sim.adj_mid, sim.gravity, sim.pair_shift, sim._fixed_rows,
        sim._ghost_src, sim._meshes)
    sim.timers["steps"] += time.perf_counter() - t0
    return out


def _rank_steps(sim, n: int):
    """pdem.core.rank_steps.quiet_steps_ranks on this rank's arrays, timed as ``steps`` (its
    loading from the disk cache, or compilation, at the first call of a process, is done before
    and not timed)."""
    from pdem.core.rank_steps import MPI_FAILED, quiet_steps_ranks
    loc = sim.local
    if sim._ghost_tables is None:   # the ghost plan as flat arrays, until the next rebuild
        kernels = compiled_kernels(sim.comm)
        sides, stage_sides, rows = sim.decomp.ghost_tables()
        send_buf, recv_buf = kernels.refresh_buffers(sides, sim.rotation)
        sim._ghost_tables = (kernels.call_table(sim.comm), sides, stage_sides, rows, send_buf,
                             recv_buf)
    args = (sim.dt, (0.5 * sim.skin) ** 2, sim.scene.stability.max_overlap_ratio,
            sim.last_overlap_ratio, 0.0 if sim.monitor.pending_tunnel is None else 1.0,
            sim.n_owned, loc["position"], loc["velocity"], sim.owned_only["force"], loc["mass"],
            sim._omega, sim._torque, sim._inertia, sim.rotation, sim.pos_at_build,
            loc["radius"], loc["material"], sim.params, sim.contact.normal_id,
            sim.contact.tangential_id, sim.contact.rolling_id, sim.pair_lo, sim.pair_hi,
            sim.pair_hist, sim.pair_force, sim.pair_torque, sim.pair_roll, sim.pair_touch,
            sim.pair_scratch, sim.wall_start, sim.wall_index, sim.wall_geometry,
            sim.wall_hist_flat, sim.wall_force, sim.adj_start, sim.adj_pair, sim.adj_mid,
            sim.gravity, sim.pair_shift, sim._fixed_rows, sim._meshes, *sim._ghost_tables,
            sim._flags_in, sim._flags_out)
    if not quiet_steps_ranks.signatures:   # compile (no step, no message) outside the timer
        quiet_steps_ranks(0, *args)
    t0 = time.perf_counter()
    out = quiet_steps_ranks(n, *args)
    sim.timers["steps"] += time.perf_counter() - t0
    if out[1] == MPI_FAILED:
        raise RuntimeError(f"rank {sim.rank}: MPI error {int(out[2])} in the compiled steps "
                           f"after step {sim.step + out[0]}")
    return out


def steps_before_insertion(sim, n_max: int) -> int:
    """Up to n_max: the steps from the next on that no inlet batch is due on (each step is
    asked once: ``_no_batch_until`` remembers the last step known to be free)."""
    if sim.inserter is None:
        return n_max
    first = max(sim.step, sim._no_batch_until, sim.inserter.no_batch_before() - 1) + 1
    for s in range(first, sim.step + n_max + 1):
        if sim.inserter.due(s, (s - 1) * sim.dt + sim.dt):
            return s - 1 - sim.step
        sim._no_batch_until = s
    return n_max
