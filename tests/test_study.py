"""``python -m pdem study paper`` (pdem/app/study.py, pdem/app/study_report.py) and
scripts/reproduce_paper.py.

The end-to-end test runs the real embedded sandpile scenes for 0.002 s (2000 + 400 + 200 steps
of 4000 particles, about 20 s); the instability path uses the small tests/scenes/dense_box.toml
at a time step far beyond its stability limit.
"""
from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from pdem.analysis.piles import pile_geometry
from pdem.app.study import StudyCase, run_study

ROOT = Path(__file__).resolve().parents[1]
DENSE_BOX = ROOT / "tests" / "scenes" / "dense_box.toml"
SECTIONS = ["# pdem study", "## Setup", "## Stability", "## Cost: wall time and speed-up",
            "## Maximum kinetic energy (the paper's Figure 2)", "## Snapshots", "## Angle of repose",
            "## What the paper did not have", "## Files"]


def is_png(path: Path) -> bool:
    data = path.read_bytes()
    return data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 5000


@pytest.fixture(scope="module")
def short_study(tmp_path_factory):
    out = tmp_path_factory.mktemp("study") / "report"
    proc = subprocess.run([sys.executable, "-m", "pdem", "study", "paper", "--duration", "0.002",
                           "--out", str(out)], capture_output=True, text=True, timeout=300,
                          cwd=out.parent)
    return proc, out


def test_short_study_writes_the_report(short_study):
    proc, out = short_study
    assert proc.returncode == 0, proc.stdout + proc.stderr
    text = (out / "report.md").read_text()
    for s in SECTIONS:
        assert s in text, s
    assert "**Short look**" in text            # 0.002 s is far below the paper's 5 s
    assert "too short to judge" in text        # the paper's dt has not met a contact yet
    assert "![max kinetic energy](max_kinetic_energy.png)" in text
    assert "![final state](snapshot_final.png)" in text
    assert "snapshot_t0.50.png" not in text    # 0.5 s is beyond the duration
    assert is_png(out / "max_kinetic_energy.png")
    assert is_png(out / "snapshot_final.png")
    assert not (out / "snapshot_t0.50.png").exists()


def test_short_study_numbers(short_study):
    proc, out = short_study
    rec = json.loads((out / "study.json").read_text())
    assert rec["ok"] is True and rec["duration"] == 0.002 and rec["ranks"] == 1
    cases = {c["key"]: c for c in rec["cases"]}
    assert list(cases) == ["initial", "reduction1", "reduction1-paper-dt"]
    expect = {"initial": (1e-6, 1, 2000), "reduction1": (5e-6, 10, 400),
              "reduction1-paper-dt": (1e-5, 10, 200)}
    for key, (dt, red, steps) in expect.items():
        c = cases[key]
        assert c["status"] == "completed" and c["exit_code"] == 0
        assert c["dt"] == pytest.approx(dt) and c["stiffness_reduction"] == red
        assert c["steps"] == steps
        assert c["simulated_time"] == pytest.approx(0.002)
        assert c["wall_seconds"] > 0 and c["process_seconds"] > c["wall_seconds"]
        assert c["estimated_full_seconds"] == pytest.approx(5.0 / dt / c["steps_per_second"])
        # 2 ms of pouring: the fastest sphere is one of the first batch, inserted at t = 0 at
        # 1 m/s downwards and accelerated by g since; it enters during the first step, so it
        # misses up to one step of gravity (5e-5 relative in energy at dt = 1e-5 s)
        m = 4000.0 * 4.0 / 3.0 * 3.141592653589793 * 0.003 ** 3
        assert c["max_ke_final"] == pytest.approx(0.5 * m * (1.0 + 9.81 * 0.002) ** 2, rel=1e-4)
        assert c["final_state"]["settled"] is False          # still in the air, no contacts
        assert c["coordination_final"] == 0.0
        left = c["angle_of_repose"]["compartments"]["left"]
        assert left["bounds"] == [0.0, 0.2]
        # after 2 ms only the first batches of the pour exist, in the 8 cm wide inlet: too
        # narrow for two flanks, and the study says so instead of reporting an angle
        assert "too few surface columns" in left["error"]
        assert "too few particles" in c["angle_of_repose"]["compartments"]["right"]["error"]
        assert (out / key / "run.log").read_text().count("done:") == 1
    # the dt ratio the paper uses is 10 steps to 1, the reduction here 5 to 1
    comp = rec["comparison"]
    assert comp["reduction1"]["step_ratio"] == pytest.approx(5.0)
    assert comp["reduction1-paper-dt"]["step_ratio"] == pytest.approx(10.0)
    for key in ("reduction1", "reduction1-paper-dt"):
        s = comp[key]["speedup_wall_per_simulated_second"]
        w = cases["initial"]["wall_per_simulated_second"] / cases[key]["wall_per_simulated_second"]
        assert s == pytest.approx(w) and s > 0
    with open(out / "study.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert [r["key"] for r in rows] == list(cases)
    assert [int(r["steps"]) for r in rows] == [2000, 400, 200]
    assert all(r["status"] == "completed" for r in rows)


def test_unstable_case_is_a_finding_with_time_and_reason(tmp_path):
    """A case stopped by the stability monitor (exit 3) is reported, not a failure."""
    cases = [StudyCase("initial", "stable", str(DENSE_BOX), None, "test"),
             StudyCase("reduction1-paper-dt", "far too large dt", str(DENSE_BOX), 1.4e-4, "test")]
    lines = []
    rec = run_study(tmp_path / "s", duration=0.02, cases=cases, log=lines.append)
    assert rec["ok"] is True
    bad = rec["cases"][1]
    assert bad["status"] == "unstable" and bad["exit_code"] == 3
    assert 0 < bad["stopped_at"] < 0.02
    assert bad["simulated_time"] <= bad["stopped_at"] + 1e-12
    assert "overlap" in bad["reason"]
    text = (tmp_path / "s" / "report.md").read_text()
    assert "is unstable.** pdem's stability monitor stopped it at t = " in text
    assert f"{bad['stopped_at']:.4g}" in text
    assert "unstable, stopped at t =" in text
    good = rec["cases"][0]
    assert good["status"] == "completed" and good["simulated_time"] == pytest.approx(0.02, rel=1e-3)
    # dense_box: a plate at x = 0.08 splits the box [0, 0.12] in two compartments
    comps = good["angle_of_repose"]["compartments"]
    assert comps["left"]["bounds"] == [0.0, 0.08] and comps["right"]["bounds"] == [0.08, 0.12]
    assert is_png(tmp_path / "s" / "snapshot_final.png")
    assert any("unstable:" in ln for ln in lines)


def test_failed_case_makes_the_study_fail(tmp_path):
    cases = [StudyCase("initial", "missing", str(tmp_path / "nope.toml"), None, "test")]
    rec = run_study(tmp_path / "s", duration=0.001, cases=cases, log=lambda *a: None)
    assert rec["ok"] is False and rec["cases"][0]["status"] == "failed"
    assert "nope.toml" in rec["cases"][0]["reason"]
    assert "FAILED" in (tmp_path / "s" / "report.md").read_text()


def test_sandpile_geometry():
    from pdem.scene import load_scene
    geo = pile_geometry(load_scene("sandpile"))
    assert geo["long_axis"] == 0 and geo["up_axis"] == 2
    assert [c["bounds"] for c in geo["compartments"]] == [(0.0, 0.2), (0.2, 0.3)]
    assert geo["compartments"][0]["name"] == "left of the baffle"


@pytest.mark.parametrize("args,needle", [
    (["--cases", "bogus"], "unknown case(s) bogus"),
    (["--duration", "-1"], "--duration"),
    (["--ranks", "0"], "--ranks"),
])
def test_bad_options_exit_2(tmp_path, args, needle):
    out = subprocess.run([sys.executable, "-m", "pdem", "study", "paper", *args, "--out", "o"],
                         capture_output=True, text=True, cwd=tmp_path, timeout=60)
    assert out.returncode == 2, out.stderr
    assert needle in out.stderr and "Traceback" not in out.stderr
    assert not (tmp_path / "o").exists()


def test_study_under_an_mpi_launcher_exits_2(tmp_path, monkeypatch, capsys):
    """The study starts its cases under mpiexec itself (--ranks); started under one, it refuses."""
    from pdem.app import cli
    monkeypatch.setenv("PMI_SIZE", "2")
    assert cli.main(["study", "paper", "--out", str(tmp_path / "o")]) == 2
    assert "without mpiexec" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_reproduce_paper_wrapper_help():
    out = subprocess.run([sys.executable, str(ROOT / "scripts" / "reproduce_paper.py"), "--help"],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert "--duration" in out.stdout and "--ranks" in out.stdout and "--out" in out.stdout


def test_first_landing_time_matches_the_first_floor_contact():
    """The report's "first spheres land at t" (free fall, h = v0 t + g t^2 / 2) against the step
    at which the embedded pour scene's first wall contact appears in the simulation."""
    from pdem.scene import load_scene
    from pdem.engine.simulation import Simulation
    from pdem.analysis.piles import first_landing_time

    scene = load_scene("pour")
    predicted = first_landing_time(scene)
    inlet, floor_z = scene.inlets[0], 0.0
    h = inlet.region_lo[2] - floor_z
    v0 = -inlet.velocity[2]
    g = 9.81
    assert predicted == pytest.approx((((v0 * v0 + 2 * g * h) ** 0.5) - v0) / g, rel=1e-12)
    # the bound is reached by a sphere at the region's bottom; the real first batch has its
    # lowest sphere a little higher: predict its landing from where it was put, by the same law
    sim = Simulation(scene)
    while sim.n_owned == 0:
        sim.advance()
    n = sim.n_owned
    lowest = int(np.argmin(sim.local["position"][:n, 2]))
    r = sim.local["radius"][lowest]
    h1 = sim.local["position"][lowest, 2] - r - floor_z
    v1 = -sim.local["velocity"][lowest, 2]
    t1 = sim.time + (((v1 * v1 + 2 * g * h1) ** 0.5) - v1) / g
    assert predicted <= t1 < predicted + 0.01
    while sim.last_wall_contacts == 0 and sim.time < 2 * predicted:
        sim.advance()
    assert sim.last_wall_contacts > 0
    # contact is seen at the first step end past touching (and the half-kick offset of v1)
    assert t1 - sim.dt <= sim.time <= t1 + 2 * sim.dt
