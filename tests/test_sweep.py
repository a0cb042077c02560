"""``python -m pdem sweep`` (pdem.app.sweep, sweep_impacts, sweep_members, sweep_report,
sweep_figures and pdem.analysis.tradeoff): option parsing, micro-benchmarks, outputs, MPI path,
seed members (resumption after a kill, adoption of hand-started folders, statistics)."""
from __future__ import annotations

import csv
import json
import math
import os
import signal
import time
from pathlib import Path
import subprocess
import sys

import numpy as np
import pytest

from pdem.analysis import tradeoff
from pdem.app import sweep as sw
from pdem.app import sweep_impacts, sweep_members, sweep_report
from pdem.engine import impacts
from pdem.engine.simulation import Simulation
from pdem.model import rayleigh_time
from pdem.scene import load_scene, parse_scene
from pdem.scene.writer import dump_toml

SMALL_PILE = Path(__file__).parent / "scenes" / "small_pile.toml"

from scene_blocks import ALUMINA_GLASS, interaction, plane

SMALL_SCENE = ("""# eight alumina spheres dropped into a glass box
[simulation]
duration = 0.01
max_impact_speed = 1.0
[domain]
lo = [-0.001, -0.001, -0.001]
hi = [0.03, 0.03, 0.05]
[contact]
stiffness_reduction = 10
"""
               + ALUMINA_GLASS
               + interaction("alumina", "alumina", 0.9, 0.3)
               + interaction("alumina", "glass", 0.8, 0.3)
               + plane((0, 0, 0), (0, 0, 1), "glass")
               + """[[particles]]
material = "alumina"
radius = 0.003
count = 8
arrangement = "lattice"
region = { lo = [0.0, 0.0, 0.0001], hi = [0.03, 0.03, 0.02] }
[output]
interval = 0.01
diagnostics_every = 20
""")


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
    assert tradeoff.pareto_front(pts) == [3, 0, 1, 4]


# ------------------------------------------------------------------------------------------
# tolerance and recommendation on constructed rows
# ------------------------------------------------------------------------------------------

def make_row(reduction, dt, wall, **kw):
    """A sweep row as ``sweep`` builds it before ``finalize``: accurate, stable, angle 30 deg."""
    row = {"reduction": reduction, "dt": dt, "dt_fraction": dt / 5e-6, "wall_seconds": wall,
           "stable": True, "impacts_stable": True, "restitution_error": 0.001,
           "max_overlap_ratio_impact": 0.005, "max_overlap_ratio_scene": 0.004,
           "elastic_energy_error": 0.0005, "tangential_restitution": 0.3,
           "angle_of_repose": 30.0, "steps_per_contact": 20.0}
    row.update(kw)
    return row


TOL = {"restitution": 0.01, "overlap": 0.01, "angle": 1.0}


def test_tolerance_limits_are_inclusive_and_each_failure_is_named():
    ok, failed = tradeoff.check_tolerance({**make_row(1, 1e-6, 10), "angle_error": 1.0,
                                     "max_overlap_ratio": 0.01, "restitution_error": 0.01,
                                     "tangential_restitution_error": 0.0}, TOL)
    assert ok and failed == []
    ok, failed = tradeoff.check_tolerance({**make_row(1, 1e-6, 10), "angle_error": 1.5,
                                     "max_overlap_ratio": 0.02, "restitution_error": 0.0101,
                                     "tangential_restitution_error": 0.0}, TOL)
    assert not ok
    assert failed == ["restitution 0.0101 > 0.01", "overlap 0.02 > 0.01", "angle 1.5 > 1"]


def test_unstable_rows_fail_whatever_their_numbers():
    base = {"angle_error": 0.0, "max_overlap_ratio": 0.001, "tangential_restitution_error": 0.0}
    ok, failed = tradeoff.check_tolerance({**make_row(1, 1e-6, 1, stable=False), **base}, TOL)
    assert not ok and failed == ["scene unstable"]
    ok, failed = tradeoff.check_tolerance({**make_row(1, 1e-6, 1, impacts_stable=False), **base}, TOL)
    assert not ok and failed == ["impacts stopped by the monitor"]


def test_unmeasured_values():
    """A NaN criterion fails the row, except an angle that was never measured (no pile)."""
    base = {"max_overlap_ratio": 0.001, "tangential_restitution_error": 0.0}
    ok, failed = tradeoff.check_tolerance({**make_row(1, 1e-6, 1, restitution_error=math.nan),
                                     "angle_error": 0.0, **base}, TOL)
    assert not ok and failed == ["restitution not measured"]
    ok, _ = tradeoff.check_tolerance({**make_row(1, 1e-6, 1, angle_of_repose=math.nan),
                                "angle_error": math.nan, **base}, TOL)
    assert ok
    ok, failed = tradeoff.check_tolerance({**make_row(1, 1e-6, 1), "angle_error": math.nan, **base}, TOL)
    assert not ok and failed == ["angle not measured"]


def test_recommendation_is_the_fastest_row_within_tolerance():
    rows = [make_row(1, 1e-6, 100.0),                                   # reference
            make_row(10, 5e-6, 8.0),                                    # within: recommended
            make_row(10, 1e-5, 4.0, restitution_error=0.5),             # faster, e off by 50 %
            make_row(100, 2e-5, 2.0, stable=False),                     # fastest, unstable
            make_row(10, 2e-6, 9.0, angle_of_repose=32.0)]              # angle off by 2 deg
    tradeoff.finalize(rows, TOL)
    assert [r["within_tolerance"] for r in rows] == [True, True, False, False, False]
    best = tradeoff.recommend(rows)
    assert (best["reduction"], best["dt"]) == (10, 5e-6)
    assert best["speedup"] == pytest.approx(100.0 / 8.0)
    assert rows[3]["speedup"] != rows[3]["speedup"]                      # NaN: unstable
    assert rows[4]["angle_error"] == pytest.approx(2.0)                 # against the reference


def test_recommendation_at_a_tighter_tolerance_moves_to_the_finer_step():
    rows = [make_row(1, 1e-6, 100.0, restitution_error=0.0001),
            make_row(10, 5e-6, 8.0, restitution_error=0.004),
            make_row(10, 2e-6, 20.0, restitution_error=0.001)]
    tradeoff.finalize(rows, TOL)
    assert tradeoff.recommend(rows)["dt"] == 5e-6
    tradeoff.finalize(rows, {**TOL, "restitution": 0.002})
    assert tradeoff.recommend(rows)["dt"] == 2e-6
    tradeoff.finalize(rows, {**TOL, "restitution": 0.00005})
    assert tradeoff.recommend(rows) is None


def test_recommendation_ties_and_no_scene():
    rows = [make_row(10, 5e-6, 8.0), make_row(1, 2e-6, 8.0), make_row(1, 1e-6, 8.0)]
    tradeoff.finalize(rows, TOL)
    best = tradeoff.recommend(rows)
    assert (best["reduction"], best["dt"]) == (1, 1e-6)   # equal times: real material, finer step
    rows = [make_row(1, 1e-6, math.nan), make_row(10, 5e-6, math.nan)]   # --no-scene
    tradeoff.finalize(rows, TOL)
    assert all(r["within_tolerance"] for r in rows) and tradeoff.recommend(rows) is None


def test_markdown_names_the_recommended_setting(tmp_path):
    rows = [make_row(1, 1e-6, 100.0), make_row(10, 5e-6, 8.0),
            make_row(10, 1e-5, 4.0, restitution_error=0.5)]
    for r in rows:
        r.update(restitution_error_pp=r["restitution_error"], restitution_error_pw=0.0,
                 particle_steps_per_second=1e6, reason="")
    tradeoff.finalize(rows, TOL)
    scene = parse_scene(SMALL_SCENE, name="small")
    md = sweep_report.write_markdown(rows, tmp_path / "sweep.md", scene=scene, command="pdem sweep",
                           tol=TOL, shortened="", notes=[], impact_speed=3.0)
    assert ("Fastest setting within the tolerances: **reduction 10, dt = 5e-06 s (1 t_R)**: "
            "8.0 s, 12.5x the full model") in md


def test_member_scene_round_trips():
    """Member 0 is the scene with the setting's reduction and step (and a checkpoint interval);
    member k adds k to every inlet's and generated block's seed."""
    b = load_scene("sandpile")
    text = dump_toml(sweep_members.member_doc("sandpile", 7, b.simulation.dt, 0))
    a = parse_scene(text, name="sandpile")
    assert a.contact.stiffness_reduction == 7.0
    assert a.materials == b.materials and a.walls == b.walls and a.particles == b.particles
    assert a.interactions == b.interactions and a.simulation == b.simulation
    assert a.inlets == b.inlets
    assert a.output.checkpoint_interval == sweep_members.CHECKPOINT_INTERVAL
    c = parse_scene(dump_toml(sweep_members.member_doc("sandpile-full", 1, 1e-6, 3, 0.5)))
    assert [i.seed for i in c.inlets] == [1 + 3] and c.simulation.duration == 0.5
    d = parse_scene(dump_toml(sweep_members.member_doc(str(SMALL_PILE), 1000, 2e-5, 2)))
    assert [p.seed for p in d.particles] == [1 + 2] and d.simulation.dt == 2e-5


# ------------------------------------------------------------------------------------------
# micro-benchmarks
# ------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def setup():
    return impacts.benchmark_setup(load_scene("sandpile"))


def test_rayleigh_time_scales_with_reduction():
    scene = load_scene("sandpile")
    assert rayleigh_time(scene, 1) == pytest.approx(1.657e-6, rel=1e-3)   # paper.md
    assert rayleigh_time(scene, 10) == pytest.approx(5.24e-6, rel=1e-3)


def test_micro_benchmarks_fine_step(setup):
    row = sweep_impacts.micro_benchmarks(setup, 10.0, 0.2 * 5.24e-6)
    assert row["impacts_stable"]
    assert row["restitution_error"] < 0.005
    assert row["steps_per_contact"] >= 15
    assert 0.005 < row["max_overlap_ratio_impact"] < 0.03          # ~1.4 % at E/10, 3 m/s
    assert abs(row["elastic_energy_error"]) < 0.005
    # oblique impact at 20 deg: Coulomb friction can reverse the contact-point velocity at most
    # by the full-sliding impulse, beta <= 3.5 mu (1 + e) / tan(theta) - 1 (see below); the
    # sphere sticks before it leaves (that bound is above 0), so the velocity reverses: beta > 0
    it = setup["pw"]
    sliding = 3.5 * it.friction * (1 + row["restitution_pw"]) / math.tan(
        math.radians(sweep_impacts.OBLIQUE_ANGLE_DEG)) - 1
    assert sliding > 0
    assert 0 < row["tangential_restitution"] < sliding


@pytest.mark.parametrize("angle", [45.0, 60.0, 75.0])
def test_oblique_impact_in_gross_sliding_matches_the_closed_form(setup, angle):
    """Above tan(theta) = 3.5 mu (1 + e) the sphere slides through the whole contact; the
    friction impulse is mu (1 + e) m v_n and changes the contact-point velocity
    u = v_t + R w_y by (1 + m R^2 / I) = 7/2 times that over m, so the tangential restitution
    beta = -u1 / u0 = 3.5 mu (1 + e) / tan(theta) - 1 (rigid-body impact with Coulomb friction:
    Walton 1993, in Thornton, Cummins & Cleary 2013, Powder Technol. 233:30-46, Eq. 5;
    Maw, Barber & Fawcett 1976, Wear 38:101-114, the large-angle limit), e the measured normal
    restitution."""
    it = setup["pw"]
    dt = 0.2 * rayleigh_time(load_scene("sandpile"), 10.0)
    res = impacts.run_impact(impacts.impact_scene_text(setup, 10.0, dt, "pw", angle_deg=angle), "pw",
                             Simulation)
    assert res["stable"]
    tan = math.tan(math.radians(angle))
    assert tan > 3.5 * it.friction * (1 + res["restitution"])
    beta = 3.5 * it.friction * (1 + res["restitution"]) / tan - 1
    assert res["tangential"] == pytest.approx(beta, abs=1e-9)


def test_micro_benchmarks_paper_step_is_flagged(setup):
    """The paper's reduced case (E/10, dt = 1e-5 s = 1.9 t_R): the monitor stops the head-on
    impact; measured without it, e is far off (about 1.5 instead of 0.98)."""
    row = sweep_impacts.micro_benchmarks(setup, 10.0, 1e-5)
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
    # The scene part is free fall: the lowest spheres start h above the floor and reach it after
    # sqrt(2 h / g), beyond the 2 ms run, and no two spheres touch, so no contact ever forms and
    # every scene run is stable, even at 2 t_R. The impacts at max_impact_speed (1 m/s) are
    # not stopped either, but 2 t_R resolves them with 2-3 steps and the restitution is off
    # by more than the 1 % tolerance.
    from pdem.engine.generate import build_particles
    p = build_particles(parse_scene(SMALL_SCENE))
    h = float((p["position"][:, 2] - p["radius"]).min())
    assert h > 0 and math.sqrt(2 * h / 9.81) > 0.002
    assert [r["stable"] for r in rows] == ["true"] * 4
    assert [r["scene_steps"] != "0" for r in rows] == [True] * 4
    assert [r["impacts_stable"] for r in rows] == ["true"] * 4
    assert [float(r["restitution_error"]) < 0.005 for r in rows] == [True, False, True, False]
    assert [float(r["restitution_error"]) > 0.01 for r in rows] == [False, True, False, True]
    assert [r["within_tolerance"] for r in rows] == ["true", "false", "true", "false"]
    # steps in contact: Hertz's duration of a head-on alumina impact at 1 m/s (the shorter of
    # the pp and pw ones), t_H = 2.87 (M*^2 / (R* E*^2 v))^(1/5) (Johnson 1985, Eq. 11.24),
    # over dt, to within a step (the contact starts at some phase of a step)
    m = 4 / 3 * math.pi * 0.003 ** 3 * 4000.0
    for r in rows:
        e_star = 380e9 / float(r["reduction"]) / (2 * (1 - 0.23 ** 2))   # two alumina spheres
        t_h = 2.87 * ((m / 2) ** 2 / (0.0015 * e_star ** 2 * 1.0)) ** 0.2  # M* = m/2, R* = R/2
        assert abs(int(r["steps_per_contact"]) - t_h / float(r["dt"])) <= 1, (r, t_h)
    assert float(rows[0]["restitution_error"]) < 0.01
    assert float(rows[0]["wall_seconds"]) > 0
    png = (tmp_path / "sw" / "sweep.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    md = (tmp_path / "sw" / "sweep.md").read_text()
    assert "## Recommendation" in md and "## What each coarser step costs" in md
    assert "shortened with --duration" in md
    assert (tmp_path / "sw" / "runs").is_dir()
    assert any((tmp_path / "sw" / "runs").glob("*/seed0/diagnostics.csv"))
    assert [r["seeds"] for r in rows] == ["1"] * 4
    assert [r["verdict"] for r in rows] == ["not measured"] * 4      # free fall: no pile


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
    run = next((tmp_path / "sw" / "runs").iterdir()) / "seed0"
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


# ------------------------------------------------------------------------------------------
# seeds: members, resumption, adoption, statistics (tests/scenes/small_pile.toml: 200 soft
# spheres collapse into a pile; 20000 steps of 2.5e-5 s to rest at about 0.48 s)
# ------------------------------------------------------------------------------------------

PILE_DT = "2.5e-5s"


def pile_sweep(out, *args, cwd, timeout=600):
    return pdem("sweep", SMALL_PILE, "--reduction", "1000", "--dt-fraction", PILE_DT, *args,
                "--out", out, cwd=cwd, timeout=timeout)


def last_positions(folder):
    from pdem.analysis.piles import frame_index, read_frame
    h5 = folder / "particles.h5"
    fr = read_frame(h5, frame_index(h5)[-1][0])
    return fr["position"][np.argsort(fr["id"])]


def test_resume_after_a_kill_continues_from_the_checkpoint(tmp_path):
    """A sweep killed (SIGKILL, with its member) after the member's first checkpoint picks the
    member up with --restart on the next call and ends exactly as an uninterrupted member."""
    args = ("--duration", "0.3")
    proc = subprocess.Popen([sys.executable, "-m", "pdem", "sweep", str(SMALL_PILE), "--reduction",
                             "1000", "--dt-fraction", PILE_DT, *args, "--out", "killed"],
                            cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    member = tmp_path / "killed" / "runs" / "r1000_dt2.5e-05" / "seed0"
    deadline = time.time() + 300
    while not (member / "checkpoint.h5").is_file() and time.time() < deadline:
        assert proc.poll() is None, "the sweep ended before its member wrote a checkpoint"
        time.sleep(0.2)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    assert not (member / "member.json").exists()
    os.utime(member / "diagnostics.csv", (time.time() - 600, time.time() - 600))  # not busy
    out = pile_sweep("killed", *args, cwd=tmp_path)
    assert out.returncode == 0, (out.stdout, out.stderr)
    assert "continuing from" in out.stdout
    assert "restart from" in (member / "run.log").read_text()
    ref = pile_sweep("whole", *args, cwd=tmp_path)
    assert ref.returncode == 0, (ref.stdout, ref.stderr)
    whole = tmp_path / "whole" / "runs" / "r1000_dt2.5e-05" / "seed0"
    a = json.loads((member / "member.json").read_text())
    b = json.loads((whole / "member.json").read_text())
    assert np.array_equal(last_positions(member), last_positions(whole))
    for key in ("steps", "angle_of_repose", "packing_fraction", "final_max_kinetic_energy",
                "time_to_rest", "removed", "compartments"):
        assert a[key] == b[key], key
    # the resumed member's wall time adds its two segments; both are finite and positive
    assert a["wall_seconds"] > 0 and b["wall_seconds"] > 0


def test_adopts_a_hand_started_folder_and_refuses_a_foreign_one(tmp_path):
    """A folder started by hand with `pdem run` whose scene.toml is another text of the same
    member scene (comments, seed written by hand, checkpoint_interval added) is adopted (its
    run continued, not restarted); a folder holding another scene stops the sweep, naming it."""
    text = SMALL_PILE.read_text()
    hand = text.replace("seed = 1\n", "seed = 2   # 1 + k, k = 1\n").replace(
        "[output]\n", "[output]\ncheckpoint_interval = 0.1\n").replace(
        "duration = 0.5", "duration = 0.12")
    initial = tmp_path / "initial"
    for k, scene_text in ((0, text.replace("[output]\n", "[output]\ncheckpoint_interval = 0.1\n")
                           .replace("duration = 0.5", "duration = 0.12")), (1, hand)):
        (initial / f"seed{k}").mkdir(parents=True)
        (initial / f"seed{k}" / "scene.toml").write_text(scene_text)
    run = pdem("run", initial / "seed1" / "scene.toml", "--out", initial / "seed1",
               "--duration", "0.06", cwd=tmp_path)
    assert run.returncode == 0, run.stderr
    os.utime(initial / "seed1" / "diagnostics.csv", (time.time() - 600, time.time() - 600))
    out = pile_sweep("sw", "--seeds", "2", "--duration", "0.12",
                     "--adopt", f"r1000_dt2.5e-05={initial}", cwd=tmp_path)
    assert out.returncode == 0, (out.stdout, out.stderr)
    assert (initial / "seed1" / "scene.toml").read_text() == hand          # never rewritten
    assert "restart from" in (initial / "seed1" / "run.log").read_text()
    m = json.loads((initial / "seed1" / "member.json").read_text())
    assert m["steps"] == 4800 and (initial / "seed0" / "member.json").is_file()
    assert not (tmp_path / "sw" / "runs").exists()
    # a second call reads both members back without running anything
    again = pile_sweep("sw", "--seeds", "2", "--duration", "0.12",
                       "--adopt", f"r1000_dt2.5e-05={initial}", cwd=tmp_path)
    assert again.returncode == 0 and again.stdout.count("(done before)") == 2
    # seed 2 of the inlet in seed0's folder: another scene
    foreign = tmp_path / "foreign"
    (foreign / "seed0").mkdir(parents=True)
    (foreign / "seed0" / "scene.toml").write_text(hand)
    bad = pile_sweep("sw2", "--duration", "0.12", "--adopt", f"r1000_dt2.5e-05={foreign}",
                     cwd=tmp_path)
    assert bad.returncode == 2, (bad.stdout, bad.stderr)
    assert str(foreign / "seed0") in bad.stderr and "different scene" in bad.stderr
    assert "[particles] differs" in bad.stderr
    assert (foreign / "seed0" / "scene.toml").read_text() == hand
    assert not (foreign / "seed0" / "diagnostics.csv").exists()


def test_three_seed_sweep_of_a_small_pile(tmp_path):
    """Two steps at reduction 1000, three seeds each, to the scene's end: the statistics in
    sweep.csv are those of the members' own numbers (over the members the stability monitor
    did not stop)."""
    from pdem.analysis import statistics as st
    out = pdem("sweep", SMALL_PILE, "--reduction", "1000", "--dt-fraction", "2e-5s,2.5e-5s",
               "--seeds", "3", "--out", "sw", cwd=tmp_path, timeout=900)
    assert out.returncode == 0, (out.stdout, out.stderr)
    rows = read_csv(tmp_path / "sw" / "sweep.csv")
    assert [r["seeds"] for r in rows] == ["3", "3"]
    ref, coarse = rows
    assert float(ref["dt"]) == 2e-5 and ref["verdict"] == "reference"
    for col in ("box_angle_mean", "box_angle_ci95", "box_left_angle_mean", "box_right_angle_ci95",
                "box_packing_fraction_mean", "time_to_rest_ci95", "angle_detectable_difference"):
        assert col in ref, col
    members = {}
    for r in rows:
        folder = tmp_path / "sw" / "runs" / f"r1000_dt{float(r['dt']):.3g}"
        ms = [json.loads((folder / f"seed{k}" / "member.json").read_text()) for k in range(3)]
        seeds = [parse_scene((folder / f"seed{k}" / "scene.toml").read_text()).particles[0].seed
                 for k in range(3)]
        assert seeds == [1, 2, 3]
        assert all((folder / f"seed{k}" / "pile-box.json").is_file() for k in range(3))
        ms = [m for m in ms if m["stable"]]
        assert len(ms) >= 2
        members[r["dt"]] = ms
        for q in ("angle_of_repose", "packing_fraction", "wall_seconds"):
            ci = st.mean_ci([m[q] for m in ms])
            assert float(r[f"{q}_mean"]) == pytest.approx(ci.mean, rel=1e-12), q
            t = st.t_quantile(0.975, len(ms) - 1)
            assert float(r[f"{q}_ci95"]) == pytest.approx(t * ci.sd / math.sqrt(len(ms)),
                                                          rel=1e-9), q
        assert float(r["angle_of_repose"]) == float(r["angle_of_repose_mean"])
        assert all(0.3 < m["packing_fraction"] < 0.7 for m in ms)
        assert all(5.0 < m["angle_of_repose"] < 45.0 for m in ms)
        rest = [m["time_to_rest"] for m in ms if m["time_to_rest"] is not None]
        assert rest and all(0.0 < t < 0.5 for t in rest)           # at rest before the end
    assert len({m["angle_of_repose"] for m in members[ref["dt"]]}) == len(members[ref["dt"]])
    d = st.welch([m["angle_of_repose"] for m in members[coarse["dt"]]],
                 [m["angle_of_repose"] for m in members[ref["dt"]]])
    assert float(coarse["angle_difference"]) == pytest.approx(d.diff, rel=1e-12)
    assert float(coarse["angle_difference_ci95"]) == pytest.approx(d.half, rel=1e-9)
    assert coarse["verdict"] == st.verdict(d.diff, d.half)
    for name in ("sweep.png", "angle.png", "pareto.png", "kinetic_energy.png", "piles.png"):
        assert (tmp_path / "sw" / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
    md = (tmp_path / "sw" / "sweep.md").read_text()
    assert "## The pile over the seeds" in md and "Student t, df = seeds - 1" in md
    assert coarse["verdict"] in md


def test_sweep_set_changes_the_scene_before_the_setting(tmp_path):
    """--set edits the scene as pdem run --set does; the setting's reduction and step then
    replace the scene's (a --set simulation.dt does not survive into a member)."""
    doc = sweep_members.member_doc("sandpile", 10.0, 2e-6, 1,
                                   overrides=["interactions.0.friction=0.3", "simulation.dt=7e-6"])
    assert doc["interactions"][0]["friction"] == 0.3
    assert doc["simulation"]["dt"] == 2e-6 and doc["contact"]["stiffness_reduction"] == 10.0
    assert doc["inlets"][0]["seed"] == 2
    out = pdem("sweep", "sandpile", "--reduction", "10", "--dt-fraction", "0.2", "--no-scene",
               "--set", "interactions.0.restitution=0.5", "--out", "sw", cwd=tmp_path)
    assert out.returncode == 0, (out.stdout, out.stderr)
    row = read_csv(tmp_path / "sw" / "sweep.csv")[0]
    assert float(row["restitution_requested_pp"]) == 0.5
    bad = pdem("sweep", "sandpile", "--no-scene", "--set", "interactions.0.frction=0.3",
               "--out", "sw2", cwd=tmp_path)
    assert bad.returncode == 2 and "frction" in bad.stderr and "Traceback" not in bad.stderr
