"""Whole velocity-Verlet steps of a serial run in one compiled call.

A step of ``pdem.engine.simulation.Simulation`` crosses from Python into compiled code six times
(kick-drift, pair forces, wall forces, accumulation, kick, and the checks between them). With a
few hundred particles, early in a pour, that crossing costs more than the arithmetic. On one rank
nothing in a quiet step needs Python: ``quiet_steps`` runs the same kernels in the same order for
as many steps as nothing happens, and hands back to Python at the first step that needs it: a
neighbour-list rebuild, a non-finite displacement, an overlap over the limit (Python raises), or
a wall overlap above a radius (Python records the suspected tunnel). A periodic box's only
ghosts on one rank are its particles' own images, raw copies of owned rows (pdem.engine.periodic):
their per-step refresh is a copy of the refreshed fields from those rows (``copy_ghost_rows``),
at the point of the step where the Python path refreshes them (after the kick-drift, before the
forces). The kernels and their arguments are those of the Python path, so both give the same
bits. The forces of a step (``step_forces``) serve the parallel loop too (pdem.core.rank_steps).
"""
from __future__ import annotations

from numba import njit

from pdem.core.contact import pair_forces
from pdem.core.forces import accumulate_forces, wall_forces
from pdem.core.integrate import hold_fixed, kick, kick_drift
from pdem.core.mesh_walls import mesh_wall_forces

@njit(cache=True)
def copy_ghost_rows(n_owned, ghost_src, pos, vel, omega):
    """The ghost refresh of one rank whose ghosts are images of its own rows: ghost row
    n_owned + g gets position, velocity and (when ``omega`` has rows) angular velocity of owned
    row ``ghost_src[g]`` (ghost_src (n_ghost,) int64; pos, vel, omega (n_local, 3)), the values
    decomposition's refresh_ghosts copies there (raw coordinates: the period shift is the pair
    kernel's ``pair_shift``)."""
    spin = omega.shape[0] > 0
    for g in range(ghost_src.shape[0]):
        i = ghost_src[g]
        j = n_owned + g
        for k in range(3):
            pos[j, k] = pos[i, k]
            vel[j, k] = vel[i, k]
        if spin:
            for k in range(3):
                omega[j, k] = omega[i, k]


@njit(cache=True)
def step_forces(dt, n_owned, pos, vel, force, mass, omega, torque, rotation, radius, mat,
                params, normal_id, tangential_id, rolling_id, pair_lo, pair_hi, pair_hist,
                pair_force, pair_torque, pair_roll, pair_touch, pair_scratch, wall_start,
                wall_index, wall_geom, wall_hist, wall_force, adj_start, adj_pair, adj_mid,
                gravity, pair_shift, fixed_rows, meshes):
    """The forces of a step whose ghosts are refreshed: pair forces (pdem.core.contact), wall
    forces (pdem.core.forces, or pdem.core.mesh_walls when ``meshes``), accumulation into
    ``force`` and ``torque`` (pdem.core.forces) and the fixed rows held
    (pdem.core.integrate.hold_fixed), as Simulation._compute_forces calls them (arguments and
    shapes as there). Returns (contacts, wall contacts, overlap ratio, wall overlap ratio):
    the overlap ratio is the larger of the pairs' and the walls'."""
    contacts, pratio = pair_forces(pair_lo, pair_hi, pos, vel, omega, radius, mass, mat,
                                   params, normal_id, tangential_id, rolling_id, dt,
                                   pair_hist, pair_force, pair_torque, pair_roll,
                                   pair_touch, pair_scratch, n_owned, pair_shift)
    if meshes:
        wall_contacts, wratio = mesh_wall_forces(n_owned, wall_start, wall_index, pos, vel,
                                                 omega, radius, mass, mat, params, normal_id,
                                                 tangential_id, rolling_id, dt, wall_geom,
                                                 wall_hist, wall_force)
    else:
        wall_contacts, wratio = wall_forces(n_owned, wall_start, wall_index, pos, vel,
                                            omega, radius, mass, mat, params, normal_id,
                                            tangential_id, rolling_id, dt, wall_geom,
                                            wall_hist, wall_force)
    accumulate_forces(n_owned, adj_start, adj_pair, adj_mid, pair_force, pair_torque,
                      pair_roll, radius, mass, tangential_id, rolling_id, wall_start,
                      wall_force, gravity, force, torque)
    hold_fixed(fixed_rows, force, torque, rotation)
    return contacts, wall_contacts, max(pratio, wratio), wratio


# what ended a call of quiet_steps
STEPS_DONE = 0          # n_max whole steps
FINISH_IN_PYTHON = 1    # the next step's kick-drift is done; Python finishes that step
KICK_IN_PYTHON = 2      # the next step's forces are done too (wall overlap above a radius)


@njit(cache=True)
def quiet_steps(n_max, dt, half_skin_sq, max_overlap_ratio, last_ratio, n_owned, pos, vel,
                force, mass, omega, torque, inertia, rotation, pos_at_build, radius, mat,
                params, normal_id, tangential_id, rolling_id, pair_lo, pair_hi, pair_hist,
                pair_force, pair_torque, pair_roll, pair_touch, pair_scratch, wall_start,
                wall_index, wall_geom, wall_hist, wall_force, adj_start, adj_pair, adj_mid,
                gravity, pair_shift, fixed_rows, ghost_src, meshes):
    """Up to ``n_max`` steps: kick-drift (pdem.core.integrate), ghost refresh, pair forces
    (pdem.core.contact), wall forces (pdem.core.forces or pdem.core.mesh_walls) and accumulation
    (pdem.core.forces), second kick, on the
    arrays of a rank whose
    ghosts, if any, are images of its own rows (shapes as in those kernels; pair_shift None when
    no axis is periodic; ghost_src (n_ghost,) int64: the owned row each ghost copies, empty
    without ghosts, ``copy_ghost_rows``; meshes: the walls include triangles, whose forces
    are pdem.core.mesh_walls.mesh_wall_forces's; fixed_rows: owned rows held at rest,
    pdem.core.integrate.hold_fixed; half_skin_sq = (skin / 2)^2 [m^2], the
    rebuild threshold on the squared displacement; last_ratio: the overlap ratio of the forces in
    ``force``).

    A step leaves compiled code right after its kick-drift when the largest squared displacement
    is not <= half_skin_sq (rebuild, or NaN) or the previous forces' overlap ratio exceeds
    max_overlap_ratio (FINISH_IN_PYTHON), and right after its forces when a wall overlap exceeds
    a radius (KICK_IN_PYTHON). Returns (whole steps done, status, worst squared displacement of
    the unfinished step, contacts, wall contacts, overlap ratio, wall overlap ratio), the last
    four from the last force evaluation (-1 contacts when there was none).
    """
    steps = 0
    contacts = -1
    wall_contacts = -1
    ratio = last_ratio
    wratio = 0.0
    while steps < n_max:
        worst = kick_drift(n_owned, dt, pos, vel, force, mass, omega, torque, inertia, rotation,
                           pos_at_build)
        if not worst <= half_skin_sq or ratio > max_overlap_ratio:
            return steps, FINISH_IN_PYTHON, worst, contacts, wall_contacts, ratio, wratio
        copy_ghost_rows(n_owned, ghost_src, pos, vel, omega)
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
