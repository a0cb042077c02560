"""The output of a two-rank run opened by real ParaView (pvpython, headless on an Xvfb) and,
lighter, by the readers of the PyPI ``vtk`` wheel.

ParaView: Debian's ``paraview`` + ``python3-paraview`` packages (``pvpython``) and ``xvfb``
(``Xvfb``); .ci/run installs them where apt-get is available. The pvpython script opens
particles.xmf with ParaView's XDMF 3 reader and particles.pvd with its PVD reader, checks point
counts, time steps and array names against the HDF5 file, and renders the spheres (glyphs scaled
by radius) with the walls to a PNG.

The README's own run (the embedded sandpile, which pours from an inlet, so its first frame holds 0
particles) is opened reader by reader: both XDMF 3 readers, the legacy XDMF reader, what
``OpenDataFile`` picks, and the PVD reader, stepping through every time step, empty ones included.
"""
from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import h5py
import numpy as np
import pytest

import pdem
from pdem.io import read_pvd

HERE = Path(__file__).parent
BASE_SCENE = HERE / "scenes" / "dense_box.toml"
MPIEXEC = Path(sys.executable).parent / "mpiexec"
NAMES = ["id", "type", "radius", "mass", "v", "omega", "f", "rank"]
STEPS = 420

pytestmark = pytest.mark.skipif(not MPIEXEC.exists(),
                                reason=f"no mpiexec next to {sys.executable} (pip install mpich)")


@pytest.fixture(scope="module")
def two_rank_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("pv")
    text = BASE_SCENE.read_text().replace("interval = 0.01\n", "").replace(
        "[output]\n", '[output]\ninterval = 0.001\nformats = ["xdmf", "vtu"]\n'
                      'extra_fields = ["f", "rank"]\n')
    scene = tmp / "box.toml"
    scene.write_text(text)
    out = tmp / "out"
    proc = subprocess.run([str(MPIEXEC), "-n", "2", sys.executable, "-m", "pdem", "run",
                           str(scene), "--steps", str(STEPS), "--out", str(out)],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    with h5py.File(out / "particles.h5", "r") as f:
        groups = sorted(f["frames"], key=int)
        times = [float(f["frames"][g].attrs["time"]) for g in groups]
        counts = [int(f["frames"][g].attrs["n"]) for g in groups]
    assert len(times) >= 4 and set(counts) == {420}
    return out, times, counts


PV_SCRIPT = textwrap.dedent('''
    import json, sys
    from paraview.simple import *

    out, png = sys.argv[1], sys.argv[2]
    result = {}
    for key, reader in (("xdmf", Xdmf3ReaderS(FileName=[out + "/particles.xmf"])),
                        ("pvd", PVDReader(FileName=out + "/particles.pvd"))):
        times = list(reader.TimestepValues)
        counts = []
        for t in times:
            reader.UpdatePipeline(t)
            counts.append(reader.GetDataInformation().GetNumberOfPoints())
        result[key] = {"times": times, "counts": counts,
                       "arrays": sorted(reader.PointData.keys()),
                       "reader": reader.GetXMLName()}
    walls = XMLUnstructuredGridReader(FileName=[out + "/walls.vtu"])
    walls.UpdatePipeline()
    result["wall_cells"] = walls.GetDataInformation().GetNumberOfCells()

    # spheres scaled by radius (the glyph sphere has radius 0.5: scale factor 2)
    reader = Xdmf3ReaderS(FileName=[out + "/particles.xmf"])
    t_end = reader.TimestepValues[-1]
    view = GetActiveViewOrCreate("RenderView")
    view.ViewSize = [800, 600]
    view.ViewTime = t_end
    glyph = Glyph(Input=reader, GlyphType="Sphere")
    glyph.ScaleArray = ["POINTS", "radius"]
    glyph.ScaleFactor = 2.0
    glyph.GlyphMode = "All Points"
    glyph.GlyphType.ThetaResolution = 16
    glyph.GlyphType.PhiResolution = 16
    glyph.UpdatePipeline(t_end)
    result["glyph_points"] = glyph.GetDataInformation().GetNumberOfPoints()
    b = glyph.GetDataInformation().GetBounds()
    result["glyph_bounds"] = list(b)
    d = Show(glyph, view)
    ColorBy(d, ("POINTS", "rank"))
    wd = Show(walls, view)
    wd.Opacity = 0.3
    view.CameraPosition = [0.06, -0.35, 0.12]
    view.CameraFocalPoint = [0.06, 0.01, 0.05]
    view.CameraViewUp = [0, 0, 1]
    ResetCamera(view)
    Render(view)
    SaveScreenshot(png, view, ImageResolution=[800, 600])
    print("PVRESULT " + json.dumps(result))
''')


def run_pvpython(args: list, timeout: float = 300) -> subprocess.CompletedProcess:
    """:func:`_run_pvpython_once`, once more on a fresh Xvfb when ParaView aborted while creating
    its X render window (``vtkXOpenGLRenderWindow::CreateAWindow`` in the trace): on a loaded
    machine the window occasionally cannot be created (seen in 2 of 6 runs during a full suite
    beside other jobs). That is a failure of the display, not of reading the run's files, whose
    crashes have the readers in their trace; any other failure is returned as it is, and the
    second attempt must pass the same checks."""
    proc = _run_pvpython_once(args, timeout)
    if proc.returncode != 0 and "CreateAWindow" in proc.stdout + proc.stderr:
        proc = _run_pvpython_once(args, timeout)
    return proc


def _run_pvpython_once(args: list, timeout: float) -> subprocess.CompletedProcess:
    """pvpython on a display of its own: DISPLAY when set, else an Xvfb started here that
    picks a free display number itself (-displayfd) and takes no authority file, so that
    neither a concurrent X server nor a temporary Xauthority (xvfb-run's) can leave ParaView
    without a connection: its X render window aborts the process when it has none."""
    cmd = ["pvpython", "--force-offscreen-rendering"] + [str(a) for a in args]
    if os.environ.get("DISPLAY") or shutil.which("Xvfb") is None:
        return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
    read_fd, write_fd = os.pipe()
    server = subprocess.Popen(["Xvfb", "-displayfd", str(write_fd), "-screen", "0", "1024x768x24",
                               "-nolisten", "tcp"], pass_fds=(write_fd,),
                              stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    os.close(write_fd)
    try:
        with os.fdopen(read_fd) as ready:
            number = ready.readline().strip()     # written once the server accepts clients
        assert number.isdigit(), f"Xvfb did not start: {server.stderr.read().decode()[-2000:]}"
        env = dict(os.environ, DISPLAY=f":{number}")
        return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=env)
    finally:
        server.terminate()
        server.wait(timeout=30)


def paraview_missing() -> str | None:
    if shutil.which("pvpython") is None:
        return ("pvpython not found on PATH: install ParaView's Python (Debian/Ubuntu: "
                "apt-get install paraview python3-paraview xvfb)")
    if shutil.which("Xvfb") is None and not os.environ.get("DISPLAY"):
        return "no DISPLAY and Xvfb not found on PATH (Debian/Ubuntu: apt-get install xvfb)"
    return None


def test_paraview_reads_and_renders_a_two_rank_run(two_rank_run, tmp_path):
    why = paraview_missing()
    if why:
        pytest.skip(why)
    out, times, counts = two_rank_run
    script = tmp_path / "check.py"
    script.write_text(PV_SCRIPT)
    png = tmp_path / "spheres.png"
    proc = run_pvpython([script, out, png])
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("PVRESULT ")]
    assert proc.returncode == 0 and lines, proc.stdout[-3000:] + proc.stderr[-3000:]
    res = json.loads(lines[-1][len("PVRESULT "):])
    for key in ("xdmf", "pvd"):
        r = res[key]
        assert r["times"] == pytest.approx(times, rel=1e-12, abs=0), key
        assert r["counts"] == counts, key
        assert set(NAMES) <= set(r["arrays"]), (key, r["arrays"])
    assert res["wall_cells"] == 6
    # 420 glyph spheres, inside the domain (plus a radius)
    assert res["glyph_points"] > 420 * 100
    b = res["glyph_bounds"]
    assert -0.005 - 0.004 <= b[0] and b[1] <= 0.125 + 0.004 and b[4] >= -0.005 - 0.004
    import matplotlib.image
    img = matplotlib.image.imread(str(png))[..., :3]
    assert img.shape[:2] == (600, 800)
    background = img[0, 0]
    drawn = np.any(np.abs(img - background) > 0.05, axis=-1).mean()
    assert 0.01 < drawn < 0.95, f"{drawn:.1%} of the picture differs from the background"


def test_vtk_wheel_reads_a_two_rank_run(two_rank_run):
    vtk = pytest.importorskip("vtk", reason="the PyPI vtk wheel is not installed "
                                            "(pip install vtk, part of the test extra)")
    out, times, counts = two_rank_run
    if not hasattr(vtk, "vtkXdmfReader") and not hasattr(vtk, "vtkXdmf3Reader"):
        pytest.skip("this vtk build has neither vtkXdmf3Reader nor vtkXdmfReader")
    reader = vtk.vtkXdmf3Reader() if hasattr(vtk, "vtkXdmf3Reader") else vtk.vtkXdmfReader()
    reader.SetFileName(str(out / "particles.xmf"))
    reader.UpdateInformation()
    ts = reader.GetOutputInformation(0).Get(vtk.vtkStreamingDemandDrivenPipeline.TIME_STEPS())
    assert list(ts) == times
    for t, n in zip(times, counts):
        reader.UpdateTimeStep(t)
        blocks = reader.GetOutputDataObject(0)  # each frame: a spatial collection of one grid
        assert blocks.IsA("vtkMultiBlockDataSet") and blocks.GetNumberOfBlocks() == 1
        grid = blocks.GetBlock(0)
        assert grid.GetNumberOfPoints() == n
        pd = grid.GetPointData()
        assert set(NAMES) <= {pd.GetArrayName(i) for i in range(pd.GetNumberOfArrays())}
    entries = read_pvd(out / "particles.pvd")
    assert [t for t, _ in entries] == times
    for (t, fname), n in zip(entries, counts):
        r = vtk.vtkXMLUnstructuredGridReader()
        r.SetFileName(str(out / fname))
        r.Update()
        grid = r.GetOutput()
        assert grid.GetNumberOfPoints() == n and grid.GetNumberOfCells() == n
        pd = grid.GetPointData()
        assert set(NAMES) <= {pd.GetArrayName(i) for i in range(pd.GetNumberOfArrays())}
        rank = pd.GetArray("rank")
        assert {int(rank.GetValue(i)) for i in range(n)} <= {0, 1}


# Every reader ParaView 5.11 offers for .xmf (by name, plus the one File > Open / OpenDataFile
# picks) and the PVD reader: each reads every time step and, at each, runs the README's Glyph.
# "START" is printed before each reader so that a process abort names the reader that caused it.
PV_READERS_SCRIPT = textwrap.dedent('''
    import json, sys
    from paraview.simple import *

    out = sys.argv[1]
    xmf, pvd = out + "/particles.xmf", out + "/particles.pvd"
    makers = {
        "Xdmf3ReaderS": lambda: Xdmf3ReaderS(FileName=[xmf]),
        "Xdmf3ReaderT": lambda: Xdmf3ReaderT(FileName=[xmf]),
        "XDMFReader": lambda: XDMFReader(FileNames=[xmf]),
        "OpenDataFile": lambda: OpenDataFile(xmf),
        "PVDReader": lambda: PVDReader(FileName=pvd),
    }
    for key, make in makers.items():
        print("START " + key, flush=True)
        reader = make()
        glyph = Glyph(Input=reader, GlyphType="Sphere")
        glyph.ScaleArray = ["POINTS", "radius"]
        glyph.ScaleFactor = 2.0
        glyph.GlyphMode = "All Points"
        glyph.GlyphType.ThetaResolution = 8
        glyph.GlyphType.PhiResolution = 8
        res = {"reader": reader.GetXMLName(), "times": list(reader.TimestepValues),
               "counts": [], "arrays": [], "glyph_points": []}
        for t in res["times"]:
            reader.UpdatePipeline(t)
            res["counts"].append(reader.GetDataInformation().GetNumberOfPoints())
            res["arrays"].append(sorted(reader.PointData.keys()))
            glyph.UpdatePipeline(t)
            res["glyph_points"].append(glyph.GetDataInformation().GetNumberOfPoints())
        print("PVREADER " + key + " " + json.dumps(res), flush=True)
        Delete(glyph)
        Delete(reader)
''')

SANDPILE_STEPS = 30
SANDPILE_FRAME_EVERY = 10


@pytest.fixture(scope="module")
def sandpile_run(tmp_path_factory):
    """The README's quickstart (the embedded sandpile on 2 ranks), cut to 30 steps, with a frame
    every 10 steps in XDMF and VTU: the first frame (t = 0) is empty, the inlet's first batch
    appears at the next one."""
    why = paraview_missing()
    if why:
        pytest.skip(why)
    tmp = tmp_path_factory.mktemp("pv_sandpile")
    text = (Path(pdem.__file__).parent / "scene" / "embedded" / "sandpile.toml").read_text()
    dt = float(re.search(r"^dt = ([0-9.e+-]+)", text, flags=re.M).group(1))
    text, n_sub = re.subn(r"^interval = .*$",
                          f'interval = {SANDPILE_FRAME_EVERY * dt!r}\nformats = ["xdmf", "vtu"]',
                          text, flags=re.M)
    assert n_sub == 1 and "formats" not in text.split("formats = [", 1)[1].split("\n", 1)[1]
    scene = tmp / "sandpile.toml"
    scene.write_text(text)
    out = tmp / "out"
    proc = subprocess.run([str(MPIEXEC), "-n", "2", sys.executable, "-m", "pdem", "run",
                           str(scene), "--steps", str(SANDPILE_STEPS), "--out", str(out)],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    with h5py.File(out / "particles.h5", "r") as f:
        groups = sorted(f["frames"], key=int)
        steps = [int(f["frames"][g].attrs["step"]) for g in groups]
        times = [float(f["frames"][g].attrs["time"]) for g in groups]
        counts = [int(f["frames"][g].attrs["n"]) for g in groups]
    assert steps == list(range(0, SANDPILE_STEPS + 1, SANDPILE_FRAME_EVERY))
    # the case under test: an empty first frame, then the poured particles
    assert counts[0] == 0 and min(counts[1:]) > 0, counts
    return out, times, counts


def test_paraview_opens_every_frame_of_the_readme_run_in_every_reader(sandpile_run, tmp_path):
    out, times, counts = sandpile_run
    script = tmp_path / "readers.py"
    script.write_text(PV_READERS_SCRIPT)
    proc = run_pvpython([script, out])
    started = [ln.split()[1] for ln in proc.stdout.splitlines() if ln.startswith("START ")]
    results = {ln.split()[1]: json.loads(ln.split(" ", 2)[2])
               for ln in proc.stdout.splitlines() if ln.startswith("PVREADER ")}
    assert proc.returncode == 0 and len(results) == 5, (
        f"pvpython exit {proc.returncode}; readers started {started}, finished {sorted(results)}\n"
        + proc.stdout[-2000:] + proc.stderr[-3000:])
    # the legacy reader used to log "Failed to read data" for every empty frame
    assert "ERR|" not in proc.stderr and "XDMF Error" not in proc.stderr, proc.stderr[-3000:]
    assert results["OpenDataFile"]["reader"] in ("Xdmf3ReaderS", "Xdmf3ReaderT", "XdmfReader")
    for key, r in results.items():
        assert r["times"] == pytest.approx(times, rel=1e-12, abs=0), key
        assert r["counts"] == counts, key
        for n, names, glyph_points in zip(counts, r["arrays"], r["glyph_points"]):
            if n:
                assert set(NAMES) - {"f", "rank"} <= set(names), (key, names)
                # vtkSphereSource: theta (phi - 2) + 2 = 50 points per sphere at 8 x 8
                assert glyph_points == 50 * n, key
            else:
                assert glyph_points == 0, key
