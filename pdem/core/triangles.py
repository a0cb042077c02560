"""The point of a triangle closest to a sphere centre, and which feature of the triangle it is on.

Ericson 2005, Real-Time Collision Detection, sec. 5.1.5 (ClosestPtPointTriangle): with
ab = B - A, ac = C - A and ap = P - A, the dot products d1 = ab.ap, d2 = ac.ap (and the same
from B and C) decide which Voronoi region of the triangle P lies in: a vertex, an edge (the
point's projection on it, parameter v = d1 / (d1 - d3) ...) or the face (barycentric
coordinates from the signed areas va, vb, vc). The feature code says which (FEATURE_*); the
contact rules of pdem.core.mesh_walls keep one contact per feature of a mesh.

On the face the distance is |ap . n| and the contact normal +-n (n the unit normal of the
triangle), without the rounding of the subtraction P - Q, so that a sphere on a triangulated
plane feels the same force as on the plane itself up to the rounding of the plane's point.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

FEATURE_FACE = 0
FEATURE_VERTEX_A = 1
FEATURE_VERTEX_B = 2
FEATURE_VERTEX_C = 3
FEATURE_EDGE_AB = 4
FEATURE_EDGE_BC = 5
FEATURE_EDGE_CA = 6


@njit(cache=True, inline="always")
def _towards(px, py, pz, qx, qy, qz, nx, ny, nz):
    """Distance |P - Q| [m] and the unit vector from Q to P (the triangle normal n when P is on
    the triangle)."""
    dx = px - qx
    dy = py - qy
    dz = pz - qz
    d = math.sqrt(dx * dx + dy * dy + dz * dz)
    if d > 0.0:
        return d, dx / d, dy / d, dz / d
    return 0.0, nx, ny, nz


@njit(cache=True, inline="always")
def triangle_closest(apx, apy, apz, abx, aby, abz, acx, acy, acz, nx, ny, nz):
    """Closest point of the triangle (A, A + ab, A + ac) to P, ap = P - A [m] (module docstring).

    n: the unit normal of the triangle (ab x ac / |ab x ac|). Returns (d, ux, uy, uz, feature):
    the distance [m], the unit contact normal from the closest point to P and FEATURE_*.
    """
    d1 = abx * apx + aby * apy + abz * apz
    d2 = acx * apx + acy * apy + acz * apz
    if d1 <= 0.0 and d2 <= 0.0:
        d, ux, uy, uz = _towards(apx, apy, apz, 0.0, 0.0, 0.0, nx, ny, nz)
        return d, ux, uy, uz, FEATURE_VERTEX_A
    bpx = apx - abx
    bpy = apy - aby
    bpz = apz - abz
    d3 = abx * bpx + aby * bpy + abz * bpz
    d4 = acx * bpx + acy * bpy + acz * bpz
    if d3 >= 0.0 and d4 <= d3:
        d, ux, uy, uz = _towards(apx, apy, apz, abx, aby, abz, nx, ny, nz)
        return d, ux, uy, uz, FEATURE_VERTEX_B
    vc = d1 * d4 - d3 * d2
    if vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:
        v = d1 / (d1 - d3)
        d, ux, uy, uz = _towards(apx, apy, apz, v * abx, v * aby, v * abz, nx, ny, nz)
        return d, ux, uy, uz, FEATURE_EDGE_AB
    cpx = apx - acx
    cpy = apy - acy
    cpz = apz - acz
    d5 = abx * cpx + aby * cpy + abz * cpz
    d6 = acx * cpx + acy * cpy + acz * cpz
    if d6 >= 0.0 and d5 <= d6:
        d, ux, uy, uz = _towards(apx, apy, apz, acx, acy, acz, nx, ny, nz)
        return d, ux, uy, uz, FEATURE_VERTEX_C
    vb = d5 * d2 - d1 * d6
    if vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:
        w = d2 / (d2 - d6)
        d, ux, uy, uz = _towards(apx, apy, apz, w * acx, w * acy, w * acz, nx, ny, nz)
        return d, ux, uy, uz, FEATURE_EDGE_CA
    va = d3 * d6 - d5 * d4
    if va <= 0.0 and (d4 - d3) >= 0.0 and (d5 - d6) >= 0.0:
        w = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        qx = abx + w * (acx - abx)
        qy = aby + w * (acy - aby)
        qz = abz + w * (acz - abz)
        d, ux, uy, uz = _towards(apx, apy, apz, qx, qy, qz, nx, ny, nz)
        return d, ux, uy, uz, FEATURE_EDGE_BC
    s = apx * nx + apy * ny + apz * nz
    if s < 0.0:
        return -s, -nx, -ny, -nz, FEATURE_FACE
    return s, nx, ny, nz, FEATURE_FACE


def triangle_frames(vertices, triangles):
    """(A, B - A, C - A, unit normal), each (n_t, 3), of the triangles (n_t, 3) of vertex rows
    of ``vertices`` (n_v, 3) [m]: the triangle rows of the geometry (WallSet docstring)."""
    a = vertices[triangles[:, 0]]
    ab = vertices[triangles[:, 1]] - a
    ac = vertices[triangles[:, 2]] - a
    cross = np.cross(ab, ac)
    return a, ab, ac, cross / np.linalg.norm(cross, axis=1)[:, None]
