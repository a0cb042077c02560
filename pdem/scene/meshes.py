"""Mesh walls: the ``kind = "mesh"`` table of ``[[walls]]`` and the triangles of its file.

``file`` (required) names a surface mesh that meshio reads (STL, OBJ, VTK/VTU, Gmsh, ...;
meshio.read guesses the format from the extension), relative to the scene file's folder;
its ``triangle`` cells are the wall (``quad`` cells are split into two triangles along the
diagonal from their first vertex; other cells, such as a Gmsh file's lines or tetrahedra, are
ignored). The file's coordinates x_f become x = T + R (s x_f): ``scale`` s > 0 (default 1; a
CAD file in millimetres takes 0.001), ``rotate`` = [a_x, a_y, a_z] [deg] (default none; R =
R_z(a_z) R_y(a_y) R_x(a_x), turns about the fixed x, then y, then z axes) and ``translate``
T [m] (default none).

A mesh is refused, with the file and the element named, when meshio cannot read it, when it
has no triangle, more than MAX_MESH_TRIANGLES triangles in the scene, a coordinate that is
not finite, a degenerate triangle (repeated vertex, or twice its area below 1e-10 of its
longest edge squared: no normal) or an edge shared by more than two triangles (not
manifold: the contact rules of pdem.core.mesh_walls follow a surface through each edge).
"""
from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

from pdem.scene.parse_files import resolve_packing_path
from pdem.scene.reader import _Reader, _interval
from pdem.scene.types import MAX_LENGTH, SceneError, Wall

MESH_KEYS = ("kind", "file", "material", "name", "scale", "rotate", "translate")
# all meshes of a scene together: every particle keeps a contact history slot per triangle
# (pdem.core.mesh_walls), n_particles x n_triangles x history width doubles
MAX_MESH_TRIANGLES = 4096
_DEGENERATE = 1e-10
_SCALE = _interval(1e-12, 1e12, True, True)


def parse_mesh(r: _Reader, t: dict, path: str, material: str, name: str) -> Wall:
    """A ``kind = "mesh"`` table (module docstring); the file is read and checked here."""
    file = r.string(t, "file", f"{path}.file")
    if not file.strip():
        raise r.fail(f"{path}.file", "must name a mesh file", file)
    where = resolve_packing_path(r.file, file)
    if not where.is_file():
        raise r.fail(f"{path}.file", f"{where}: no such file", file)
    if name:
        raise r.fail(f"{path}.name", "mesh walls take no name yet (the load columns of a "
                     "named wall are not summed over a mesh's triangles)", name)
    scale = r.number(t, "scale", f"{path}.scale", 1.0, check=_SCALE)
    rotate = r.vec3(t, "rotate", f"{path}.rotate", (0.0, 0.0, 0.0), limit=360.0, unit="deg")
    translate = r.vec3(t, "translate", f"{path}.translate", (0.0, 0.0, 0.0))
    wall = Wall(kind="mesh", material=material, file=file, scale=float(scale),
                rotate=tuple(float(a) for a in rotate),
                translate=tuple(float(c) for c in translate))
    mesh_triangles(r.file, wall, path)
    return wall


def rotation_matrix(angles_deg) -> np.ndarray:
    """R = R_z(a_z) R_y(a_y) R_x(a_x) for ``angles_deg`` = (a_x, a_y, a_z) [deg]: turns about
    the fixed x, y, z axes in that order (right-handed; e.g. Goldstein, Poole & Safko 2002,
    Classical Mechanics, 3rd ed., sec. 4.4)."""
    ax, ay, az = (math.radians(a) for a in angles_deg)
    rx = np.array([[1, 0, 0], [0, math.cos(ax), -math.sin(ax)], [0, math.sin(ax), math.cos(ax)]])
    ry = np.array([[math.cos(ay), 0, math.sin(ay)], [0, 1, 0], [-math.sin(ay), 0, math.cos(ay)]])
    rz = np.array([[math.cos(az), -math.sin(az), 0], [math.sin(az), math.cos(az), 0], [0, 0, 1]])
    return rz @ ry @ rx


def mesh_triangles(scene_source: str, wall: Wall, path: str = "walls[?]"):
    """(vertices (n_v, 3) float64 [m], triangles (n_t, 3) int64) of the mesh wall ``wall``,
    placed (scale, rotate, translate) and checked (module docstring); only the vertices the
    triangles use, in the file's order. A bad mesh raises SceneError naming ``path``, the file
    and the element."""
    where = resolve_packing_path(scene_source, wall.file)
    try:
        stat = where.stat()
    except OSError as err:
        raise SceneError(f"{scene_source}: {path}.file = \"{wall.file}\": {where}: {err}") from None
    points, tris = _read(str(where), stat.st_mtime_ns, stat.st_size)
    label = f'{scene_source}: {path}.file = "{wall.file}" ({where})'
    if len(tris) == 0:
        raise SceneError(f"{label}: the mesh has no triangle (or quad) cells; a mesh wall "
                         "needs a surface mesh")
    if len(tris) > MAX_MESH_TRIANGLES:
        raise SceneError(f"{label}: {len(tris)} triangles, more than the {MAX_MESH_TRIANGLES} "
                         "pdem's mesh walls take (every particle keeps a contact slot per "
                         "triangle); coarsen the mesh")
    used, tris = np.unique(tris, return_inverse=True)
    tris = tris.reshape(-1, 3)
    pts = points[used]
    bad = np.flatnonzero(~np.all(np.isfinite(pts), axis=1))
    if bad.size:
        raise SceneError(f"{label}: vertex {int(used[bad[0]])} has a coordinate that is not "
                         f"finite: {pts[bad[0]].tolist()}")
    pts = pts * wall.scale
    pts = pts @ rotation_matrix(wall.rotate).T + np.asarray(wall.translate, float)
    if not np.all(np.abs(pts) <= MAX_LENGTH):
        k = int(np.argmax(np.max(np.abs(pts), axis=1)))
        raise SceneError(f"{label}: vertex {int(used[k])} lies at {pts[k].tolist()} after "
                         f"scale, rotate and translate, beyond {MAX_LENGTH:g} m")
    a, b, c = pts[tris[:, 0]], pts[tris[:, 1]], pts[tris[:, 2]]
    twice_area = np.linalg.norm(np.cross(b - a, c - a), axis=1)
    longest = np.max(np.stack([np.sum((b - a) ** 2, 1), np.sum((c - b) ** 2, 1),
                               np.sum((a - c) ** 2, 1)]), axis=0)
    bad = np.flatnonzero(~(twice_area > _DEGENERATE * longest))
    if bad.size:
        k = int(bad[0])
        raise SceneError(f"{label}: triangle {k} (vertices {used[tris[k]].tolist()}) is "
                         f"degenerate (area {0.5 * twice_area[k]:.3g} m^2): it has no normal; "
                         "remove it from the mesh")
    edges = np.sort(np.concatenate([tris[:, [0, 1]], tris[:, [1, 2]], tris[:, [2, 0]]]), axis=1)
    uniq, inverse, counts = np.unique(edges, axis=0, return_inverse=True, return_counts=True)
    over = np.flatnonzero(counts > 2)
    if over.size:
        e = int(over[0])
        owners = sorted({int(k) % len(tris) for k in np.flatnonzero(inverse.ravel() == e)})
        raise SceneError(f"{label}: the edge between vertices {used[uniq[e]].tolist()} is "
                         f"shared by {int(counts[e])} triangles ({owners}): the mesh is not "
                         "manifold; a mesh wall needs at most two triangles per edge")
    return np.ascontiguousarray(pts), np.ascontiguousarray(tris, dtype=np.int64)


@lru_cache(maxsize=8)
def _read(where: str, mtime_ns: int, size: int):
    """(points (n, 3), triangles (k, 3) int64) of the file: its triangle cells, then its quads
    split in two; meshio's own error becomes a SceneError. Cached by path, modification time
    and size: a scene's mesh is read at parsing, by the model and by the start-up checks."""
    import meshio
    try:
        mesh = meshio.read(where)
    except Exception as err:      # meshio raises ReadError, ValueError, KeyError, ... by format
        raise SceneError(f"{where}: meshio cannot read this mesh file: "
                         f"{type(err).__name__}: {err}") from None
    points = np.asarray(mesh.points, float)
    if points.ndim != 2 or points.shape[1] not in (2, 3):
        raise SceneError(f"{where}: the mesh's points have shape {points.shape}; expected "
                         "(n, 3) coordinates")
    if points.shape[1] == 2:
        points = np.column_stack([points, np.zeros(len(points))])
    tris = [np.asarray(c.data, np.int64) for c in mesh.cells if c.type == "triangle"]
    for c in mesh.cells:
        if c.type == "quad":
            q = np.asarray(c.data, np.int64)
            tris += [q[:, [0, 1, 2]], q[:, [0, 2, 3]]]
    tris = np.concatenate(tris) if tris else np.zeros((0, 3), np.int64)
    if len(tris) and (tris.min() < 0 or tris.max() >= len(points)):
        raise SceneError(f"{where}: a cell names a point that does not exist")
    return points, tris


def scene_meshes(scene) -> dict:
    """{wall index: (vertices, triangles)} of the scene's mesh walls (``mesh_triangles``)."""
    return {w: mesh_triangles(scene.source, wall, f"walls[{w}]")
            for w, wall in enumerate(scene.walls) if wall.kind == "mesh"}


