"""Walls with a prescribed motion: translation, rotation about an axis, removal at a time.

Kinematics (rigid-body motion, e.g. Goldstein, Poole & Safko 2002, Classical Mechanics, 3rd ed.,
sec. 4.6-4.9). A wall with ``motion = { velocity = v, start = t0, stop = t1 }`` is displaced by
D(t) = v clamp(t - t0, 0, t1 - t0); with ``rotation = { omega = w, point = p, start, stop }``
it has turned by theta(t) = |w| clamp(t - start, 0, stop - start) about the axis along w
through p + D(t) (the point is carried by the translation). A point x0 of the wall at time 0 is
at x(t) = p + D(t) + R(theta) (x0 - p) (R: Rodrigues' rotation about w / |w|), so directions
turn by R. A wall the rotation maps onto itself (a cylinder about its own axis, a plane about
its normal) keeps its geometry; only its surface moves. The wall's surface velocity at a point
q is u(q) = V + W x (q - p - D), V and W the translation and angular velocities when their
windows are open (start <= t < stop), else 0. Geometry is evaluated at the time of the force
(the step's end) and the velocities at the middle of the step, where velocity Verlet's
particle velocities are (pdem.core.integrate). From ``remove_at`` on a wall is gone (its kind
becomes WALL_REMOVED: it touches nothing).

Contact (``moving_wall_forces``): the law of a static wall (pdem.core.forces.wall_forces) with
the relative velocity of the contact points v_i + w_i x (-R_i n) - u(q), q = x_i - R_i n the
sphere's contact point (lever arm R_i, as between particles; the wall's velocity is taken at
the same point, so a sphere moving rigidly with the wall, v_i = u(x_i) and w_i = W, has no
relative velocity), and the rolling resistance on the relative spin w_i - W. The
power the walls put into the particles, sum F . u(q) over the contacts [W], is returned so that
the energy monitor can book it as energy supplied (pdem.engine.simulation).

Wall list: moving walls are listed for every particle (``build_moving_wall_list``), so the
skin argument of the static list (a wall that is not listed cannot be reached before the next
rebuild) is needed for the static walls only, and the list does not depend on when it was
built (a restart continues bit for bit).
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from pdem.core.contact_params import BLOCK, NORMAL_WALTON_BRAUN, TANGENTIAL_NONE
from pdem.core.forces import evaluate_wall_block, stage_wall_contact, wall_block
from pdem.core.walls import (G_AXIS1, G_AXIS2, G_KIND, G_NORMAL, G_POINT,
                             WALL_CYLINDER, WALL_PLANE, WALL_REMOVED, wall_separation)

# columns of the surface-velocity table (n_walls, M_COLUMNS) the force kernel reads
M_VELOCITY = 0     # 3 columns: V [m/s]
M_OMEGA = 3        # 3 columns: W [rad/s]
M_POINT = 6        # 3 columns: a point of the rotation axis now [m]
M_COLUMNS = 9

_PARALLEL_TOL = 1e-12


def _rotation_matrix(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rodrigues' formula: R = I + sin(a) K + (1 - cos(a)) K^2, K the cross-product matrix of
    the unit axis (Goldstein et al. 2002, eq. 4.62)."""
    k = axis / np.linalg.norm(axis)
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + math.sin(angle) * K + (1.0 - math.cos(angle)) * (K @ K)


def _elapsed(t: float, start: float, stop) -> float:
    end = math.inf if stop is None else stop
    return min(max(t - start, 0.0), end - start)


def _open(t: float, start: float, stop) -> bool:
    return start <= t and (stop is None or t < stop)


class WallMotion:
    """The time-dependent geometry and surface velocities of a scene's walls.

    ``scene_walls``: the scene's Wall tuple; ``walls``: the WallSet resolved from it at time 0.
    ``moving`` (n_rows,) bool: rows of walls with a motion, rotation or removal time (a mesh's
    triangle rows, after the scene's walls, never move)."""

    def __init__(self, scene_walls, walls):
        self.scene_walls = tuple(scene_walls)
        self.initial = walls.geometry.copy()
        self.moving = np.zeros(len(self.initial), bool)
        self.moving[:len(self.scene_walls)] = [w.moves for w in self.scene_walls]
        self.table = np.zeros((len(self.scene_walls), M_COLUMNS))
        # rotations that map the wall onto itself move its surface, not its geometry
        self._turns_geometry = [w.rotation is not None and not self._symmetric(k, w)
                                for k, w in enumerate(self.scene_walls)]

    @property
    def gates_only(self) -> bool:
        """Whether no wall translates or turns (the walls that move only disappear at their
        ``remove_at``: between removals the geometry stays, and no wall does work)."""
        return all(w.motion is None and w.rotation is None for w in self.scene_walls)

    def steps_unchanged(self, walls, step: int, dt: float, n_max: int) -> int:
        """For gates only (``gates_only``): of the steps step + 1, step + 2, ... (step s ends at
        s dt [s], the time ``update`` is called with), how many in a row, up to ``n_max``, leave
        the geometry as it is: those before the first step whose end time reaches the
        ``remove_at`` of a gate that ``walls`` (the WallSet ``update`` writes) still has."""
        n = n_max
        for k, wall in enumerate(self.scene_walls):
            if wall.remove_at is None or walls.kind[k] == WALL_REMOVED:
                continue
            # the first s with s dt >= remove_at, in the float product update is called with
            s = max(math.ceil(wall.remove_at / dt), 0)
            while s > 0 and (s - 1) * dt >= wall.remove_at:
                s -= 1
            while s * dt < wall.remove_at:
                s += 1
            n = min(n, max(s - 1 - step, 0))
        return n

    @classmethod
    def of_scene(cls, scene, walls):
        """A WallMotion when some wall of ``scene`` moves, else None."""
        return cls(scene.walls, walls) if any(w.moves for w in scene.walls) else None

    def _symmetric(self, k: int, wall) -> bool:
        g = self.initial[k]
        omega = np.asarray(wall.rotation.omega, float)
        unit = omega / np.linalg.norm(omega)
        a = g[G_NORMAL:G_NORMAL + 3]
        if g[G_KIND] not in (WALL_PLANE, WALL_CYLINDER):
            return False
        if np.linalg.norm(np.cross(unit, a)) > _PARALLEL_TOL:
            return False
        if g[G_KIND] == WALL_PLANE:
            return True
        r = np.asarray(wall.rotation.point, float) - g[G_POINT:G_POINT + 3]
        scale = max(float(np.linalg.norm(r)), float(np.max(np.abs(g[G_POINT:G_POINT + 3]))),
                    1e-300)
        return float(np.linalg.norm(np.cross(r, a))) <= _PARALLEL_TOL * scale

    def update(self, geom: np.ndarray, walls, t: float, dt: float) -> None:
        """Write the geometry of the moving walls at time ``t`` [s] into ``geom`` (the packed
        rows the kernels read) and ``walls`` (the WallSet the monitor and the output read), and
        their surface velocities at t - dt / 2 into ``self.table``."""
        tv = t - 0.5 * dt
        for k, wall in enumerate(self.scene_walls):
            if not self.moving[k]:
                continue
            g = self.initial[k].copy()
            shift = np.zeros(3)
            row = self.table[k]
            row[:] = 0.0
            if wall.motion is not None:
                v = np.asarray(wall.motion.velocity, float)
                shift = v * _elapsed(t, wall.motion.start, wall.motion.stop)
                if _open(tv, wall.motion.start, wall.motion.stop):
                    row[M_VELOCITY:M_VELOCITY + 3] = v
            if wall.rotation is not None:
                omega = np.asarray(wall.rotation.omega, float)
                p = np.asarray(wall.rotation.point, float)
                if self._turns_geometry[k]:
                    angle = np.linalg.norm(omega) * _elapsed(t, wall.rotation.start,
                                                             wall.rotation.stop)
                    rot = _rotation_matrix(omega, angle)
                    g[G_POINT:G_POINT + 3] = p + rot @ (g[G_POINT:G_POINT + 3] - p)
                    for c in (G_NORMAL, G_AXIS1, G_AXIS2):
                        g[c:c + 3] = rot @ g[c:c + 3]
                if _open(tv, wall.rotation.start, wall.rotation.stop):
                    row[M_OMEGA:M_OMEGA + 3] = omega
                row[M_POINT:M_POINT + 3] = p + shift
            g[G_POINT:G_POINT + 3] += shift
            if wall.remove_at is not None and t >= wall.remove_at:
                g[G_KIND] = WALL_REMOVED
            geom[k] = g
            walls.kind[k] = int(g[G_KIND])
            walls.point[k] = g[G_POINT:G_POINT + 3]
            walls.normal[k] = g[G_NORMAL:G_NORMAL + 3]
            walls.axis1[k] = g[G_AXIS1:G_AXIS1 + 3]
            walls.axis2[k] = g[G_AXIS2:G_AXIS2 + 3]

    def wall_list(self, pos, radius, n_owned, geom, skin, wall_hist):
        """The wall list of pdem.core.walls.build_wall_list with the moving walls listed for
        every row (``build_moving_wall_list``)."""
        return build_moving_wall_list(pos, radius, n_owned, geom, skin, wall_hist, self.moving)


@njit(cache=True)
def build_moving_wall_list(pos, radius, n_owned, geom, skin, wall_hist, always):
    """pdem.core.walls.build_wall_list with the walls where ``always`` (n_walls,) bool is set
    listed for every row (moving walls: their distance at the build says nothing about the
    next steps). Same arguments and returns otherwise."""
    n_walls = geom.shape[0]
    start = np.zeros(n_owned + 1, np.int64)
    index = np.empty(n_owned * n_walls, np.int32)
    m = 0
    for i in range(n_owned):
        for w in range(n_walls):
            listed = always[w]
            if not listed:
                d, _, _, _ = wall_separation(pos[i, 0], pos[i, 1], pos[i, 2], geom, w)
                listed = d < radius[i] + skin
            if listed:
                index[m] = w
                m += 1
            elif wall_hist.shape[0] > 0:
                h = i * n_walls + w
                for c in range(wall_hist.shape[1]):
                    wall_hist[h, c] = 0.0
        start[i + 1] = m
    return start, index[:m].copy()


@njit(cache=True)
def moving_wall_forces(n_owned, wall_start, wall_index, pos, vel, omega, radius, mass, mat,
                       params, normal_model, tangential_model, rolling_model, dt, wall_geom,
                       wall_hist, wall_force, wall_motion):
    """pdem.core.forces.wall_forces against walls whose surfaces move (module docstring):
    the same arguments plus ``wall_motion`` (n_walls, M_COLUMNS), the surface velocities of
    ``WallMotion.table``; wall_force (entries, 6) force [N] and torque [N m] as there.
    Returns (wall_contacts, max_wall_overlap_ratio, power [W] the walls put into the rows)."""
    n_hist = wall_hist.shape[1]
    n_walls = wall_geom.shape[0]
    tangential = tangential_model != TANGENTIAL_NONE
    walton = normal_model == NORMAL_WALTON_BRAUN
    dm_col = 3 if tangential else 0
    b, uniform = wall_block(n_owned, mat, params, wall_geom, walton)
    staged = np.empty(BLOCK, np.int64)
    rows = np.empty(BLOCK, np.int64)
    surface = np.empty((BLOCK, 3))     # the wall's surface velocity at each staged contact
    wall_contacts = 0
    max_ratio = 0.0
    power = 0.0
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
            # u(q) = V + W x (q - p) at the sphere's contact point q = x - R n
            qx = pos[i, 0] - r * nx - wall_motion[w, 6]
            qy = pos[i, 1] - r * ny - wall_motion[w, 7]
            qz = pos[i, 2] - r * nz - wall_motion[w, 8]
            Wx = wall_motion[w, 3]
            Wy = wall_motion[w, 4]
            Wz = wall_motion[w, 5]
            surface[m, 0] = wall_motion[w, 0] + Wy * qz - Wz * qy
            surface[m, 1] = wall_motion[w, 1] + Wz * qx - Wx * qz
            surface[m, 2] = wall_motion[w, 2] + Wx * qy - Wy * qx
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
            stage_wall_contact(b, m, overlap, nx, ny, nz, r, mass[i], vel[i, 0] - surface[m, 0],
                               vel[i, 1] - surface[m, 1], vel[i, 2] - surface[m, 2], ox, oy, oz,
                               sx, sy, sz, dm, tangential, walton)
            staged[m] = kw
            rows[m] = i
            wall_contacts += 1
            max_ratio = max(max_ratio, overlap / r)
            m += 1
            if m == BLOCK:
                power += evaluate_wall_block(b, m, staged, rows, surface, wall_index, n_walls,
                                             omega, radius, mass, mat, params, wall_geom,
                                             wall_motion, uniform, normal_model,
                                             tangential_model, rolling_model, dt, wall_hist,
                                             wall_force)
                m = np.int64(0)
    if m > 0:
        power += evaluate_wall_block(b, m, staged, rows, surface, wall_index, n_walls,
                                     omega, radius, mass, mat, params, wall_geom, wall_motion,
                                     uniform, normal_model, tangential_model, rolling_model, dt,
                                     wall_hist, wall_force)
    return wall_contacts, max_ratio, power
