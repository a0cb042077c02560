"""Tests for pdem.io: XDMF/HDF5 and VTU particle output, walls VTU, CSV diagnostics, KE plot."""

from __future__ import annotations

import csv
import math
import os
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import h5py
import numpy as np
import pytest

# The repo is not necessarily pip-installed; make the checkout importable (no-op if it is).
_ROOT = str(Path(__file__).resolve().parents[1])
if _ROOT not in sys.path:
    sys.path.insert(0, _ROOT)

import pdem.io as pio  # noqa: E402
from pdem.io import (  # noqa: E402
    DiagnosticsLog,
    VtuParticleWriter,
    XdmfParticleWriter,
    clip_plane_to_box,
    plot_kinetic_energy,
    polygon_area,
    read_diagnostics,
    read_pvd,
    write_walls_vtu,
)

try:  # optional: PyPI "vtk" wheel, used to check that VTK/ParaView readers accept our files
    import vtk  # noqa: F401

    HAVE_VTK = True
except ImportError:
    HAVE_VTK = False

needs_vtk = pytest.mark.skipif(not HAVE_VTK, reason="vtk is not importable (pip install vtk)")


def make_fields(n: int, seed: int = 0, with_f: bool = True) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    f = {
        "position": rng.random((n, 3)),
        "id": np.arange(n, dtype=np.int64) + 1000 * seed,
        "type": rng.integers(0, 3, n).astype(np.int32),
        "radius": rng.uniform(1e-3, 2e-3, n),
        "mass": rng.uniform(1e-5, 2e-5, n),
        "v": rng.normal(size=(n, 3)),
        "omega": rng.normal(size=(n, 3)),
        "rank": rng.integers(0, 4, n).astype(np.int32),
    }
    if with_f:
        f["f"] = rng.normal(size=(n, 3))
    return f


def parse_xmf(path: Path):
    root = ET.parse(path).getroot()
    assert root.tag == "Xdmf" and root.get("Version") == "3.0"
    domain = root.find("Domain")
    coll = domain.find("Grid")
    assert coll.get("GridType") == "Collection"
    assert coll.get("CollectionType") == "Temporal"
    frames = coll.findall("Grid")
    # every frame a spatial collection (with its Time) of one Uniform grid, or none when empty
    for fr in frames:
        assert (fr.get("GridType"), fr.get("CollectionType")) == ("Collection", "Spatial")
        assert fr.find("Time") is not None and len(fr.findall("Grid")) <= 1
    return frames


def n_points(frame) -> int:
    """Particles of one frame of parse_xmf: the Uniform grid's topology size, 0 without a grid."""
    g = frame.find("Grid")
    return 0 if g is None else int(g.find("Topology").get("NumberOfElements"))


# ------------------------------------------------------------------ XDMF / HDF5
def test_xdmf_round_trip(tmp_path):
    counts = [7, 12, 5]
    times = [0.0, 1e-4 / 3, 2.5e-4]
    steps = [0, 17, 1234567]
    written = []
    w = XdmfParticleWriter(tmp_path)
    for k, (step, t, n) in enumerate(zip(steps, times, counts)):
        fields = make_fields(n, seed=k, with_f=(k != 1))
        w.write_frame(step, t, fields)
        written.append(fields)
        # The HDF5 file is closed after each frame: another handle (default locking) can open it.
        with h5py.File(tmp_path / "particles.h5", "r") as h5:
            assert len(h5["frames"]) == k + 1
            np.testing.assert_array_equal(h5[f"frames/{step:06d}/position"][...], fields["position"])

    grids = parse_xmf(tmp_path / "particles.xmf")
    assert len(grids) == 3
    assert w.frames == list(zip(steps, times, counts))
    expected_types = {
        "int64": ("Int", "8"),
        "int32": ("Int", "4"),
        "float64": ("Float", "8"),
    }
    with h5py.File(tmp_path / "particles.h5", "r") as h5:
        for g, step, t, n, fields in zip(grids, steps, times, counts, written):
            assert float(g.find("Time").get("Value")) == t  # exact (repr)
            g = g.find("Grid")
            assert g.get("GridType") == "Uniform"
            topo = g.find("Topology")
            assert topo.get("TopologyType") == "Polyvertex"
            assert int(topo.get("NumberOfElements")) == n
            geo = g.find("Geometry")
            assert geo.get("GeometryType") == "XYZ"
            items = {"position": geo.find("DataItem")}
            for a in g.findall("Attribute"):
                assert a.get("Center") == "Node"
                arr = fields[a.get("Name")]
                assert a.get("AttributeType") == ("Scalar" if arr.ndim == 1 else "Vector")
                items[a.get("Name")] = a.find("DataItem")
            assert set(items) == set(fields)
            for name, item in items.items():
                arr = fields[name]
                assert item.get("Format") == "HDF"
                fname, dset = item.text.strip().split(":")
                assert fname == "particles.h5"
                assert dset == f"/frames/{step:06d}/{name}"
                assert tuple(int(x) for x in item.get("Dimensions").split()) == arr.shape
                assert (item.get("NumberType"), item.get("Precision")) == expected_types[str(arr.dtype)]
                d = h5[dset]
                assert d.shape == arr.shape and d.dtype == arr.dtype
                np.testing.assert_array_equal(d[...], arr)
            assert float(h5[f"/frames/{step:06d}"].attrs["time"]) == t


def test_xdmf_number_types():
    assert pio.xdmf_number_type(np.float64) == ("Float", 8)
    assert pio.xdmf_number_type(np.float32) == ("Float", 4)
    assert pio.xdmf_number_type(np.int32) == ("Int", 4)
    assert pio.xdmf_number_type(np.int64) == ("Int", 8)
    assert pio.xdmf_number_type(np.uint8) == ("UChar", 1)
    with pytest.raises(TypeError):
        pio.xdmf_number_type(np.complex128)


def test_xdmf_empty_frame(tmp_path):
    w = XdmfParticleWriter(tmp_path)
    w.write_frame(0, 0.0, make_fields(4))
    w.write_frame(1, 0.5, make_fields(0))
    grids = parse_xmf(tmp_path / "particles.xmf")
    assert len(grids) == 2
    g = grids[1]
    assert float(g.find("Time").get("Value")) == 0.5
    # the empty frame: its Time and nothing else (no grid, no zero-size DataItem: see pdem.io.xdmf)
    assert [c.tag for c in g] == ["Time"]
    assert n_points(grids[0]) == 4
    with h5py.File(tmp_path / "particles.h5", "r") as h5:
        assert h5["frames/000001/position"].shape == (0, 3)
        assert h5["frames/000001/id"].dtype == np.int64
    # "skip" mode leaves empty frames out of the index but keeps the data
    w2 = XdmfParticleWriter(tmp_path / "skip", empty_frames="skip")
    w2.write_frame(0, 0.0, make_fields(4))
    w2.write_frame(1, 0.5, make_fields(0))
    assert len(parse_xmf(tmp_path / "skip" / "particles.xmf")) == 1
    with pytest.raises(ValueError):
        XdmfParticleWriter(tmp_path / "bad", empty_frames="nope")


def test_xdmf_index_written_atomically_after_data(tmp_path, monkeypatch):
    import pdem.io._common as common

    real_replace = os.replace
    seen = []

    def checking_replace(src, dst):
        src, dst = Path(src), Path(dst)
        if dst.suffix == ".xmf":
            assert src.parent == dst.parent  # temp file in the same directory
            grids = parse_xmf(src)  # the new index is complete before it replaces the old one
            if dst.exists():
                parse_xmf(dst)  # the old one is still complete
            # every dataset the new index references is already on disk, and the h5 is closed
            with h5py.File(dst.parent / "particles.h5", "r") as h5:
                for item in ET.parse(src).getroot().iter("DataItem"):
                    if item.get("Format") == "HDF":
                        assert item.text.split(":")[1] in h5
            seen.append(len(grids))
        real_replace(src, dst)

    monkeypatch.setattr(common.os, "replace", checking_replace)
    w = XdmfParticleWriter(tmp_path)
    for k in range(3):
        w.write_frame(k, 0.1 * k, make_fields(5, seed=k))
    assert seen == [1, 2, 3]

    # A failure during the replace leaves the previous index intact and no temp file behind.
    def failing_replace(src, dst):
        raise OSError("disk full")

    before = (tmp_path / "particles.xmf").read_bytes()
    monkeypatch.setattr(common.os, "replace", failing_replace)
    with pytest.raises(OSError):
        w.write_frame(3, 0.3, make_fields(5, seed=3))
    assert (tmp_path / "particles.xmf").read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["particles.h5", "particles.xmf"]


def test_xdmf_fresh_and_append(tmp_path):
    w = XdmfParticleWriter(tmp_path)
    for k in range(4):
        w.write_frame(10 * k, 0.1 * k, make_fields(3 + k, seed=k))
    # restart at t = 0.2: frames with time < 0.2 are kept (0.0, 0.1)
    w2 = XdmfParticleWriter(tmp_path, append_after_time=0.2)
    assert [f[0] for f in w2.frames] == [0, 10]
    assert len(parse_xmf(tmp_path / "particles.xmf")) == 2
    w2.write_frame(20, 0.2, make_fields(9, seed=7))
    grids = parse_xmf(tmp_path / "particles.xmf")
    assert [float(g.find("Time").get("Value")) for g in grids] == [0.0, 0.1, 0.2]
    assert n_points(grids[2]) == 9
    with h5py.File(tmp_path / "particles.h5", "r") as h5:
        assert sorted(h5["frames"]) == ["000000", "000010", "000020"]
        assert h5["frames/000020/position"].shape == (9, 3)
    # re-opening without append starts fresh
    w3 = XdmfParticleWriter(tmp_path)
    assert not (tmp_path / "particles.h5").exists()
    assert not (tmp_path / "particles.xmf").exists()
    w3.write_frame(0, 0.0, make_fields(2))
    assert len(parse_xmf(tmp_path / "particles.xmf")) == 1
    # rewriting an existing step replaces it
    w3.write_frame(0, 0.0, make_fields(6))
    grids = parse_xmf(tmp_path / "particles.xmf")
    assert len(grids) == 1 and n_points(grids[0]) == 6


def test_frames_ordered_by_integer_step_across_the_million(tmp_path):
    """From step 10**6 on the group names have 7 digits and sort before the 6-digit ones as text;
    every reader of frames must still take them in step order (the full sandpile ends at exactly
    10**6 steps)."""
    from pdem.analysis.piles import frame_index, read_frame

    steps = [999990, 999999, 1000000, 1000010]
    w = XdmfParticleWriter(tmp_path)
    for step in [1000000, 999990, 1000010, 999999]:  # not written in order either
        fields = make_fields(3, seed=step % 97)
        fields["position"][:, 0] = step  # which frame a reader picked, readable from its data
        w.write_frame(step, step * 5e-6, fields)
    with h5py.File(tmp_path / "particles.h5", "r") as h5:
        assert sorted(h5["frames"])[-1] == "999999"  # the trap: text order
    frames = pio.list_frames(tmp_path / "particles.h5")
    assert [f["step"] for f in frames] == steps
    assert [f["group"] for f in frames] == ["/frames/999990", "/frames/999999",
                                            "/frames/1000000", "/frames/1000010"]
    assert [f["time"] for f in frames] == [s * 5e-6 for s in steps]
    assert [f[0] for f in w.frames] == steps
    assert [g for g, _, _ in frame_index(tmp_path / "particles.h5")] == [f["group"] for f in frames]
    last = read_frame(tmp_path / "particles.h5", frame_index(tmp_path / "particles.h5")[-1][0])
    pos, radius = last["position"], last["radius"]
    assert np.all(pos[:, 0] == 1000010) and radius.shape == (3,)
    grids = parse_xmf(tmp_path / "particles.xmf")
    assert [g.get("Name") for g in grids] == [f"step_{s:06d}" for s in steps]
    # a restart at t(1000000) keeps the two frames before it, in step order
    w2 = XdmfParticleWriter(tmp_path, append_after_time=1000000 * 5e-6)
    assert [f[0] for f in w2.frames] == [999990, 999999]
    assert [f["step"] for f in pio.list_frames(tmp_path / "particles.h5")] == [999990, 999999]


def test_field_validation(tmp_path):
    w = XdmfParticleWriter(tmp_path)
    with pytest.raises(KeyError):
        w.write_frame(0, 0.0, {"id": np.arange(3)})
    with pytest.raises(ValueError):
        w.write_frame(0, 0.0, {"position": np.zeros((3, 2))})
    with pytest.raises(ValueError):
        w.write_frame(0, 0.0, {"position": np.zeros((3, 3)), "id": np.arange(4)})


# ------------------------------------------------------------------------ VTU
def test_vtu_frames_and_pvd(tmp_path):
    import meshio

    w = VtuParticleWriter(tmp_path)
    times = [0.0, 0.1, 1.0 / 3.0]
    written = []
    for k, t in enumerate(times):
        fields = make_fields(4 + k, seed=k)
        w.write_frame(k * 5, t, fields)
        written.append(fields)
    entries = read_pvd(tmp_path / "particles.pvd")
    root = ET.parse(tmp_path / "particles.pvd").getroot()
    assert root.get("type") == "Collection"
    assert entries == [(t, f"particles_{k * 5:06d}.vtu") for k, t in enumerate(times)]
    for (t, fname), fields in zip(entries, written):
        m = meshio.read(tmp_path / fname)
        n = len(fields["position"])
        np.testing.assert_array_equal(m.points, fields["position"])
        assert [c.type for c in m.cells] == ["vertex"]
        assert len(m.cells[0].data) == n
        assert set(m.point_data) == set(fields) - {"position"}
        for name, arr in m.point_data.items():
            assert arr.dtype == fields[name].dtype
            np.testing.assert_array_equal(arr, fields[name])
    assert not list(tmp_path.glob(".*.tmp"))


def test_vtu_fresh_and_append(tmp_path):
    w = VtuParticleWriter(tmp_path)
    for k in range(4):
        w.write_frame(k, 0.1 * k, make_fields(3))
    w2 = VtuParticleWriter(tmp_path, append_after_time=0.2)
    assert [e[1] for e in w2.frames] == ["particles_000000.vtu", "particles_000001.vtu"]
    assert not (tmp_path / "particles_000003.vtu").exists()
    w2.write_frame(2, 0.2, make_fields(5))
    assert [t for t, _ in read_pvd(tmp_path / "particles.pvd")] == [0.0, 0.1, 0.2]
    VtuParticleWriter(tmp_path)
    assert not list(tmp_path.glob("particles_*.vtu"))
    assert not (tmp_path / "particles.pvd").exists()


# ---------------------------------------------------------------------- walls
def _clip_square_2d(poly2, a, b, c):
    """Sutherland-Hodgman clip of a 2D polygon by the half plane a*x + b*y <= c (test-only reference)."""
    out = []
    for i in range(len(poly2)):
        p, q = poly2[i], poly2[(i + 1) % len(poly2)]
        fp, fq = a * p[0] + b * p[1] - c, a * q[0] + b * q[1] - c
        if fp <= 0:
            out.append(p)
        if fp * fq < 0:
            s = fp / (fp - fq)
            out.append((p[0] + s * (q[0] - p[0]), p[1] + s * (q[1] - p[1])))
    return out


def _shoelace(poly2):
    return 0.5 * abs(sum(p[0] * q[1] - q[0] * p[1] for p, q in zip(poly2, poly2[1:] + poly2[:1])))


def reference_area(point, normal, lo, hi):
    """Area of plane-box section by projecting onto the plane of the dominant normal axis (independent method)."""
    n = np.asarray(normal, float) / np.linalg.norm(normal)
    ax = int(np.argmax(np.abs(n)))
    i, j = [d for d in range(3) if d != ax]
    c = float(n @ np.asarray(point, float))
    # x_ax = (c - n_i x_i - n_j x_j)/n_ax must lie within [lo_ax, hi_ax]
    poly = [(lo[i], lo[j]), (hi[i], lo[j]), (hi[i], hi[j]), (lo[i], hi[j])]
    s = np.sign(n[ax])
    # n_ax * x_ax <= n_ax*hi  and >= n_ax*lo, rewritten in terms of (x_i, x_j)
    # c - n_i x_i - n_j x_j <= n_ax hi_ax (for n_ax > 0) -> -n_i x_i - n_j x_j <= n_ax hi_ax - c
    top, bot = (hi[ax], lo[ax]) if s > 0 else (lo[ax], hi[ax])
    poly = _clip_square_2d(poly, -n[i], -n[j], n[ax] * top - c)
    poly = _clip_square_2d(poly, n[i], n[j], c - n[ax] * bot)
    return _shoelace(poly) / abs(n[ax]), len(poly)


def check_polygon(poly, point, normal, lo, hi):
    n = np.asarray(normal, float) / np.linalg.norm(normal)
    assert np.allclose((poly - np.asarray(point)) @ n, 0.0, atol=1e-12)
    assert np.all(poly >= np.asarray(lo) - 1e-12) and np.all(poly <= np.asarray(hi) + 1e-12)
    k = len(poly)
    # convex and counter-clockwise about the normal: every consecutive cross product points along n
    for a in range(k):
        e1 = poly[(a + 1) % k] - poly[a]
        e2 = poly[(a + 2) % k] - poly[(a + 1) % k]
        assert np.cross(e1, e2) @ n > 0


def test_plane_clip_axis_aligned():
    lo, hi = np.zeros(3), np.array([0.3, 0.03, 0.4])
    for z in (0.0, 0.2, 0.4):  # bottom face, mid plane, top face
        poly = clip_plane_to_box((0.1, 0.01, z), (0, 0, 1), lo, hi)
        assert poly.shape == (4, 3)
        assert math.isclose(polygon_area(poly), 0.3 * 0.03, rel_tol=1e-12)
        check_polygon(poly, (0, 0, z), (0, 0, 1), lo, hi)
        assert set(map(tuple, np.round(poly[:, :2], 12))) == {(0, 0), (0.3, 0), (0.3, 0.03), (0, 0.03)}
    # downward normal: same polygon, reversed orientation
    poly = clip_plane_to_box((0, 0, 0.2), (0, 0, -1), lo, hi)
    check_polygon(poly, (0, 0, 0.2), (0, 0, -1), lo, hi)
    # plane outside the box, or only touching an edge: no polygon
    assert clip_plane_to_box((0, 0, 0.5), (0, 0, 1), lo, hi).shape == (0, 3)
    assert clip_plane_to_box((1.0, 1.0, 0.0), (1, 1, 0), np.zeros(3), np.ones(3)).shape == (0, 3)  # edge only
    assert clip_plane_to_box((1.0, 1.0, 1.0), (1, 1, 1), np.zeros(3), np.ones(3)).shape == (0, 3)  # corner only
    poly = clip_plane_to_box((0.3, 0.0, 0.0), (1, -1, 0), np.zeros(3), np.ones(3))  # x - y = 0.3
    assert len(poly) == 4 and math.isclose(polygon_area(poly), 0.7 * math.sqrt(2), rel_tol=1e-12)


def test_plane_clip_oblique():
    lo, hi = np.zeros(3), np.ones(3)
    # through the centre, normal (1,1,1): regular hexagon of side sqrt(2)/2
    poly = clip_plane_to_box((0.5, 0.5, 0.5), (1, 1, 1), lo, hi)
    assert len(poly) == 6
    assert math.isclose(polygon_area(poly), 3 * math.sqrt(3) / 4, rel_tol=1e-12)
    check_polygon(poly, (0.5, 0.5, 0.5), (1, 1, 1), lo, hi)
    # triangle through three corners
    poly = clip_plane_to_box((1, 0, 0), (1, 1, 1), lo, hi)
    assert len(poly) == 3
    assert math.isclose(polygon_area(poly), math.sqrt(3) / 2, rel_tol=1e-12)
    # pentagon
    pt, nrm = (0.75, 0.0, 0.0), (2.0, 1.0, 1.0)  # 2x + y + z = 1.5
    poly = clip_plane_to_box(pt, nrm, lo, hi)
    ref, kref = reference_area(pt, nrm, lo, hi)
    assert len(poly) == 5 == kref
    assert math.isclose(polygon_area(poly), ref, rel_tol=1e-12)
    check_polygon(poly, pt, nrm, lo, hi)
    # random planes in a flat box
    rng = np.random.default_rng(42)
    lo, hi = np.array([-0.1, 0.0, 0.0]), np.array([0.2, 0.03, 0.4])
    for _ in range(200):
        pt = lo + rng.random(3) * (hi - lo)
        nrm = rng.normal(size=3)
        poly = clip_plane_to_box(pt, nrm, lo, hi)
        ref, kref = reference_area(pt, nrm, lo, hi)
        assert 3 <= len(poly) <= 6
        assert math.isclose(polygon_area(poly), ref, rel_tol=1e-9)
        check_polygon(poly, pt, nrm, lo, hi)


def test_walls_vtu(tmp_path):
    import meshio

    lo, hi = (0.0, 0.0, 0.0), (0.3, 0.03, 0.4)
    walls = [
        {"kind": "plane", "point": (0, 0, 0), "normal": (0, 0, 1), "name": "floor", "material": "steel"},
        {"kind": "rectangle", "corner": (0, 0, 0), "edge1": (0.3, 0, 0), "edge2": (0, 0, 0.4),
         "name": "front", "material": "glass"},
        {"kind": "plane", "point": (0.15, 0.015, 0.2), "normal": (1, 1, 1), "name": "oblique", "material": "steel"},
        {"kind": "plane", "point": (0, 0, 1.0), "normal": (0, 0, 1), "name": "outside", "material": "steel"},
        {"kind": "plane", "point": (0, 0, 0.4), "normal": (0, 0, -1), "name": "lid", "material": "steel"},
    ]
    with pytest.warns(UserWarning, match="does not cut"):
        polys = write_walls_vtu(tmp_path / "walls.vtu", walls, lo, hi)
    assert [len(p) for p in polys][:2] == [4, 4] and len(polys[3]) == 0
    assert math.isclose(polygon_area(polys[1]), 0.3 * 0.4, rel_tol=1e-12)
    m = meshio.read(tmp_path / "walls.vtu")
    idx = np.concatenate(m.cell_data["wall_index"])
    assert sorted(idx.tolist()) == [0, 1, 2, 4]
    areas = {}
    for block, wi in zip(m.cells, m.cell_data["wall_index"]):
        for conn, i in zip(block.data, wi):
            areas[int(i)] = polygon_area(m.points[conn])
    assert math.isclose(areas[0], 0.3 * 0.03, rel_tol=1e-12)
    assert math.isclose(areas[1], 0.3 * 0.4, rel_tol=1e-12)
    assert math.isclose(areas[4], 0.3 * 0.03, rel_tol=1e-12)
    assert math.isclose(areas[2], polygon_area(polys[2]), rel_tol=1e-12)
    normals = {int(i): nv for nvs, wis in zip(m.cell_data["normal"], m.cell_data["wall_index"])
               for nv, i in zip(nvs, wis)}
    np.testing.assert_allclose(normals[0], [0, 0, 1], atol=1e-12)
    np.testing.assert_allclose(normals[4], [0, 0, -1], atol=1e-12)
    with pytest.raises(ValueError):
        write_walls_vtu(tmp_path / "bad.vtu", [{"kind": "sphere"}], lo, hi)


# ------------------------------------------------------------------------ CSV
def test_csv_exact_round_trip(tmp_path):
    cols = ["step", "time", "ke_max", "ke_total", "n"]
    vals = [0.1, 1 / 3, 1e-300, 5e-324, -0.0, 1.7976931348623157e308, math.pi, float(np.float64(2.0) / 3)]
    p = tmp_path / "diag.csv"
    log = DiagnosticsLog(p, cols)
    for i, v in enumerate(vals):
        log.write_row({"step": i, "time": np.float64(v), "ke_max": v * 3, "ke_total": -v, "n": 2**62 + i})
        # readable during the run (flushed)
        with open(p) as fh:
            assert len(fh.read().splitlines()) == i + 2
    log.write_row([len(vals), math.nan, math.inf, -math.inf, np.int32(7)])
    log.close()
    with open(p, newline="") as fh:
        rows = list(csv.reader(fh))
    assert rows[0] == cols
    for i, v in enumerate(vals):
        r = rows[i + 1]
        assert int(r[0]) == i and int(r[4]) == 2**62 + i
        assert float(r[1]) == v and math.copysign(1, float(r[1])) == math.copysign(1, v)
        assert float(r[2]) == v * 3 and float(r[3]) == -v
    last = rows[-1]
    assert math.isnan(float(last[1])) and float(last[2]) == math.inf and float(last[3]) == -math.inf
    d = read_diagnostics(p)
    np.testing.assert_array_equal(d["time"][:-1], np.array(vals))
    assert d["step"].dtype == np.float64 and d["step"][-1] == len(vals)
    with pytest.raises(KeyError):
        DiagnosticsLog(tmp_path / "x.csv", cols).write_row({"bogus": 1})
    with pytest.raises(ValueError):
        DiagnosticsLog(tmp_path / "y.csv", cols).write_row([1, 2])


def test_csv_append_truncate(tmp_path):
    cols = ["step", "time", "ke_max"]
    p = tmp_path / "diag.csv"
    with DiagnosticsLog(p, cols) as log:
        for s in range(10):
            log.write_row([s, s * 0.1, 1.0 / (s + 1)])
    with open(p, "a") as fh:
        fh.write("10,1.0,0.0")  # a row cut mid-write (no newline): dropped on restart
    with DiagnosticsLog(p, cols, append=True, restart_step=5) as log:
        log.write_row([6, 0.6, 42.0])
    d = read_diagnostics(p)
    assert d["step"].tolist() == [0, 1, 2, 3, 4, 5, 6]
    assert d["ke_max"][-1] == 42.0 and d["ke_max"][3] == 0.25
    assert open(p).read().count("step,time,ke_max") == 1
    # append without restart_step keeps all complete rows
    with DiagnosticsLog(p, cols, append=True) as log:
        log.write_row([7, 0.7, 1.5])
    assert read_diagnostics(p)["step"].tolist() == [0, 1, 2, 3, 4, 5, 6, 7]
    with pytest.raises(ValueError, match="header"):
        DiagnosticsLog(p, ["step", "other"], append=True)
    # fresh (append=False) replaces the file
    DiagnosticsLog(p, cols).close()
    assert open(p).read() == "step,time,ke_max\n"


# ----------------------------------------------------------------------- plot
def _write_run(path, scale):
    with DiagnosticsLog(path, ["step", "time", "ke_max", "ke_total"]) as log:
        for s in range(50):
            t = s * 1e-3
            log.write_row([s, t, scale * math.exp(-40 * t) + 1e-12, 10 * scale * math.exp(-30 * t)])


def test_plot_kinetic_energy(tmp_path):
    a, b = tmp_path / "a.csv", tmp_path / "b.csv"
    _write_run(a, 1.0)
    _write_run(b, 0.3)
    out = plot_kinetic_energy([("run a", a), ("run b", b)], tmp_path / "plots" / "ke.png")
    data = out.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 5000
    out2 = plot_kinetic_energy([("a", a)], tmp_path / "ke_max_only.png", total_col=None)
    assert out2.stat().st_size > 2000
    with pytest.raises(KeyError):
        plot_kinetic_energy([("a", a)], tmp_path / "x.png", max_col="missing")


def test_plot_without_matplotlib(tmp_path, monkeypatch):
    a = tmp_path / "a.csv"
    _write_run(a, 1.0)
    for mod in [m for m in sys.modules if m == "matplotlib" or m.startswith("matplotlib.")]:
        monkeypatch.delitem(sys.modules, mod)
    monkeypatch.setitem(sys.modules, "matplotlib", None)  # makes "import matplotlib" raise ImportError
    with pytest.raises(RuntimeError, match="matplotlib"):
        plot_kinetic_energy([("a", a)], tmp_path / "ke.png")


def test_no_mpi_import():
    import subprocess

    code = "import sys, pdem.io; assert 'mpi4py' not in sys.modules; assert 'matplotlib' not in sys.modules"
    subprocess.run([sys.executable, "-c", code], check=True, cwd=Path(__file__).resolve().parents[1])


# ------------------------------------------------------------------------ VTK
def _vtk_point_array_names(obj):
    pd = obj.GetPointData()
    return {pd.GetArrayName(i) for i in range(pd.GetNumberOfArrays())}


def _single_block(obj):
    """The frame's grid: each XDMF frame is a spatial collection of one grid (pdem.io.xdmf)."""
    assert obj.IsA("vtkMultiBlockDataSet") and obj.GetNumberOfBlocks() == 1
    return obj.GetBlock(0)


@needs_vtk
def test_vtk_reads_xdmf(tmp_path):
    import vtk

    if not hasattr(vtk, "vtkXdmf3Reader") and not hasattr(vtk, "vtkXdmfReader"):
        pytest.skip("this vtk build has neither vtkXdmf3Reader nor vtkXdmfReader")
    counts, times = [5, 8, 3], [0.0, 0.25, 0.5]
    w = XdmfParticleWriter(tmp_path)
    for k, (n, t) in enumerate(zip(counts, times)):
        w.write_frame(k, t, make_fields(n, seed=k))
    reader = vtk.vtkXdmf3Reader() if hasattr(vtk, "vtkXdmf3Reader") else vtk.vtkXdmfReader()
    reader.SetFileName(str(tmp_path / "particles.xmf"))
    reader.UpdateInformation()
    ts = reader.GetOutputInformation(0).Get(vtk.vtkStreamingDemandDrivenPipeline.TIME_STEPS())
    assert list(ts) == times
    for n, t, k in zip(counts, times, range(3)):
        reader.UpdateTimeStep(t)
        out = _single_block(reader.GetOutputDataObject(0))
        assert out.GetNumberOfPoints() == n
        assert out.GetNumberOfCells() == n
        assert out.GetCellType(0) == vtk.VTK_POLY_VERTEX or out.GetCellType(0) == vtk.VTK_VERTEX
        assert _vtk_point_array_names(out) == set(make_fields(n)) - {"position"}
        pos = np.array([out.GetPoint(i) for i in range(n)])
        np.testing.assert_array_equal(pos, make_fields(n, seed=k)["position"])
        ids = out.GetPointData().GetArray("id")
        assert ids.GetDataType() == vtk.VTK_LONG_LONG or ids.GetDataTypeSize() == 8


@needs_vtk
def test_vtk_reads_xdmf_empty_frame(tmp_path):
    import vtk

    w = XdmfParticleWriter(tmp_path)
    w.write_frame(0, 0.0, make_fields(5))
    w.write_frame(1, 1.0, make_fields(0))
    w.write_frame(2, 2.0, make_fields(4))
    reader = vtk.vtkXdmf3Reader() if hasattr(vtk, "vtkXdmf3Reader") else vtk.vtkXdmfReader()
    reader.SetFileName(str(tmp_path / "particles.xmf"))
    reader.UpdateInformation()
    ts = reader.GetOutputInformation(0).Get(vtk.vtkStreamingDemandDrivenPipeline.TIME_STEPS())
    assert list(ts) == [0.0, 1.0, 2.0]
    got = []
    for t in ts:
        reader.UpdateTimeStep(t)
        got.append(reader.GetOutputDataObject(0).GetNumberOfPoints())
    assert got == [5, 0, 4]


@needs_vtk
def test_vtk_reads_pvd_vtu(tmp_path):
    import vtk

    counts, times = [6, 0, 9], [0.0, 0.5, 1.0]
    w = VtuParticleWriter(tmp_path)
    for k, (n, t) in enumerate(zip(counts, times)):
        w.write_frame(k, t, make_fields(n, seed=k))
    entries = read_pvd(tmp_path / "particles.pvd")
    assert [t for t, _ in entries] == times
    for (t, fname), n in zip(entries, counts):
        r = vtk.vtkXMLUnstructuredGridReader()
        r.SetFileName(str(tmp_path / fname))
        r.Update()
        out = r.GetOutput()
        assert out.GetNumberOfPoints() == n and out.GetNumberOfCells() == n
        assert _vtk_point_array_names(out) == set(make_fields(n)) - {"position"}
        if n:
            assert out.GetCellType(0) == vtk.VTK_VERTEX
    # walls file through VTK
    write_walls_vtu(tmp_path / "walls.vtu",
                    [{"kind": "plane", "point": (0.5, 0.5, 0.5), "normal": (1, 1, 1)},
                     {"kind": "rectangle", "corner": (0, 0, 0), "edge1": (1, 0, 0), "edge2": (0, 1, 0)}],
                    (0, 0, 0), (1, 1, 1))
    r = vtk.vtkXMLUnstructuredGridReader()
    r.SetFileName(str(tmp_path / "walls.vtu"))
    r.Update()
    out = r.GetOutput()
    assert out.GetNumberOfCells() == 2
    assert {out.GetCellType(i) for i in range(2)} == {vtk.VTK_POLYGON, vtk.VTK_QUAD}
    assert out.GetCellData().GetArray("wall_index") is not None
