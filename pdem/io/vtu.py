"""Per-frame VTU particle output with a ParaView ``.pvd`` time index, and wall geometry as VTU.

:class:`VtuParticleWriter` writes ``<basename>_<step:06d>.vtu`` (meshio,
``vertex`` cells, one per particle, point_data = the given fields) and
rewrites ``<basename>.pvd`` atomically after each frame. Frame files are
also written atomically (temporary name + :func:`os.replace`).

0-particle frames are written as VTU files with 0 points and 0 cells; VTK /
ParaView read them fine, but meshio 5.3 cannot read a 0-point VTU back
(it raises while decoding the empty arrays), so use VTK to inspect those.

:class:`VtuContactWriter` writes contact frames the same way (``contacts_<step:06d>.vtu``,
``contacts.pvd``): one ``line`` cell (VTK_LINE) per contact with two points of its own, the
contact's quantities as cell data, so ParaView draws force chains directly.

:func:`write_walls_vtu` writes plane walls clipped to the domain box and
rectangle walls as polygon cells with a ``wall_index`` cell array.
"""

from __future__ import annotations

import re
import warnings
import xml.etree.ElementTree as ET
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

from pdem.io._common import Writer, atomic_replace, atomic_write_text, check_fields

CYLINDER_SEGMENTS = 48     # quads around a cylinder wall in the VTU

__all__ = [
    "VtuParticleWriter",
    "VtuContactWriter",
    "VtuWallWriter",
    "cylinder_quads",
    "write_walls_vtu",
    "clip_plane_to_box",
    "rectangle_vertices",
    "polygon_area",
    "read_pvd",
]


def _meshio():
    try:
        import meshio
    except ImportError as exc:  # pragma: no cover - meshio is a hard dependency
        raise RuntimeError("VTU output needs the 'meshio' package (pip install meshio)") from exc
    return meshio


def _atomic_meshio_write(path: Path, mesh) -> None:
    """Write a meshio mesh to ``path`` (VTU) through a temporary file and :func:`os.replace`."""
    meshio = _meshio()
    with atomic_replace(path) as tmp:
        meshio.write(tmp, mesh, file_format="vtu")


def read_pvd(path: Path) -> list[tuple[float, str]]:
    """Parse a ParaView ``.pvd`` collection and return ``[(timestep [s], file), ...]`` in file order."""
    root = ET.parse(path).getroot()
    return [(float(ds.get("timestep")), ds.get("file")) for ds in root.iter("DataSet")]


class _VtuSeries(Writer):
    """One VTU file per frame, ``<basename>_<step:06d>.vtu``, and their ``<basename>.pvd`` time
    index (a ParaView Collection), rewritten atomically after each frame; restart handling as
    described for :class:`VtuParticleWriter`."""

    def __init__(self, out_dir: Path, basename: str, append_after_time: float | None = None):
        self.out_dir = Path(out_dir)
        self.out_dir.mkdir(parents=True, exist_ok=True)
        self.basename = basename
        self.pvd_path = self.out_dir / f"{basename}.pvd"
        self._entries: list[tuple[float, str]] = []  # (time, file name relative to out_dir)
        pattern = re.compile(re.escape(basename) + r"_\d+\.vtu")
        if append_after_time is None or not self.pvd_path.exists():
            if self.pvd_path.exists():
                self.pvd_path.unlink()
            for p in self.out_dir.iterdir():
                if pattern.fullmatch(p.name):
                    p.unlink()
        else:
            t_cut = float(append_after_time)
            for t, fname in read_pvd(self.pvd_path):
                if t < t_cut:
                    self._entries.append((t, fname))
                else:
                    p = self.out_dir / fname
                    if p.exists():
                        p.unlink()
            self._write_index()

    @property
    def frames(self) -> list[tuple[float, str]]:
        """``[(time [s], vtu file name), ...]`` currently listed in the ``.pvd``."""
        return list(self._entries)

    def frame_path(self, step: int) -> Path:
        """Path of the VTU file for ``step``."""
        return self.out_dir / f"{self.basename}_{int(step):06d}.vtu"

    def _write_mesh(self, step: int, time: float, mesh) -> None:
        """Write ``mesh`` as the frame of ``step`` at ``time`` [s] and list it in the index."""
        path = self.frame_path(step)
        _atomic_meshio_write(path, mesh)
        self._entries = [e for e in self._entries if e[1] != path.name]
        self._entries.append((float(time), path.name))
        self._write_index()

    def _write_index(self) -> None:
        lines = [
            '<?xml version="1.0"?>\n',
            '<VTKFile type="Collection" version="0.1" byte_order="LittleEndian">\n',
            "  <Collection>\n",
        ]
        for t, fname in self._entries:
            lines.append(f'    <DataSet timestep="{t!r}" group="" part="0" file={quoteattr(fname)}/>\n')
        lines += ["  </Collection>\n", "</VTKFile>\n"]
        atomic_write_text(self.pvd_path, "".join(lines))


class VtuParticleWriter(_VtuSeries):
    """Write one VTU file per frame plus a ``.pvd`` time index (ParaView Collection).

    Parameters
    ----------
    out_dir : Path
        Output directory (created if missing).
    basename : str
        Frames are ``<basename>_<step:06d>.vtu``, the index ``<basename>.pvd``.
    append_after_time : float or None
        ``None`` (default): start fresh, deleting an existing ``.pvd`` and all
        ``<basename>_<digits>.vtu`` files. A float ``t`` [s]: restart mode; keep
        the entries of an existing ``.pvd`` with timestep < ``t``, delete the
        frame files of the others, and continue appending.
    """

    def __init__(self, out_dir: Path, basename: str = "particles", append_after_time: float | None = None):
        super().__init__(out_dir, basename, append_after_time)

    def write_frame(self, step: int, time: float, fields: dict[str, np.ndarray]) -> None:
        """Write ``<basename>_<step>.vtu`` (vertex cells, point_data = fields) and rewrite the ``.pvd``.

        ``fields`` must hold ``position`` (n, 3) [m]; all other entries are
        point data of shape (n,) or (n, k) with dtypes kept (e.g. ``id``
        int64, ``type`` int32, ``radius`` [m], ``v`` (n, 3) [m/s]).
        Writing a step again replaces its file and index entry.
        """
        meshio = _meshio()
        n, arrays = check_fields(fields)
        points = arrays.pop("position")
        cells = [("vertex", np.arange(n, dtype=np.int64).reshape(n, 1))]
        self._write_mesh(step, time, meshio.Mesh(points, cells, point_data=arrays))


class VtuContactWriter(_VtuSeries):
    """Contact frames: ``contacts_<step:06d>.vtu`` plus ``contacts.pvd``, one VTK_LINE cell per
    contact between its two ends (two points of its own each, so a frame needs no other file),
    the contact's quantities as cell data. ``append_after_time``: as for
    :class:`VtuParticleWriter`."""

    def __init__(self, out_dir: Path, basename: str = "contacts", append_after_time: float | None = None):
        super().__init__(out_dir, basename, append_after_time)

    def write_frame(self, step: int, time: float, end_a: np.ndarray, end_b: np.ndarray,
                    cell_fields: dict[str, np.ndarray]) -> None:
        """Write the frame of ``step``: k lines from ``end_a`` (k, 3) to ``end_b`` (k, 3) [m]
        (points 2 j and 2 j + 1 of line j); ``cell_fields``: arrays of shape (k,) or (k, c)
        (dtypes kept), the cell data."""
        meshio = _meshio()
        a = np.asarray(end_a, float).reshape(-1, 3)
        b = np.asarray(end_b, float).reshape(-1, 3)
        k = len(a)
        if b.shape != a.shape:
            raise ValueError(f"end_b has shape {b.shape}, expected {a.shape}")
        points = np.empty((2 * k, 3))
        points[0::2] = a
        points[1::2] = b
        cells = [("line", np.arange(2 * k, dtype=np.int64).reshape(k, 2))]
        data = {}
        for name, arr in cell_fields.items():
            v = np.ascontiguousarray(arr)
            if v.ndim not in (1, 2) or v.shape[0] != k:
                raise ValueError(f"cell field {name!r} must have shape ({k},) or ({k}, c), "
                                 f"got {v.shape}")
            data[name] = [v]
        self._write_mesh(step, time, meshio.Mesh(points, cells, cell_data=data))


# --------------------------------------------------------------------- walls
_BOX_EDGES = [
    (0, 1), (2, 3), (4, 5), (6, 7),  # along x
    (0, 2), (1, 3), (4, 6), (5, 7),  # along y
    (0, 4), (1, 5), (2, 6), (3, 7),  # along z
]


def _box_corners(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """The 8 corners of the box, corner i has bit 0/1/2 selecting hi in x/y/z; shape (8, 3)."""
    c = np.empty((8, 3))
    for i in range(8):
        c[i] = [hi[d] if (i >> d) & 1 else lo[d] for d in range(3)]
    return c


def _plane_basis(normal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors (u, v) with (u, v, normal) a right-handed orthonormal frame."""
    nrm = normal / np.linalg.norm(normal)
    helper = np.eye(3)[np.argmin(np.abs(nrm))]
    u = np.cross(helper, nrm)
    u /= np.linalg.norm(u)
    v = np.cross(nrm, u)
    return u, v


def clip_plane_to_box(point, normal, domain_lo, domain_hi) -> np.ndarray:
    """Polygon where the plane through ``point`` with ``normal`` cuts the box [lo, hi].

    Returns the intersection polygon's vertices, shape (k, 3) [m] with
    3 <= k <= 6, ordered counter-clockwise when viewed against ``normal``
    (so the polygon's right-hand normal equals ``normal``). Works for any
    orientation, including planes through box corners/edges and planes
    containing a box face. Returns an empty (0, 3) array if the plane misses
    the box or only touches it in a point or an edge.
    """
    p0 = np.asarray(point, dtype=float).reshape(3)
    nrm = np.asarray(normal, dtype=float).reshape(3)
    lo = np.asarray(domain_lo, dtype=float).reshape(3)
    hi = np.asarray(domain_hi, dtype=float).reshape(3)
    nlen = np.linalg.norm(nrm)
    if not nlen > 0:
        raise ValueError("plane normal must be non-zero")
    if np.any(hi <= lo):
        raise ValueError("domain_hi must exceed domain_lo in every dimension")
    nrm = nrm / nlen
    corners = _box_corners(lo, hi)
    d = (corners - p0) @ nrm  # signed distances [m]
    tol = 1e-12 * float(np.linalg.norm(hi - lo))
    d[np.abs(d) <= tol] = 0.0
    pts = [corners[i] for i in range(8) if d[i] == 0.0]
    for a, b in _BOX_EDGES:
        if d[a] * d[b] < 0.0:
            s = d[a] / (d[a] - d[b])
            pts.append(corners[a] + s * (corners[b] - corners[a]))
    if len(pts) < 3:
        return np.zeros((0, 3))
    pts = np.array(pts)
    # deduplicate (within tolerance)
    uniq: list[np.ndarray] = []
    for q in pts:
        if all(np.linalg.norm(q - r) > 1e3 * tol for r in uniq):
            uniq.append(q)
    if len(uniq) < 3:
        return np.zeros((0, 3))
    pts = np.array(uniq)
    u, v = _plane_basis(nrm)
    c = pts.mean(axis=0)
    ang = np.arctan2((pts - c) @ v, (pts - c) @ u)
    poly = pts[np.argsort(ang)]
    if polygon_area(poly) <= tol * tol:
        return np.zeros((0, 3))
    return poly


def rectangle_vertices(corner, edge1, edge2) -> np.ndarray:
    """The 4 vertices (4, 3) [m] of the parallelogram corner, corner+e1, corner+e1+e2, corner+e2."""
    c = np.asarray(corner, dtype=float).reshape(3)
    e1 = np.asarray(edge1, dtype=float).reshape(3)
    e2 = np.asarray(edge2, dtype=float).reshape(3)
    return np.array([c, c + e1, c + e1 + e2, c + e2])


def polygon_area(vertices) -> float:
    """Area [m^2] of a planar polygon with ordered vertices of shape (k, 3)."""
    p = np.asarray(vertices, dtype=float)
    if len(p) < 3:
        return 0.0
    s = np.zeros(3)
    for i in range(len(p)):
        s += np.cross(p[i], p[(i + 1) % len(p)])
    return 0.5 * float(np.linalg.norm(s))


def cylinder_quads(end1, end2, radius, segments: int = CYLINDER_SEGMENTS) -> list[np.ndarray]:
    """The lateral surface of the cylinder from ``end1`` to ``end2`` [m] with ``radius`` [m] as
    ``segments`` quads (4, 3), each ordered so that its right-hand normal points outwards."""
    p = np.asarray(end1, float).reshape(3)
    axis = np.asarray(end2, float).reshape(3) - p
    u, v = _plane_basis(axis)
    angles = np.linspace(0.0, 2.0 * np.pi, segments + 1)
    ring = [radius * (np.cos(a) * u + np.sin(a) * v) for a in angles]
    return [np.array([p + ring[k], p + ring[k + 1], p + axis + ring[k + 1], p + axis + ring[k]])
            for k in range(segments)]


def write_walls_vtu(path: Path, walls: list[dict], domain_lo, domain_hi) -> list[np.ndarray]:
    """Write wall geometry as one VTU of polygon cells with a ``wall_index`` cell array.

    ``walls`` is a list of dicts, either ``{"kind": "plane", "point": (3,),
    "normal": (3,), ...}`` (clipped to the box [domain_lo, domain_hi], see
    :func:`clip_plane_to_box`) or ``{"kind": "rectangle", "corner": (3,),
    "edge1": (3,), "edge2": (3,), ...}`` (a quad); other keys such as
    ``name``/``material`` are ignored; ``{"kind": "cylinder", "end1", "end2",
    "radius"}`` gives CYLINDER_SEGMENTS quads (:func:`cylinder_quads`) and
    ``{"kind": "removed"}`` (a wall gone from the scene) nothing; ``{"kind": "mesh",
    "points": (n_v, 3), "triangles": (n_t, 3)}`` one triangle cell per triangle. Coordinates in
    [m]. Each plane or rectangle gives one cell (triangle, quad or polygon); cell
    data: ``wall_index`` (int32, the wall's position in ``walls``) and ``normal``
    (float64, (3,), unit). A plane that does not cut the box gives no cell (a
    warning is issued). Returns the list of per-wall vertex arrays (k, 3) (empty
    for such planes and removed walls; a cylinder's quads stacked).
    """
    meshio = _meshio()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    polys: list[np.ndarray] = []
    faces: list[tuple[int, np.ndarray]] = []      # (wall index, polygon) per cell
    for i, w in enumerate(walls):
        kind = w.get("kind")
        if kind == "plane":
            poly = clip_plane_to_box(w["point"], w["normal"], domain_lo, domain_hi)
            if len(poly) == 0:
                warnings.warn(f"plane wall {i} ({w.get('name', '')!r}) does not cut the domain box; not written")
        elif kind == "rectangle":
            poly = rectangle_vertices(w["corner"], w["edge1"], w["edge2"])
        elif kind == "cylinder":
            quads = cylinder_quads(w["end1"], w["end2"], w["radius"])
            faces.extend((i, q) for q in quads)
            polys.append(np.vstack(quads))
            continue
        elif kind == "mesh":
            pts = np.asarray(w["points"], float).reshape(-1, 3)
            tri = [pts[t] for t in np.asarray(w["triangles"], np.int64).reshape(-1, 3)]
            faces.extend((i, t) for t in tri)
            polys.append(np.vstack(tri) if tri else np.zeros((0, 3)))
            continue
        elif kind == "removed":
            poly = np.zeros((0, 3))
        else:
            raise ValueError(f"wall {i}: unknown kind {kind!r} (expected 'plane', 'rectangle', "
                             "'cylinder', 'mesh' or 'removed')")
        polys.append(poly)
        faces.append((i, poly))

    points: list[np.ndarray] = []
    cells = []
    wall_index = []
    normals = []
    offset = 0
    for i, poly in faces:
        k = len(poly)
        if k == 0:
            continue
        ctype = {3: "triangle", 4: "quad"}.get(k, "polygon")
        conn = np.arange(offset, offset + k, dtype=np.int64).reshape(1, k)
        offset += k
        points.append(poly)
        nrm = np.zeros(3)
        for a in range(k):
            nrm += np.cross(poly[a], poly[(a + 1) % k])
        nrm /= np.linalg.norm(nrm)
        # merge with the previous block when it has the same type and size
        if cells and cells[-1][0] == ctype and cells[-1][1].shape[1] == k:
            cells[-1] = (ctype, np.vstack([cells[-1][1], conn]))
            wall_index[-1] = np.append(wall_index[-1], np.int32(i))
            normals[-1] = np.vstack([normals[-1], nrm])
        else:
            cells.append((ctype, conn))
            wall_index.append(np.array([i], dtype=np.int32))
            normals.append(nrm.reshape(1, 3))
    pts = np.vstack(points) if points else np.zeros((0, 3))
    mesh = meshio.Mesh(pts, cells, cell_data={"wall_index": wall_index, "normal": normals} if cells else {})
    _atomic_meshio_write(path, mesh)
    return polys


class VtuWallWriter(VtuParticleWriter):
    """Moving walls per frame: ``walls_<step:06d>.vtu`` (:func:`write_walls_vtu`) and a
    ``walls.pvd`` time index, with the restart behaviour of :class:`VtuParticleWriter`."""

    def __init__(self, out_dir: Path, domain_lo, domain_hi, append_after_time: float | None = None):
        super().__init__(out_dir, "walls", append_after_time)
        self.domain_lo = domain_lo
        self.domain_hi = domain_hi

    def write_walls(self, step: int, time: float, walls: list[dict]) -> None:
        """Write the walls at ``step``, ``time`` [s] (dicts as :func:`write_walls_vtu` takes)."""
        path = self.frame_path(step)
        with warnings.catch_warnings():   # a plane leaving the box is no news in every frame
            warnings.simplefilter("ignore")
            write_walls_vtu(path, walls, self.domain_lo, self.domain_hi)
        self._entries = [e for e in self._entries if e[1] != path.name]
        self._entries.append((float(time), path.name))
        self._write_index()
