"""``python -m pdem sweep`` (pdem.sweep): option parsing, micro-benchmarks, outputs, MPI path."""
from __future__ import annotations

import csv
import math
import subprocess
import sys

import pytest

from pdem import sweep as sw
from pdem.scene import load_scene, parse_scene

SMALL_SCENE = """# eight alumina spheres dropped into a glass box
[simulation]
duration = 0.01
max_impact_speed = 1.0
[domain]
lo = [-0.001, -0.001, -0.001]
hi = [0.03, 0.03, 0.05]
[contact]
stiffness_reduction = 10
[materials.alumina]
density = 4000.0
youngs_modulus = 380e9
shear_modulus = 154e9
poisson_ratio = 0.23
[materials.glass]
density = 2500.0
youngs_modulus = 70e9
shear_modulus = 28e9
poisson_ratio = 0.25
[[interactions]]
materials = ["alumina", "alumina"]
restitution = 0.9
friction = 0.3
[[interactions]]
materials = ["alumina", "glass"]
restitution = 0.8
friction = 0.3
[[walls]]
kind = "plane"
point = [0.0, 0.0, 0.0]
normal = [0.0, 0.0, 1.0]
material = "glass"
[[particles]]
material = "alumina"
radius = 0.003
count = 8
arrangement = "lattice"
region = { lo = [0.0, 0.0, 0.0001], hi = [0.03, 0.03, 0.02] }
[output]
interval = 0.01
diagnostics_every = 20
"""


def pdem(*args, cwd, timeout=300):
    return subprocess.run([sys.executable, "-m", "pdem", *map(str, args)], cwd=cwd,
                          capture_output=True, text=True, timeout=timeout)


def read_csv(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


# ------------------------------------------------------------------------------------------
# parsing
# ------------------------------------------------------------------------------------------

def test_parse_tolerance():
    assert sw.parse_tolerance("restitution=1%,overlap=0.5%,angle=1deg") == pytest.approx(
        {"restitution": 0.01, "overlap": 0.005, "angle": 1.0})
    assert sw.parse_tolerance("energy=0.02") == {"energy": 0.02}
    for bad in ("restitution", "speed=1%", "overlap=x%", "overlap=2deg", "angle=-1deg"):
        with pytest.raises(sw.SweepError):
            sw.parse_tolerance(bad)


def test_parse_steps_and_list():
    assert sw.parse_steps("0.2, 1,1e-5s") == [("fraction", 0.2), ("fraction", 1.0),
                                              ("seconds", 1e-5)]
    assert sw.parse_list("10,1,10", "reduction", 1.0) == [1.0, 10.0]
    for bad in ("0", "-1", "x", ""):
        with pytest.raises(sw.SweepError):
            sw.parse_steps(bad)
    with pytest.raises(sw.SweepError):
        sw.parse_list("0.5", "reduction", 1.0)


def test_pareto_front():
    pts = [(1.0, 0.5), (2.0, 0.1), (3.0, 0.2), (0.5, 0.9), (4.0, 0.01)]
    assert sw.pareto_front(pts) == [3, 0, 1, 4]


def test_scene_text_with_reduction_round_trips():
    text = sw.scene_text_with_reduction("sandpile", 7)
    a, b = parse_scene(text, name="sandpile"), load_scene("sandpile")
    assert a.contact.stiffness_reduction == 7.0
    assert a.materials == b.materials and a.walls == b.walls and a.particles == b.particles
    assert a.interactions == b.interactions and a.simulation == b.simulation


# ------------------------------------------------------------------------------------------
# micro-benchmarks
# ------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def setup():
    return sw.benchmark_setup(load_scene("sandpile"))


def test_rayleigh_time_scales_with_reduction():
    scene = load_scene("sandpile")
    assert sw.rayleigh_time(scene, 1) == pytest.approx(1.657e-6, rel=1e-3)   # paper.md
    assert sw.rayleigh_time(scene, 10) == pytest.approx(5.24e-6, rel=1e-3)


def test_micro_benchmarks_fine_step(setup):
    row = sw.micro_benchmarks(setup, 10.0, 0.2 * 5.24e-6)
    assert row["impacts_stable"]
    assert row["restitution_error"] < 0.005
    assert row["steps_per_contact"] >= 15
    assert 0.005 < row["max_overlap_ratio_impact"] < 0.03          # ~1.4 % at E/10, 3 m/s
    assert abs(row["elastic_energy_error"]) < 0.005
    assert -1.0 <= row["tangential_restitution"] <= 1.0


def test_micro_benchmarks_paper_step_is_flagged(setup):
    """The paper's reduced case (E/10, dt = 1e-5 s = 1.9 t_R): the monitor stops the head-on
    impact; measured without it, e is far off (about 1.5 instead of 0.98)."""
    row = sw.micro_benchmarks(setup, 10.0, 1e-5)
    assert not row["impacts_stable"]
    assert "energy rose" in row["_micro_reason"]
    assert row["restitution_error"] > 0.2
    assert row["elastic_energy_error"] > 0.05


# ------------------------------------------------------------------------------------------
# the command
# ------------------------------------------------------------------------------------------

def test_sweep_command_outputs(tmp_path):
    (tmp_path / "small.toml").write_text(SMALL_SCENE)
    out = pdem("sweep", "small.toml", "--reduction", "1,10", "--dt-fraction", "0.2,2",
               "--duration", "0.002", "--out", "sw", cwd=tmp_path)
    assert out.returncode == 0, (out.stdout, out.stderr)
    rows = read_csv(tmp_path / "sw" / "sweep.csv")
    assert len(rows) == 4
    for col in ("reduction", "dt_fraction", "dt", "wall_seconds", "restitution_error",
                "max_overlap_ratio", "stable", "steps_per_contact", "elastic_energy_error",
                "tangential_restitution", "particle_steps_per_second",
                "final_max_kinetic_energy", "angle_of_repose", "within_tolerance"):
        assert col in rows[0], col
    assert [float(r["reduction"]) for r in rows] == [1, 1, 10, 10]
    assert float(rows[0]["dt_fraction"]) == pytest.approx(0.2)
    assert all(r["stable"] in ("true", "false") for r in rows)
    assert float(rows[0]["restitution_error"]) < 0.01
    assert float(rows[0]["wall_seconds"]) > 0
    png = (tmp_path / "sw" / "sweep.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    md = (tmp_path / "sw" / "sweep.md").read_text()
    assert "## Recommendation" in md and "## What each coarser step costs" in md
    assert "shortened with --duration" in md
    assert (tmp_path / "sw" / "runs").is_dir()
    assert any((tmp_path / "sw" / "runs").glob("*/diagnostics.csv"))


def test_sweep_paper_paragraph(tmp_path):
    out = pdem("sweep", "sandpile", "--reduction", "1,10", "--dt-fraction", "1e-6s,1e-5s",
               "--no-scene", "--out", "sw", cwd=tmp_path)
    assert out.returncode == 0, (out.stdout, out.stderr)
    md = (tmp_path / "sw" / "sweep.md").read_text()
    assert "reduction 10 at dt = 1e-5 s (1.91 t_R" in md
    assert "restitution off by" in md and "stability monitor stops such impacts" in md
    assert "skipped with --no-scene" in md


def test_sweep_bad_options(tmp_path):
    for args in (["--tolerance", "speed=1"], ["--reduction", "0.5"], ["--dt-fraction", "x"],
                 ["--ranks", "0"], ["--duration", "-1"]):
        out = pdem("sweep", "two-spheres", *args, "--no-scene", "--out", "sw", cwd=tmp_path)
        assert out.returncode == 2, (args, out.stderr)
        assert "Traceback" not in out.stderr


def test_sweep_under_mpiexec(tmp_path):
    (tmp_path / "small.toml").write_text(SMALL_SCENE)
    out = pdem("sweep", "small.toml", "--reduction", "10", "--dt-fraction", "0.5",
               "--duration", "0.001", "--ranks", "2", "--out", "sw", cwd=tmp_path, timeout=600)
    assert out.returncode == 0, (out.stdout, out.stderr)
    rows = read_csv(tmp_path / "sw" / "sweep.csv")
    assert len(rows) == 1 and rows[0]["stable"] == "true"
    assert int(rows[0]["scene_steps"]) > 0 and float(rows[0]["wall_seconds"]) > 0
    run = next((tmp_path / "sw" / "runs").iterdir())
    assert (run / "scene.toml").is_file() and (run / "diagnostics.csv").is_file()
    assert "2 rank(s)" in (run / "run.log").read_text()


def test_sweep_records_refused_settings(tmp_path):
    """A step that pdem's start-up check refuses (here 2.5 t_R: the impacts at 1 m/s are
    mis-resolved) is a row with refused = true and the refusal as its reason; its scene part is
    not run, its micro-benchmarks still are, and the sweep finishes (exit 0)."""
    (tmp_path / "small.toml").write_text(SMALL_SCENE)
    out = pdem("sweep", "small.toml", "--reduction", "10", "--dt-fraction", "0.2,2.5",
               "--duration", "0.001", "--out", "sw", cwd=tmp_path)
    assert out.returncode == 0, (out.stdout, out.stderr)
    fine, coarse = read_csv(tmp_path / "sw" / "sweep.csv")
    assert fine["refused"] == "false" and float(fine["wall_seconds"]) > 0
    assert coarse["refused"] == "true" and coarse["wall_seconds"] == ""
    assert coarse["reason"].startswith("refused at start-up: dt = ")
    assert "mis-resolves a 1 m/s impact" in coarse["reason"]
    assert "largest step within tolerance" in coarse["reason"]
    assert coarse["within_tolerance"] == "false"
    assert float(coarse["restitution_error"]) > 0.1       # what the step does, still measured
    assert not (tmp_path / "sw" / "runs" / f"r10_dt{float(coarse['dt']):.3g}").exists()
    md = (tmp_path / "sw" / "sweep.md").read_text()
    assert "pdem refuses the coarser step at start-up" in md
    assert "| refused |" in md and "no: refused at start-up" in md
