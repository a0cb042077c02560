"""``python -m pdem export``: a frame of a run as a LAMMPS/LIGGGHTS data file or a CSV, and the
round trip back through ``[[particles]] file = ...``: the loaded bed has the same contacts at
step 0 as the frame it came from."""
from __future__ import annotations

import csv
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from pdem.engine.generate import build_particles
from pdem.io import list_frames
from pdem.io.packing import read_csv_packing, read_lammps_data, read_pdem_frame
from pdem.scene import load_scene

R = 0.003
GAP = 1e-6      # overlap of neighbours in the stacked bed [m]


def pdem(*args, cwd, timeout=600):
    return subprocess.run([sys.executable, "-m", "pdem", *map(str, args)], cwd=cwd,
                          capture_output=True, text=True, timeout=timeout)


def bed_positions():
    """A 2 x 2 grid of stacks of 3 spheres, every neighbour pressed in by GAP, on the floor."""
    step = 2 * R - GAP
    return [[0.02 + i * step, 0.02 + j * step, R - GAP + k * step]
            for k in range(3) for j in range(2) for i in range(2)]


HEAD = """# stacked bed
[simulation]
dt = 2e-6
duration = 0.01
gravity = [0.0, 0.0, -9.81]
[domain]
lo = [0.0, 0.0, -0.01]
hi = [0.05, 0.05, 0.05]
[contact]
stiffness_reduction = 100
[materials.alumina]
density = 4000.0
youngs_modulus = 380e9
poisson_ratio = 0.23
[materials.glass]
density = 2500.0
youngs_modulus = 70e9
poisson_ratio = 0.25
[[interactions]]
materials = ["alumina", "alumina"]
restitution = 0.5
friction = 0.3
[[interactions]]
materials = ["alumina", "glass"]
restitution = 0.5
friction = 0.3
[[walls]]
kind = "plane"
point = [0.0, 0.0, 0.0]
normal = [0.0, 0.0, 1.0]
material = "glass"
[output]
interval = 2e-4
diagnostics_every = 100
"""


def contacts(pos, rad):
    """Sorted (i, j) pairs with centre distance < sum of radii, and the wall (z = 0) contacts."""
    d = np.linalg.norm(pos[:, None] - pos[None], axis=2)
    i, j = np.nonzero(np.triu(d < rad[:, None] + rad[None], 1))
    return sorted(zip(i.tolist(), j.tolist())), np.flatnonzero(pos[:, 2] < rad).tolist()


@pytest.fixture(scope="module")
def source_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("export")
    positions = ", ".join(f"[{x!r}, {y!r}, {z!r}]" for x, y, z in bed_positions())
    (tmp / "bed.toml").write_text(HEAD + '[[particles]]\nmaterial = "alumina"\n'
                                  f'radius = {R}\npositions = [{positions}]\n'
                                  'overlaps = "allow"\n')
    out = pdem("run", "bed.toml", "--steps", "1000", "--out", "src", "--force", cwd=tmp)
    assert out.returncode == 0, out.stderr
    return tmp


def diagnostics_at(run_dir: Path, step: int) -> dict:
    with open(run_dir / "diagnostics.csv") as fh:
        rows = [r for r in csv.DictReader(fh) if int(r["step"]) == step]
    assert rows, step
    return rows[0]


@pytest.mark.parametrize("fmt, name", [("lammps-data", "bed.data"), ("csv", "bed.csv")])
def test_round_trip_gives_the_frames_contacts_at_step_0(source_run, fmt, name):
    tmp = source_run
    frames = list_frames(tmp / "src" / "particles.h5")
    step = frames[-1]["step"]
    assert step % 100 == 0 and step > 0
    out = pdem("export", "src", "--step", step, "--format", fmt, name, cwd=tmp)
    assert out.returncode == 0, out.stderr
    assert f"wrote {name}: 12 particles of step {step}" in out.stdout
    frame = read_pdem_frame(tmp / "src", step=step)
    src_pairs, src_wall = contacts(frame["position"], frame["radius"])
    assert src_pairs and src_wall                            # the bed is in contact

    block = (f'file = "{name}"\nformat = "{fmt}"\ntypes = {{ {1 if fmt != "csv" else 0} = '
             '"alumina" }\noverlaps = "allow"\n')
    (tmp / f"from-{fmt}.toml").write_text(HEAD + "[[particles]]\n" + block)
    scene = load_scene(str(tmp / f"from-{fmt}.toml"))
    a = build_particles(scene)
    for key, src in (("position", "position"), ("velocity", "velocity"),
                     ("angular_velocity", "omega"), ("radius", "radius")):
        assert np.array_equal(a[key], frame[src]), key
    assert contacts(a["position"], a["radius"]) == (src_pairs, src_wall)

    run = pdem("run", f"from-{fmt}.toml", "--steps", "0", "--no-frames", "--out", f"re-{fmt}",
               "--force", cwd=tmp)
    assert run.returncode == 0, run.stderr
    first, source = diagnostics_at(tmp / f"re-{fmt}", 0), diagnostics_at(tmp / "src", step)
    assert first["contacts"] == source["contacts"] == str(len(src_pairs))
    assert first["wall_contacts"] == source["wall_contacts"] == str(len(src_wall))


def test_lammps_data_file_contents(source_run):
    tmp = source_run
    out = pdem("export", "src", "--time", "0", "--format", "lammps-data", "first.data", cwd=tmp)
    assert out.returncode == 0, out.stderr
    text = (tmp / "first.data").read_text().splitlines()
    assert text[0].startswith("pdem export of src, step 0, t = 0.0 s, SI units; atom types: "
                              "1 = alumina, 2 = glass")
    assert "12 atoms" in text and "2 atom types" in text and "Atoms # sphere" in text
    assert "0.0 0.05 xlo xhi" in text and "-0.01 0.05 zlo zhi" in text
    p = read_lammps_data(tmp / "first.data")
    assert p["id"].tolist() == list(range(1, 13)) and set(p["type"].tolist()) == {1}
    assert np.allclose(p["density"], 4000.0, rtol=1e-12, atol=0)
    assert np.array_equal(p["position"], np.array(bed_positions()))
    assert np.array_equal(p["radius"], np.full(12, R))


def test_export_csv_columns(source_run):
    tmp = source_run
    out = pdem("export", "src/particles.h5", "--format", "csv", "last.csv", cwd=tmp)
    assert out.returncode == 0, out.stderr
    head = (tmp / "last.csv").read_text().splitlines()[0]
    assert head == "id,type,x,y,z,radius,vx,vy,vz,wx,wy,wz"
    p = read_csv_packing(tmp / "last.csv")
    assert p["id"].tolist() == list(range(12)) and p["type"].tolist() == [0] * 12


@pytest.mark.parametrize("args, needles", [
    (["nope", "--format", "csv", "x.csv"], ["export: nope: no particles.h5"]),
    (["src", "--step", "7", "--format", "csv", "x.csv"], ["no frame at step 7"]),
    (["src", "--step", "-1", "--format", "csv", "x.csv"], ["--step = -1: must be >= 0"]),
    (["src", "--format", "csv", "nodir/x.csv"], ["nodir/x.csv: cannot write"]),
])
def test_export_errors(source_run, args, needles):
    out = pdem("export", *args, cwd=source_run)
    assert out.returncode == 2, (out.returncode, out.stderr)
    assert "Traceback" not in out.stderr
    for n in needles:
        assert n in out.stderr, (n, out.stderr)


LMP = next((b for b in ("lmp", "lmp_serial", "lmp_stable") if shutil.which(b)), None)


@pytest.mark.skipif(LMP is None, reason="no LAMMPS binary (lmp, lmp_serial, lmp_stable) on PATH")
def test_lammps_reads_the_exported_file(source_run):
    tmp = source_run
    out = pdem("export", "src", "--format", "lammps-data", "lmp.data", cwd=tmp)
    assert out.returncode == 0, out.stderr
    (tmp / "in.read").write_text("units si\natom_style sphere\nboundary f f f\n"
                                 "read_data lmp.data\nprint \"ATOMS $(atoms)\"\n"
                                 "write_data back.data\n")
    run = subprocess.run([LMP, "-in", "in.read", "-log", "none"], cwd=tmp, capture_output=True,
                         text=True, timeout=120)
    assert run.returncode == 0, run.stdout + run.stderr
    assert "ATOMS 12" in run.stdout
    # what LAMMPS writes back (write_data: image flags, Masses-free sphere style) reads as the
    # same packing
    mine, theirs = read_lammps_data(tmp / "lmp.data"), read_lammps_data(tmp / "back.data")
    for key in ("id", "type", "position", "velocity", "omega"):
        assert np.array_equal(mine[key], theirs[key]), key
    for key in ("radius", "density"):
        assert np.allclose(mine[key], theirs[key], rtol=1e-15, atol=0), key
