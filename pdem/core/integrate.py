"""Velocity Verlet for translation and (where the model needs it) rotation of spheres.

    v(t + dt/2) = v(t) + dt/2 F(t)/m,    x(t + dt) = x(t) + dt v(t + dt/2)
    F(t + dt) from x(t + dt) and v(t + dt/2)
    v(t + dt) = v(t + dt/2) + dt/2 F(t + dt)/m

(Verlet 1967; Allen & Tildesley 1987, sec. 3.2). Angular velocity of a sphere likewise with the
moment of inertia I = 2/5 m R^2 (Goldstein, Classical Mechanics); orientations are not tracked
(spheres are isotropic). Velocity-dependent forces (damping) see v(t + dt/2), as in LAMMPS.
Exact for free fall: the trajectory under constant force is quadratic.
"""
from __future__ import annotations

import math

from numba import njit


@njit(cache=True)
def kick_drift(n_owned, dt, pos, vel, force, mass, omega, torque, inertia, rotation,
               pos_at_build):
    """First half kick and drift of the owned rows; returns the largest squared displacement
    since the last neighbour-list build [m^2] (the rebuild criterion)."""
    half = 0.5 * dt
    worst = 0.0
    not_finite = False
    for i in range(n_owned):
        a = half / mass[i]
        for k in range(3):
            vel[i, k] += a * force[i, k]
            pos[i, k] += dt * vel[i, k]
        if rotation:
            b = half / inertia[i]
            for k in range(3):
                omega[i, k] += b * torque[i, k]
        dx = pos[i, 0] - pos_at_build[i, 0]
        dy = pos[i, 1] - pos_at_build[i, 1]
        dz = pos[i, 2] - pos_at_build[i, 2]
        d2 = dx * dx + dy * dy + dz * dz
        if d2 > worst:
            worst = d2
        # NaN must reach the stability check, and stay: a later finite d2 would win a plain
        # comparison against it, so a separate flag remembers it
        not_finite |= not d2 <= math.inf
    return math.nan if not_finite else worst


@njit(cache=True)
def kick(n_owned, dt, vel, force, mass, omega, torque, inertia, rotation):
    """Second half kick of the owned rows."""
    half = 0.5 * dt
    for i in range(n_owned):
        a = half / mass[i]
        for k in range(3):
            vel[i, k] += a * force[i, k]
        if rotation:
            b = half / inertia[i]
            for k in range(3):
                omega[i, k] += b * torque[i, k]


@njit(cache=True)
def hold_fixed(fixed_rows, force, torque, rotation):
    """Zero the force and torque of the fixed rows (fixed_rows (k,) int64 owned row indices;
    force, torque (n_owned, 3) [N], [N m]): a fixed particle, at rest, then keeps v = 0,
    omega = 0 and x exactly through ``kick_drift`` and ``kick`` (x + dt 0 = x), while the
    contact forces it exerts on its partners are computed as for any particle."""
    for k in range(fixed_rows.shape[0]):
        i = fixed_rows[k]
        for c in range(3):
            force[i, c] = 0.0
        if rotation:
            for c in range(3):
                torque[i, c] = 0.0


@njit(cache=True)
def kinetic_energy_stats(n_owned, vel, mass, omega, inertia, rotation):
    """Per-rank partials: (max KE [J], row of the max, total KE [J]); KE = m v^2/2 + I w^2/2."""
    best = -1.0
    best_row = -1
    total = 0.0
    for i in range(n_owned):
        e = 0.5 * mass[i] * (vel[i, 0] ** 2 + vel[i, 1] ** 2 + vel[i, 2] ** 2)
        if rotation:
            e += 0.5 * inertia[i] * (omega[i, 0] ** 2 + omega[i, 1] ** 2 + omega[i, 2] ** 2)
        total += e
        if e > best:
            best = e
            best_row = i
    return best, best_row, total


@njit(cache=True)
def gravity_potential(n_owned, pos, mass, gravity):
    """Per-rank partials: (gravitational potential energy -sum m (x . g) [J], total mass [kg]).

    A loop rather than NumPy's ``mass @ (pos @ g)``, which goes through BLAS and may start a
    thread pool inside every MPI rank."""
    potential = 0.0
    total = 0.0
    for i in range(n_owned):
        m = mass[i]
        potential -= m * (pos[i, 0] * gravity[0] + pos[i, 1] * gravity[1] + pos[i, 2] * gravity[2])
        total += m
    return potential, total
