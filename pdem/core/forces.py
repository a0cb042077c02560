"""Per-particle force and torque: pair forces summed in partner-id order, then walls, then gravity.

The summation order is fixed per particle (pairs by partner id, walls by index, gravity last),
independent of storage order and rank count, so serial and parallel runs agree bit for bit.
"""
from __future__ import annotations

import numpy as np
from numba import njit

from pdem.core.contact import given_normal_block
from pdem.core.contact_params import (BLOCK, COEFFICIENT_COLUMNS, NORMAL_HERTZ, NORMAL_WALTON_BRAUN,
                                      P_K_UNLOAD, ROLLING_NONE, TANGENTIAL_NONE, WB_DM, WB_E, WB_FN,
                                      WB_FX, WB_FY, WB_FZ, WB_K2, WB_KN, WB_M, WB_NX, WB_NY, WB_NZ,
                                      WB_ODM, WB_OSX, WB_OSY, WB_OSZ, WB_OV, WB_R, WB_ROWS, WB_SX,
                                      WB_SY, WB_SZ, WB_TX, WB_TY, WB_TZ, WB_VX, WB_VY, WB_VZ,
                                      all_equal, fill_coefficient_rows, fill_unload_row)
from pdem.core.rolling import rolling_torque
from pdem.core.walls import G_MATERIAL, wall_separation


@njit(cache=True)
def accumulate_forces(n_owned, adj_start, adj_pair, adj_mid, pair_force, pair_torque,
                      pair_roll, radius, mass, tangential_model, rolling_model, wall_start,
                      wall_force, gravity, force, torque):
    """force, torque (n_owned, 3) of every owned particle [N], [N m].

    Pair contributions: +pair_force on the lo end, -pair_force on the hi end; torque -R_i (n x Ft)
    on both ends (pdem.core.contact); rolling torque +pair_roll on lo, -pair_roll on hi. Walls:
    wall_force (entries, 6) from ``wall_forces``, row i's entries wall_start[i] ..
    wall_start[i + 1] in wall-index order. Gravity: m g.
    """
    tangential = tangential_model != TANGENTIAL_NONE
    rolling = rolling_model != ROLLING_NONE
    rotation = tangential or rolling
    for i in range(n_owned):
        fx = 0.0
        fy = 0.0
        fz = 0.0
        tx = 0.0
        ty = 0.0
        tz = 0.0
        rx = 0.0
        ry = 0.0
        rz = 0.0
        # partners with lower ids first (this row is the pair's hi end: minus the pair force),
        # then higher ids (the lo end): partner-id order (pdem.core.neighbor.build_adjacency)
        for k in range(adj_start[i], adj_mid[i]):
            p = adj_pair[k]
            fx -= pair_force[p, 0]
            fy -= pair_force[p, 1]
            fz -= pair_force[p, 2]
            if tangential:
                tx += pair_torque[p, 0]
                ty += pair_torque[p, 1]
                tz += pair_torque[p, 2]
            if rolling:
                rx -= pair_roll[p, 0]
                ry -= pair_roll[p, 1]
                rz -= pair_roll[p, 2]
        for k in range(adj_mid[i], adj_start[i + 1]):
            p = adj_pair[k]
            fx += pair_force[p, 0]
            fy += pair_force[p, 1]
            fz += pair_force[p, 2]
            if tangential:
                tx += pair_torque[p, 0]
                ty += pair_torque[p, 1]
                tz += pair_torque[p, 2]
            if rolling:
                rx += pair_roll[p, 0]
                ry += pair_roll[p, 1]
                rz += pair_roll[p, 2]
        r = radius[i]
        if rotation:
            tx = -r * tx + rx
            ty = -r * ty + ry
            tz = -r * tz + rz
        for kw in range(wall_start[i], wall_start[i + 1]):
            fx += wall_force[kw, 0]
            fy += wall_force[kw, 1]
            fz += wall_force[kw, 2]
            if rotation:
                tx += wall_force[kw, 3]
                ty += wall_force[kw, 4]
                tz += wall_force[kw, 5]
        m = mass[i]
        force[i, 0] = fx + m * gravity[0]
        force[i, 1] = fy + m * gravity[1]
        force[i, 2] = fz + m * gravity[2]
        if rotation:
            torque[i, 0] = tx
            torque[i, 1] = ty
            torque[i, 2] = tz


@njit(cache=True)
def wall_forces(n_owned, wall_start, wall_index, pos, vel, omega, radius, mass, mat, params,
                normal_model, tangential_model, rolling_model, dt, wall_geom, wall_hist,
                wall_force):
    """Force and torque on each owned particle from each wall listed for it.

    The same contact law as between particles with R* = R_i, M* = m_i (pdem.core.walls). Listed
    walls (wall_start, wall_index: pdem.core.walls.build_wall_list); wall_hist (n_owned * n_walls, H)
    the wall history (or (0, 0) without history; columns as pdem.core.contact.pair_forces'
    hist: tangential spring, delta_max of walton_braun, epsd rolling spring); wall_force
    (entries, 6): force [N] and torque [N m] (-R_i n x Ft plus the rolling torque) per listed
    wall, zero when not touching.
    Touching contacts run through the vectorised block law (contact.kernel.given_normal_block).
    Returns (wall_contacts, max_wall_overlap_ratio).
    """
    n_hist = wall_hist.shape[1]
    n_walls = wall_geom.shape[0]
    tangential = tangential_model != TANGENTIAL_NONE
    walton = normal_model == NORMAL_WALTON_BRAUN
    dm_col = 3 if tangential else 0
    b, uniform = wall_block(n_owned, mat, params, wall_geom, walton)
    staged = np.empty(BLOCK, np.int64)
    rows = np.empty(BLOCK, np.int64)
    at_rest = np.zeros((0, 3))     # no surface velocities: walls at rest
    wall_contacts = 0
    max_ratio = 0.0
    # not `m = 0`: Numba types a counter that starts as a constant Literal[int] at first, and
    # passing it on compiled the block kernel once more for the literal
    m = np.int64(0)
    for i in range(n_owned):
        r = radius[i]
        for kw in range(wall_start[i], wall_start[i + 1]):
            w = wall_index[kw]
            d, nx, ny, nz = wall_separation(pos[i, 0], pos[i, 1], pos[i, 2], wall_geom, w)
            if d >= r:
                h = i * n_walls + w
                for c in range(6):
                    wall_force[kw, c] = 0.0
                for c in range(n_hist):
                    wall_hist[h, c] = 0.0
                continue
            h = i * n_walls + w
            ox = oy = oz = sx = sy = sz = dm = 0.0
            if tangential:
                ox = omega[i, 0]
                oy = omega[i, 1]
                oz = omega[i, 2]
                sx = wall_hist[h, 0]
                sy = wall_hist[h, 1]
                sz = wall_hist[h, 2]
            if walton:
                dm = wall_hist[h, dm_col]
            overlap = r - d
            stage_wall_contact(b, m, overlap, nx, ny, nz, r, mass[i], vel[i, 0], vel[i, 1],
                               vel[i, 2], ox, oy, oz, sx, sy, sz, dm, tangential, walton)
            staged[m] = kw
            rows[m] = i
            wall_contacts += 1
            max_ratio = max(max_ratio, overlap / r)
            m += 1
            if m == BLOCK:
                evaluate_wall_block(b, m, staged, rows, at_rest, wall_index, n_walls, omega,
                                    radius, mass, mat, params, wall_geom, at_rest, uniform,
                                    normal_model, tangential_model, rolling_model, dt,
                                    wall_hist, wall_force)
                m = np.int64(0)
    if m > 0:
        evaluate_wall_block(b, m, staged, rows, at_rest, wall_index, n_walls, omega, radius,
                            mass, mat, params, wall_geom, at_rest, uniform, normal_model,
                            tangential_model, rolling_model, dt, wall_hist, wall_force)
    return wall_contacts, max_ratio


@njit(cache=True)
def wall_block(n_owned, mat, params, wall_geom, walton):
    """The block buffer b (WB_ROWS * BLOCK,) of the wall kernels, zeros (the spring rows stay so
    without tangential forces), and ``uniform``: whether one (particle material, wall material)
    pair serves every contact of rows 0 .. n_owned - 1; its parameter rows (and K2 of
    walton_braun) are then filled here once. Returns (b, uniform)."""
    n_walls = wall_geom.shape[0]
    b = np.zeros(WB_ROWS * BLOCK)
    uniform = all_equal(mat, n_owned) and all_equal(wall_geom[:, G_MATERIAL], n_walls)
    if uniform and n_owned > 0 and n_walls > 0:
        fill_coefficient_rows(b, WB_E, params, mat[0], int(wall_geom[0, G_MATERIAL]))
        if walton:
            fill_unload_row(b, WB_K2, params, mat[0], int(wall_geom[0, G_MATERIAL]))
    return b, uniform


# Scalars only: staging that also took the particle arrays (vel, omega, the history), inlined or
# called, made the wall kernels about 1.2-1.45 times slower per contact (BENCHMARKS.md, "One
# staging of a wall contact for the three wall kernels"), so each kernel reads them itself.
@njit(cache=True, inline="always")
def stage_wall_contact(b, m, overlap, nx, ny, nz, r, mi, vx, vy, vz, ox, oy, oz, sx, sy, sz, dm,
                       tangential, walton):
    """Column m of the block b (``wall_block``): the contact's overlap [m], unit normal n from
    the wall to the centre, radius R_i [m], mass m_i [kg], the relative velocity of the contact
    point v - w x (R_i n) [m/s] from v = v_i - u (u the wall's surface velocity there, none
    for a wall at rest) and the spin w = (ox, oy, oz) [rad/s], the tangential spring
    (sx, sy, sz) [m] and delta_max ``dm`` [m] (walton_braun) from the history; spin and springs
    are read only with ``tangential``, delta_max only with ``walton``."""
    if tangential:
        wx = r * ox
        wy = r * oy
        wz = r * oz
        vx -= wy * nz - wz * ny
        vy -= wz * nx - wx * nz
        vz -= wx * ny - wy * nx
        b[WB_SX * BLOCK + m] = sx
        b[WB_SY * BLOCK + m] = sy
        b[WB_SZ * BLOCK + m] = sz
    if walton:
        b[WB_DM * BLOCK + m] = dm
    b[WB_NX * BLOCK + m] = nx
    b[WB_NY * BLOCK + m] = ny
    b[WB_NZ * BLOCK + m] = nz
    b[WB_OV * BLOCK + m] = overlap
    b[WB_R * BLOCK + m] = r
    b[WB_M * BLOCK + m] = mi
    b[WB_VX * BLOCK + m] = vx
    b[WB_VY * BLOCK + m] = vy
    b[WB_VZ * BLOCK + m] = vz


# not inlined: it has several call sites, and Numba would compile its body (the block law call
# and the inlined rolling torque) once for each; a call per block of BLOCK contacts costs nothing
@njit(cache=True)
def evaluate_wall_block(b, m, staged, rows, surface, wall_index, n_walls, omega, radius, mass,
                        mat, params, wall_geom, wall_motion, uniform, normal_model,
                        tangential_model, rolling_model, dt, wall_hist, wall_force):
    """The m contacts staged in b (``stage_wall_contact``; entry ``staged[k]`` of owned row
    ``rows[k]``): unless ``uniform``, their pair coefficients go into b, the block law runs
    (pdem.core.contact.given_normal_block), and forces, -R_i n x Ft (+ the rolling torque),
    springs and delta_max (walton_braun) are written back.

    Walls at rest: ``surface`` has no rows and u = 0. Moving walls (pdem.core.moving_walls):
    ``surface`` (BLOCK, 3) the surface velocity u [m/s] at each staged contact and
    ``wall_motion`` (n_walls, M_COLUMNS) the walls' motion table, whose spin (columns 3-5)
    the rolling torque takes relative to; returns the power sum F . u of the block [W]
    (0.0 at rest)."""
    tangential = tangential_model != TANGENTIAL_NONE
    rolling = rolling_model != ROLLING_NONE
    hertz = normal_model == NORMAL_HERTZ
    walton = normal_model == NORMAL_WALTON_BRAUN
    moving = surface.shape[0] > 0
    dm_col = 3 if tangential else 0
    roll_col = dm_col + (1 if walton else 0)
    if not uniform:
        for k in range(m):
            i = rows[k]
            wm = int(wall_geom[wall_index[staged[k]], G_MATERIAL])
            for c in range(len(COEFFICIENT_COLUMNS)):
                b[(WB_E + c) * BLOCK + k] = params[mat[i], wm, COEFFICIENT_COLUMNS[c]]
            if walton:
                b[WB_K2 * BLOCK + k] = params[mat[i], wm, P_K_UNLOAD]
    given_normal_block(b, m, hertz, tangential, walton, dt)
    power = 0.0
    for k in range(m):
        kw = staged[k]
        i = rows[k]
        r = radius[i]
        w = wall_index[kw]
        h = i * n_walls + w
        fx = b[WB_FX * BLOCK + k]
        fy = b[WB_FY * BLOCK + k]
        fz = b[WB_FZ * BLOCK + k]
        wall_force[kw, 0] = fx
        wall_force[kw, 1] = fy
        wall_force[kw, 2] = fz
        if moving:
            power += fx * surface[k, 0] + fy * surface[k, 1] + fz * surface[k, 2]
        tx = 0.0
        ty = 0.0
        tz = 0.0
        if tangential:
            wall_hist[h, 0] = b[WB_OSX * BLOCK + k]
            wall_hist[h, 1] = b[WB_OSY * BLOCK + k]
            wall_hist[h, 2] = b[WB_OSZ * BLOCK + k]
            tx = -r * b[WB_TX * BLOCK + k]
            ty = -r * b[WB_TY * BLOCK + k]
            tz = -r * b[WB_TZ * BLOCK + k]
        if walton:
            wall_hist[h, dm_col] = b[WB_ODM * BLOCK + k]
        if rolling:
            wm = int(wall_geom[w, G_MATERIAL])
            ox = omega[i, 0]
            oy = omega[i, 1]
            oz = omega[i, 2]
            if moving:
                ox -= wall_motion[w, 3]
                oy -= wall_motion[w, 4]
                oz -= wall_motion[w, 5]
            mx, my, mz = rolling_torque(b[WB_NX * BLOCK + k], b[WB_NY * BLOCK + k],
                                        b[WB_NZ * BLOCK + k], ox, oy, oz, b[WB_FN * BLOCK + k], r,
                                        1.4 * mass[i] * r * r, 0.4 * mass[i] * r * r,
                                        b[WB_KN * BLOCK + k], params,
                                        mat[i], wm, rolling_model, dt, wall_hist, h, roll_col)
            tx += mx
            ty += my
            tz += mz
        wall_force[kw, 3] = tx
        wall_force[kw, 4] = ty
        wall_force[kw, 5] = tz
    return power
