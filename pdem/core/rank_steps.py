"""Whole velocity-Verlet steps of one rank of a parallel run in one compiled call.

The parallel sibling of ``pdem.core.steps.quiet_steps``: a step of
``pdem.engine.simulation.Simulation`` on several ranks crosses from Python into compiled code
six times and makes two exchanges from Python (the reduction of the step's flags and the ghost
refresh). ``quiet_steps_ranks`` makes both from compiled code (decomposition.compiled, calling
MPI through the addresses and handles of its ``call_table``) and runs the same kernels in the same order as the Python path, so that both give the same
bits:

1. kick-drift (pdem.core.integrate);
2. the maximum over the ranks of the four flags ``Simulation._finish_step`` reduces: the
   largest squared displacement since the last build, the overlap ratio of the last forces,
   non-finite positions, a pending report of a particle through a wall. When the reduced flags
   ask for Python (a rebuild, an overlap over the limit, a non-finite position, a tunnel), every
   rank sees the same flags and leaves at the same step, the step's kick-drift and reduction
   done (FINISH_IN_PYTHON): Python finishes that step with those flags;
3. the ghost refresh along the decomposition's plan (decomposition.compiled.refresh_ghost_rows);
4. forces (pdem.core.steps.step_forces); a wall overlap above a radius on this rank leaves
   (KICK_IN_PYTHON) for Python to look for the particle behind the wall and kick, exactly as
   the Python path notes it (``Simulation._note_wall_tunnel``); that rank's next call carries the
   report in the next step's flags, which the other ranks, still in their call, reduce with it
   at that same step (the reduction is the same MPI_Allreduce from either), so every rank
   leaves there together, as the Python path raises there;
5. second kick.

Ranks enter together: the number of steps a call may run is set by the driver's schedule,
insertion batches and gate removals, which depend on the step and time alone (the same on
every rank; pdem.engine.stepping).

Cached like every kernel: the MPI functions and handles arrive at run time in the ``mpi``
array (decomposition.compiled.call_table), so the compiled code holds no address of this
process. pdem.engine.stepping imports this module only for a run on several ranks.
"""
from __future__ import annotations

import math

from numba import njit

from decomposition.compiled import allreduce_max, refresh_ghost_rows

from pdem.core.integrate import kick, kick_drift
from pdem.core.steps import FINISH_IN_PYTHON, KICK_IN_PYTHON, STEPS_DONE, step_forces

# the call ended on an MPI error (the code is returned in place of the displacement)
MPI_FAILED = 3


@njit(cache=True)
def quiet_steps_ranks(n_max, dt, half_skin_sq, max_overlap_ratio, last_ratio, tunnel, n_owned,
                      pos, vel, force, mass, omega, torque, inertia, rotation, pos_at_build,
                      radius, mat, params, normal_id, tangential_id, rolling_id, pair_lo,
                      pair_hi, pair_hist, pair_force, pair_torque, pair_roll, pair_touch,
                      pair_scratch, wall_start, wall_index, wall_geom, wall_hist, wall_force,
                      adj_start, adj_pair, adj_mid, gravity, pair_shift, fixed_rows, meshes,
                      mpi, sides, stage_sides, rows, send_buf, recv_buf, flags_in, flags_out):
    """Up to ``n_max`` steps of one rank (the steps of the module docstring), collectively with
    every other rank of the decomposition's communicator, each making the same call with the
    same ``n_max``.

    Arguments as pdem.core.steps.quiet_steps's (the ghosts need not be images of owned rows
    here), and: ``tunnel`` 1.0 when a report of a particle through a wall is pending on this
    rank (Monitor.pending_tunnel), else 0.0; ``mpi``: the communicator's
    decomposition.compiled.call_table; ``sides``, ``stage_sides``, ``rows``: the
    decomposition's ghost plan (BrickDecomposition.ghost_tables), ``send_buf``, ``recv_buf``
    its buffers (decomposition.compiled.refresh_buffers); ``flags_in``, ``flags_out`` (4,)
    float64: the flags sent and reduced (after FINISH_IN_PYTHON, ``flags_out`` holds the
    reduced flags of the unfinished step).

    Returns as quiet_steps: (whole steps done, status, worst squared displacement of the
    unfinished step, contacts, wall contacts, overlap ratio, wall overlap ratio); status
    MPI_FAILED (the MPI error code in place of the displacement) when an exchange failed."""
    steps = 0
    contacts = -1
    wall_contacts = -1
    ratio = last_ratio
    wratio = 0.0
    while steps < n_max:
        worst = kick_drift(n_owned, dt, pos, vel, force, mass, omega, torque, inertia, rotation,
                           pos_at_build)
        flags_in[0] = worst
        flags_in[1] = ratio
        flags_in[2] = 0.0 if math.isfinite(worst) else 1.0
        flags_in[3] = tunnel
        err = allreduce_max(mpi, flags_in, flags_out)
        if err != 0:
            return steps, MPI_FAILED, float(err), contacts, wall_contacts, ratio, wratio
        if (not flags_out[0] <= half_skin_sq or flags_out[1] > max_overlap_ratio
                or flags_out[2] > 0.0 or flags_out[3] > 0.0):
            return steps, FINISH_IN_PYTHON, worst, contacts, wall_contacts, ratio, wratio
        err = refresh_ghost_rows(mpi, sides, stage_sides, rows, send_buf, recv_buf, n_owned,
                                 pos, vel, omega)
        if err != 0:
            return steps, MPI_FAILED, float(err), contacts, wall_contacts, ratio, wratio
        contacts, wall_contacts, ratio, wratio = step_forces(
            dt, n_owned, pos, vel, force, mass, omega, torque, rotation, radius, mat, params,
            normal_id, tangential_id, rolling_id, pair_lo, pair_hi, pair_hist, pair_force,
            pair_torque, pair_roll, pair_touch, pair_scratch, wall_start, wall_index,
            wall_geom, wall_hist, wall_force, adj_start, adj_pair, adj_mid, gravity,
            pair_shift, fixed_rows, meshes)
        if wratio > 1.0:
            return steps, KICK_IN_PYTHON, worst, contacts, wall_contacts, ratio, wratio
        kick(n_owned, dt, vel, force, mass, omega, torque, inertia, rotation)
        steps += 1
    return steps, STEPS_DONE, 0.0, contacts, wall_contacts, ratio, wratio
