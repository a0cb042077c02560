"""Contacts with mesh walls: one contact per geometric feature, springs carried across edges.

A sphere near a triangulated surface is within its radius of several triangles at once; each
reports its closest point and the feature it lies on (face, edge or vertex:
pdem.core.triangles). The physical contacts are the local minima of the distance from the
centre over the surface (Hu, Hu, Fang & Zhang 2013, "A new algorithm for contact detection
between spherical particle and triangulated mesh boundary in discrete element method
simulations", Int. J. Numer. Meth. Eng. 94, 787-804: face contacts always count, an edge or
vertex contact only when no triangle containing that edge or vertex touches the sphere in a
better way). The squared distance is convex on each triangle, so a point Q on an edge or
vertex is a local minimum over the surface exactly when every triangle containing that edge
or vertex has Q as its own closest point. Rule used here, per particle: the contact of a
touching triangle T with feature f (distance d) is dropped when another touching triangle T'
contains f's vertices and ranks higher by (feature dimension: face 2, edge 1, vertex 0; then
smaller distance; then smaller row index). With exact arithmetic a T' containing f and
reporting another feature is strictly closer, and T' reporting the same feature is the same
point (the tie goes to the lower row, so a shared edge or vertex counts once); with rounding,
of two triangles that disagree about a point near their shared edge exactly one keeps it.
Triangles never share vertices across meshes, so meshes (and other walls) never suppress each
other: a sphere in a concave corner of a mesh keeps one face contact per face.

History: each (particle, triangle) has the slot of any wall (pdem.core.forces). A contact
that starts on triangle T (its slot all zero) while a triangle sharing a vertex with T loses
its contact this step (its slot non-zero) takes that slot's history, which is then zeroed:
a sphere rolling across the edge between two triangles of one plane keeps its tangential
spring (and delta_max, rolling spring), so it moves as on the plane itself.

Triangles are listed per particle like any wall (pdem.core.walls.build_wall_list: every wall
row within radius + skin at the rebuild), which costs n_owned x n_rows distance tests per
rebuild: pdem.scene.meshes limits a scene to MAX_MESH_TRIANGLES triangles.
"""
from __future__ import annotations

import numpy as np
from numba import njit

from pdem.core.contact_params import BLOCK, NORMAL_WALTON_BRAUN, TANGENTIAL_NONE
from pdem.core.forces import evaluate_wall_block, stage_wall_contact, wall_block
from pdem.core.triangles import (FEATURE_EDGE_AB, FEATURE_EDGE_BC, FEATURE_FACE,
                                 FEATURE_VERTEX_A, triangle_closest, triangle_frames)
from pdem.core.walls import (G_AXIS1, G_AXIS2, G_COLUMNS, G_KIND, G_NORMAL, G_POINT, G_VERTEX,
                             WALL_TRIANGLE, wall_separation)


@njit(cache=True, inline="always")
def _feature_vertices(geom, w, f):
    """(dimension, first vertex number, second vertex number or -1) of feature f of
    triangle row w."""
    if f == FEATURE_FACE:
        return 2, -1.0, -1.0
    if f < FEATURE_EDGE_AB:
        return 0, geom[w, G_VERTEX + f - FEATURE_VERTEX_A], -1.0
    if f == FEATURE_EDGE_AB:
        return 1, geom[w, G_VERTEX], geom[w, G_VERTEX + 1]
    if f == FEATURE_EDGE_BC:
        return 1, geom[w, G_VERTEX + 1], geom[w, G_VERTEX + 2]
    return 1, geom[w, G_VERTEX + 2], geom[w, G_VERTEX]      # FEATURE_EDGE_CA


@njit(cache=True, inline="always")
def _has_vertex(geom, w, v):
    return geom[w, G_VERTEX] == v or geom[w, G_VERTEX + 1] == v or geom[w, G_VERTEX + 2] == v


@njit(cache=True, inline="always")
def _share_vertex(geom, a, b):
    return (_has_vertex(geom, b, geom[a, G_VERTEX]) or _has_vertex(geom, b, geom[a, G_VERTEX + 1])
            or _has_vertex(geom, b, geom[a, G_VERTEX + 2]))


@njit(cache=True)
def mesh_contacts(i, k0, k1, wall_index, pos, r, geom, sep, feature, valid):
    """Separations and the contacts that count for owned row i (module docstring).

    Entries k0 .. k1 of the wall list; sep (k, 4) gets (d, nx, ny, nz), feature (k,) the
    triangle feature (-1 for other walls), valid (k,) whether the entry gives a contact (d < R
    and, for a triangle, not dropped by the rule)."""
    for a in range(k1 - k0):
        w = wall_index[k0 + a]
        if geom[w, G_KIND] == WALL_TRIANGLE:
            d, nx, ny, nz, f = triangle_closest(
                pos[i, 0] - geom[w, G_POINT], pos[i, 1] - geom[w, G_POINT + 1],
                pos[i, 2] - geom[w, G_POINT + 2], geom[w, G_AXIS1], geom[w, G_AXIS1 + 1],
                geom[w, G_AXIS1 + 2], geom[w, G_AXIS2], geom[w, G_AXIS2 + 1],
                geom[w, G_AXIS2 + 2], geom[w, G_NORMAL], geom[w, G_NORMAL + 1],
                geom[w, G_NORMAL + 2])
        else:
            d, nx, ny, nz = wall_separation(pos[i, 0], pos[i, 1], pos[i, 2], geom, w)
            f = -1
        sep[a, 0] = d
        sep[a, 1] = nx
        sep[a, 2] = ny
        sep[a, 3] = nz
        feature[a] = f
        valid[a] = d < r
    for a in range(k1 - k0):
        if not valid[a] or feature[a] <= FEATURE_FACE:
            continue
        wa = wall_index[k0 + a]
        dim, v1, v2 = _feature_vertices(geom, wa, feature[a])
        for b in range(k1 - k0):
            wb = wall_index[k0 + b]
            if b == a or feature[b] < 0 or not sep[b, 0] < r:
                continue
            if not (_has_vertex(geom, wb, v1) and (v2 < 0.0 or _has_vertex(geom, wb, v2))):
                continue
            dim_b = _feature_vertices(geom, wb, feature[b])[0]
            if dim_b > dim or (dim_b == dim and (sep[b, 0] < sep[a, 0] or (
                    sep[b, 0] == sep[a, 0] and wb < wa))):
                valid[a] = False
                break


@njit(cache=True)
def _carry_history(i, k0, k1, wall_index, geom, n_walls, valid, feature, wall_hist, used):
    """Move the springs of triangles that lost their contact to the neighbouring triangles
    that gained one (module docstring); the other slots without a contact are zeroed."""
    n_hist = wall_hist.shape[1]
    for a in range(k1 - k0):
        used[a] = False
    for a in range(k1 - k0):
        if not valid[a] or feature[a] < 0:
            continue
        wa = wall_index[k0 + a]
        ha = i * n_walls + wa
        fresh = True
        for c in range(n_hist):
            if wall_hist[ha, c] != 0.0:
                fresh = False
        if not fresh:
            continue
        for b in range(k1 - k0):
            if valid[b] or used[b] or feature[b] < 0:
                continue
            wb = wall_index[k0 + b]
            hb = i * n_walls + wb
            held = False
            for c in range(n_hist):
                if wall_hist[hb, c] != 0.0:
                    held = True
            if held and _share_vertex(geom, wa, wb):
                for c in range(n_hist):
                    wall_hist[ha, c] = wall_hist[hb, c]
                used[b] = True
                break


@njit(cache=True)
def mesh_wall_forces(n_owned, wall_start, wall_index, pos, vel, omega, radius, mass, mat,
                     params, normal_model, tangential_model, rolling_model, dt, wall_geom,
                     wall_hist, wall_force):
    """pdem.core.forces.wall_forces for a scene with mesh walls: the same arguments, returns
    and contact law; of the touching triangles only those ``mesh_contacts`` keeps give a
    contact, and springs follow a contact from triangle to triangle (``_carry_history``).
    wall_force (entries, 6): force [N] and torque [N m] per listed wall, zero without contact.
    """
    n_hist = wall_hist.shape[1]
    n_walls = wall_geom.shape[0]
    tangential = tangential_model != TANGENTIAL_NONE
    walton = normal_model == NORMAL_WALTON_BRAUN
    dm_col = 3 if tangential else 0
    b, uniform = wall_block(n_owned, mat, params, wall_geom, walton)
    staged = np.empty(BLOCK, np.int64)
    rows = np.empty(BLOCK, np.int64)
    at_rest = np.zeros((0, 3))     # no surface velocities: mesh walls do not move
    sep = np.empty((n_walls, 4))
    feature = np.empty(n_walls, np.int64)
    valid = np.empty(n_walls, np.bool_)
    used = np.empty(n_walls, np.bool_)
    wall_contacts = 0
    max_ratio = 0.0
    m = np.int64(0)
    for i in range(n_owned):
        r = radius[i]
        k0 = wall_start[i]
        k1 = wall_start[i + 1]
        mesh_contacts(i, k0, k1, wall_index, pos, r, wall_geom, sep, feature, valid)
        if n_hist > 0:
            _carry_history(i, k0, k1, wall_index, wall_geom, n_walls, valid, feature,
                           wall_hist, used)
        for kw in range(k0, k1):
            a = kw - k0
            w = wall_index[kw]
            if not valid[a]:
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
            overlap = r - sep[a, 0]
            stage_wall_contact(b, m, overlap, sep[a, 1], sep[a, 2], sep[a, 3], r, mass[i],
                               vel[i, 0], vel[i, 1], vel[i, 2], ox, oy, oz, sx, sy, sz, dm,
                               tangential, walton)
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
def _mesh_distances(pos, geom):
    out = np.full(pos.shape[0], np.inf)
    for i in range(pos.shape[0]):
        for w in range(geom.shape[0]):
            out[i] = min(out[i], wall_separation(pos[i, 0], pos[i, 1], pos[i, 2], geom, w)[0])
    return out


def mesh_distances(vertices, triangles, pos: np.ndarray) -> np.ndarray:
    """Distance [m] of each centre ``pos`` (n, 3) from the nearest of the ``triangles``
    (n_t, 3) of ``vertices`` (n_v, 3) [m] (for the start-up checks)."""
    return _mesh_distances(np.ascontiguousarray(pos, dtype=np.float64).reshape(-1, 3),
                           triangle_geometry(vertices, triangles))


def triangle_geometry(vertices, triangles) -> np.ndarray:
    """Packed geometry rows (n_t, G_COLUMNS) of one mesh's triangles (vertex numbers from 0)."""
    g = np.zeros((len(triangles), G_COLUMNS))
    g[:, G_KIND] = WALL_TRIANGLE
    a, ab, ac, n = triangle_frames(vertices, triangles)
    g[:, G_POINT:G_POINT + 3] = a
    g[:, G_AXIS1:G_AXIS1 + 3] = ab
    g[:, G_AXIS2:G_AXIS2 + 3] = ac
    g[:, G_NORMAL:G_NORMAL + 3] = n
    g[:, G_VERTEX:G_VERTEX + 3] = triangles
    return g
