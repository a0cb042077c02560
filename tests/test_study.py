"""``python -m pdem study paper`` (pdem/app/study.py, study_report.py, study_figures.py) and
scripts/reproduce_paper.py.

The runs use a soft variant of tests/scenes/small_pile.toml (:func:`soft_pile`: 200 spheres
collapse into a pile in 0.5 s, 20000 steps at 2.5e-5 s for "initial", a few seconds a member):
a 2-seed study end to end, the report while members are missing (running elsewhere, stopped,
not started), adoption of folders run by hand, the refused paper step reported without running
and run with --force, a failed member. The steps of the real sandpile-full (the accepted step
search) are checked without running it.
"""
from __future__ import annotations

import csv
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from pdem.analysis import statistics as st
from pdem.analysis.piles import pile_geometry
from pdem.app import study
from pdem.app.errors import UsageError
from pdem.app.sweep_members import MemberError, check_folder, member_doc, member_scene
from pdem.scene import load_scene
from pdem.scene.writer import dump_toml

ROOT = Path(__file__).resolve().parents[1]
SMALL_PILE = ROOT / "tests" / "scenes" / "small_pile.toml"
CASES = "initial=2.5e-5,reduction1-paper-dt=1e-4,reduction1=5e-5"
DT = {"initial": 2.5e-5, "reduction1": 5e-5}
SECTIONS = ["# pdem study paper", "## The paper's question", "## Members",
            "## The pile over the seeds", "## Against initial",
            "## What each step does to an impact", "## Maximum kinetic energy (the paper's Figure 2)",
            "## Side views", "## Definitions", "## Files"]
QUANTITIES = ("angle_of_repose", "packing_fraction", "time_to_rest", "final_max_kinetic_energy",
              "wall_seconds", "particle_steps_per_second")


def soft_pile(folder: Path, overlap: float = 0.2) -> Path:
    """small_pile.toml with its file's moduli divided by 1000 and stiffness_reduction = 1, so
    the study's R = 1, 10, 100 are the small pile at E / 1000, / 10^4, / 10^5; with
    [stability] max_overlap_ratio = ``overlap`` (at E / 10^4 the landing spheres overlap about
    5 % of their radius)."""
    text = SMALL_PILE.read_text()
    for a, b in (("380e9", "380e6"), ("154e9", "154e6"), ("70e9", "70e6"), ("28e9", "28e6"),
                 ("stiffness_reduction = 1000", "stiffness_reduction = 1")):
        assert a in text
        text = text.replace(a, b)
    if overlap is not None:
        text += f"\n[stability]\nmax_overlap_ratio = {overlap}\n"
    path = folder / "soft_pile.toml"
    path.write_text(text)
    return path


def pdem(*args, cwd, timeout=600):
    return subprocess.run([sys.executable, "-m", "pdem", *map(str, args)], cwd=cwd,
                          capture_output=True, text=True, timeout=timeout)


def read_csv(path):
    with open(path, newline="") as fh:
        return {r["key"]: r for r in csv.DictReader(fh)}


def num(cell: str) -> float:
    """A study.csv number; '' (not measured) is NaN."""
    return float(cell) if cell != "" else float("nan")


def is_png(path: Path) -> bool:
    data = path.read_bytes()
    return data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 5000


def members(folder: Path, n: int) -> list:
    return [json.loads((folder / f"seed{k}" / "member.json").read_text()) for k in range(n)]


@pytest.fixture(scope="module")
def two_seeds(tmp_path_factory):
    """A 2-seed study of the soft pile: initial, the refused paper step, reduction 1."""
    root = tmp_path_factory.mktemp("study")
    scene = soft_pile(root)
    proc = pdem("study", "paper", "--scene", scene, "--cases", CASES, "--seeds", "2",
                "--out", "s", cwd=root)
    return proc, root / "s", scene


# ------------------------------------------------------------------------------------------
# end to end
# ------------------------------------------------------------------------------------------

def test_two_seed_study_numbers_are_the_members(two_seeds):
    proc, out, scene = two_seeds
    assert proc.returncode == 0, proc.stdout + proc.stderr
    rows = read_csv(out / "study.csv")
    assert list(rows) == ["initial", "reduction1-paper-dt", "reduction1"]
    values = {}
    for key, red in (("initial", 1), ("reduction1", 10)):
        r = rows[key]
        assert (r["seeds"], r["seeds_finished"], r["seeds_unstable"], r["missing"]) == ("2", "2", "0", "")
        folder = out / "runs" / key
        ms = members(folder, 2)
        assert all(m["stable"] for m in ms)
        scenes = [load_scene(folder / f"seed{k}" / "scene.toml") for k in range(2)]
        assert [s.particles[0].seed for s in scenes] == [1, 2]
        assert all(s.contact.stiffness_reduction == red and s.simulation.dt == DT[key]
                   for s in scenes)
        assert [m["steps"] for m in ms] == [int(round(0.5 / DT[key]))] * 2
        for q in QUANTITIES:
            ci = st.mean_ci([m[q] for m in ms])
            assert num(r[f"{q}_mean"]) == pytest.approx(ci.mean, rel=1e-12, nan_ok=True), q
            assert num(r[f"{q}_ci95"]) == pytest.approx(ci.half, rel=1e-9, nan_ok=True), q
        ci = st.mean_ci([m["compartments"]["box"]["left_angle"] for m in ms])
        assert float(r["box_left_angle_mean"]) == pytest.approx(ci.mean, rel=1e-12)
        values[key] = ms
    assert rows["initial"]["verdict"] == "reference"
    d = st.welch([m["angle_of_repose"] for m in values["reduction1"]],
                 [m["angle_of_repose"] for m in values["initial"]])
    r1 = rows["reduction1"]
    assert float(r1["angle_difference"]) == pytest.approx(d.diff, rel=1e-12)
    assert float(r1["angle_difference_ci95"]) == pytest.approx(d.half, rel=1e-9)
    detect = st.detectable_difference(d.se, d.df)
    assert float(r1["angle_detectable_difference"]) == pytest.approx(detect, rel=1e-9)
    assert r1["verdict"] == st.verdict(d.diff, d.half)
    ratio = (np.mean([m["wall_seconds"] for m in values["initial"]])
             / np.mean([m["wall_seconds"] for m in values["reduction1"]]))
    assert float(r1["wall_time_ratio"]) == pytest.approx(ratio, rel=1e-9)
    text = (out / "report.md").read_text()
    for s in SECTIONS:
        assert s in text, s
    assert "Incomplete" not in text and "Short look" not in text
    said = (f"a 10x stiffness reduction changes the angle of repose by {d.diff:+.2f} +- "
            f"{d.half:.2f} deg (2 seeds each): "
            + ("indistinguishable at 95 %." if abs(d.diff) <= d.half else "it differs at 95 %."))
    assert said in text
    assert f"These seeds detect a true difference of {detect:.2f} deg" in text
    steps = DT["reduction1"] / DT["initial"]
    assert (f"It takes {steps:.3g} times fewer steps"
            + (f" and {ratio:.2f} times less wall time" if ratio >= 1
               else f" and {1 / ratio:.2f} times more wall time")) in text
    for name in ("max_kinetic_energy.png", "snapshot_final.png"):
        assert is_png(out / name), name
        assert f"({name})" in text
    rec = json.loads((out / "study.json").read_text())
    assert rec["ok"] is True and rec["seeds"] == 2
    assert [m["seed"] for m in rec["cases"][0]["members"]] == [0, 1]
    # rounds: seed 0 of every case before seed 1 of any
    log = proc.stdout
    assert log.index("reduction1 seed 0") < log.index("initial seed 1")


def test_refused_paper_step_is_reported_not_run(two_seeds):
    from pdem.app.sweep_impacts import micro_benchmarks, start_up_refusal
    from pdem.engine.impacts import benchmark_setup
    proc, out, scene_path = two_seeds
    assert proc.returncode == 0, proc.stderr
    r = read_csv(out / "study.csv")["reduction1-paper-dt"]
    assert (r["refused"], r["run"], r["seeds"], r["seeds_finished"]) == ("true", "false", "0", "0")
    assert r["angle_of_repose_mean"] == "" and r["verdict"] == ""
    assert not (out / "runs" / "reduction1-paper-dt").exists()
    scene = load_scene(scene_path)
    refusal = start_up_refusal(scene, 10, 1e-4)
    assert refusal and r["refusal"] == refusal
    micro = micro_benchmarks(benchmark_setup(scene), 10, 1e-4)
    for c in ("restitution_pp", "restitution_error_pp", "restitution_pw", "elastic_energy_error"):
        assert float(r[c]) == micro[c], c
    text = (out / "report.md").read_text()
    assert f"> {refusal}" in text
    assert ("pdem's start-up check refuses this step, so it was not run (`--force` runs it); at "
            f"1.5 m/s its head-on particle-particle impact comes back with e = "
            f"{micro['restitution_pp']:.4g} for the requested 0.5") in text
    assert "| reduction1-paper-dt | - | - | not run: refused at start-up" in text


# ------------------------------------------------------------------------------------------
# missing members, adoption, resumption
# ------------------------------------------------------------------------------------------

def test_report_with_missing_members_and_adopted_folders(two_seeds, tmp_path):
    """Adopted folders: a finished `pdem run` folder without member.json (its scene.toml
    written by hand) is read, a folder whose diagnostics were just written is left alone as
    running, a stopped one is listed (--no-run) and then continued; the report says what is
    missing and its numbers are the finished members' only."""
    proc, out, scene = two_seeds
    assert proc.returncode == 0, proc.stderr
    runs = tmp_path / "runs"
    shutil.copytree(out / "runs" / "initial", runs / "initial")
    shutil.copytree(out / "runs" / "reduction1", runs / "r10")
    hand = runs / "initial" / "seed1"
    (hand / "member.json").unlink()
    text = (hand / "scene.toml").read_text()
    assert "\nseed = 2\n" in text
    (hand / "scene.toml").write_text("# started by hand\n" + text.replace("seed = 2", "seed = 2  # 1 + k"))
    old = time.time() - 600
    os.utime(hand / "diagnostics.csv", (old, old))
    busy = runs / "initial" / "seed2"
    busy.mkdir()
    (busy / "scene.toml").write_text(dump_toml(member_doc(str(scene), 1, 2.5e-5, 2)))
    lines = (runs / "initial" / "seed0" / "diagnostics.csv").read_text().splitlines()
    (busy / "diagnostics.csv").write_text("\n".join(lines[:100]) + "\n")
    stopped = runs / "r10" / "seed2"
    stopped.mkdir()
    (stopped / "scene.toml").write_text(dump_toml(member_doc(str(scene), 10, 5e-5, 2)))
    part = pdem("run", stopped / "scene.toml", "--out", stopped, "--duration", "0.1", cwd=tmp_path)
    assert part.returncode == 0, part.stderr
    os.utime(stopped / "diagnostics.csv", (old, old))
    before = {p: p.stat().st_mtime for p in runs.rglob("*") if p.suffix != ".json"}
    adopt = ["--adopt", f"initial={runs / 'initial'}", "--adopt", f"reduction1={runs / 'r10'}"]
    rep = pdem("study", "paper", "--scene", scene, "--cases", CASES, "--seeds", "3", *adopt,
               "--no-run", "--out", "rep", cwd=tmp_path)
    assert rep.returncode == 0, rep.stdout + rep.stderr
    assert not (tmp_path / "rep" / "runs").exists()
    assert {p: p.stat().st_mtime for p in runs.rglob("*") if p.suffix != ".json"} == before
    assert not (hand / "member.json").exists() and not (busy / "member.json").exists()
    rows, full = read_csv(tmp_path / "rep" / "study.csv"), read_csv(out / "study.csv")
    assert rows["initial"]["missing"] == "seed 2: running"
    assert rows["reduction1"]["missing"] == "seed 2: stopped"
    for key in ("initial", "reduction1"):
        assert (rows[key]["seeds"], rows[key]["seeds_finished"]) == ("3", "2")
        for c in ("angle_of_repose_mean", "angle_of_repose_ci95", "packing_fraction_mean",
                  "angle_difference", "verdict"):
            assert rows[key][c] == full[key][c], (key, c)
    text = (tmp_path / "rep" / "report.md").read_text()
    assert "**Incomplete: 4 of 6 member(s) have finished.**" in text
    assert "seed 2: running elsewhere (at t = " in text and "| **2 of 3** |" in text
    assert "seed 2: stopped at t = 0.1 s of 0.5 s; the next run of the study continues it" in text
    assert "--no-run: nothing was run" in text
    # without --no-run: the hand folder is read (now recorded), the running one left alone,
    # the stopped one continued from its checkpoint
    os.utime(busy / "diagnostics.csv")
    again = pdem("study", "paper", "--scene", scene, "--cases", CASES, "--seeds", "3", *adopt,
                 "--out", "rep", cwd=tmp_path)
    assert again.returncode == 0, again.stdout + again.stderr
    assert again.stdout.count("(done before)") == 4
    assert (hand / "member.json").is_file() and not (busy / "member.json").exists()
    assert (busy / "diagnostics.csv").read_text().count("\n") == 100
    assert "restart from" in (stopped / "run.log").read_text()
    assert json.loads((stopped / "member.json").read_text())["steps"] == 10000
    rows = read_csv(tmp_path / "rep" / "study.csv")
    assert (rows["reduction1"]["seeds_finished"], rows["reduction1"]["missing"]) == ("3", "")
    assert rows["initial"]["missing"] == "seed 2: running"
    assert "**Incomplete: 5 of 6 member(s) have finished.**" in (tmp_path / "rep" / "report.md").read_text()


def test_a_folder_of_another_scene_stops_the_study(tmp_path):
    scene = soft_pile(tmp_path)
    foreign = tmp_path / "foreign" / "seed0"
    foreign.mkdir(parents=True)
    (foreign / "scene.toml").write_text(dump_toml(member_doc(str(scene), 1, 2.5e-5, 5)))
    out = pdem("study", "paper", "--scene", scene, "--cases", "initial=2.5e-5",
               "--adopt", f"initial={foreign.parent}", "--out", "o", cwd=tmp_path)
    assert out.returncode == 2, out.stdout + out.stderr
    assert str(foreign) in out.stderr and "different scene" in out.stderr
    assert not (tmp_path / "o").exists() and sorted(os.listdir(foreign)) == ["scene.toml"]


def test_hand_written_sandpile_members_are_adopted(tmp_path):
    """The full-stiffness members started by hand from sandpile-full's text (seed = 1 + k,
    checkpoint_interval added; for reduction 1 the dt and stiffness_reduction lines edited)
    hold the study's members: initial (R 1, 1e-6 s) and reduction1 (R 10, 5e-6 s)."""
    from pdem.scene import embedded_scene_text
    base = embedded_scene_text("sandpile-full")
    assert "\nseed = 1\n" in base and "\ndt = 1e-6 " in base
    for key, red, dt in (("initial", 1, 1e-6), ("reduction1", 10, 5e-6)):
        for k in range(3):
            text = base.replace("\nseed = 1\n", f"\nseed = {1 + k}\n").replace(
                "\n[output]\n", "\n[output]\ncheckpoint_interval = 0.1\n")
            if red != 1:
                text = text.replace("\ndt = 1e-6 ", "\ndt = 5e-6 ").replace(
                    "\nstiffness_reduction = 1 ", "\nstiffness_reduction = 10 ")
            folder = tmp_path / key / f"seed{k}"
            folder.mkdir(parents=True)
            (folder / "scene.toml").write_text(text)
            check_folder(folder, member_scene(member_doc("sandpile-full", red, dt, k), folder))
            with pytest.raises(MemberError, match="different scene"):
                check_folder(folder, member_scene(member_doc("sandpile-full", red, dt, k + 1),
                                                  folder))


def test_forced_paper_step_runs_and_an_unstable_member_is_a_finding(tmp_path):
    """With --force the refused step runs (pdem run --force); at the pile's default overlap
    limit the monitor stops it: reported with its time and reason, not a failure."""
    scene = soft_pile(tmp_path, overlap=None)
    out = pdem("study", "paper", "--scene", scene, "--cases", "reduction1-paper-dt=1e-4",
               "--force", "--out", "o", cwd=tmp_path)
    assert out.returncode == 0, out.stdout + out.stderr
    member = tmp_path / "o" / "runs" / "reduction1-paper-dt" / "seed0"
    assert "--force" in (member / "run.log").read_text().splitlines()[0]
    m = json.loads((member / "member.json").read_text())
    assert m["stable"] is False and "overlap" in m["reason"]
    row = read_csv(tmp_path / "o" / "study.csv")["reduction1-paper-dt"]
    assert (row["refused"], row["run"], row["seeds_finished"], row["seeds_unstable"]) == \
        ("true", "true", "1", "1")
    text = (tmp_path / "o" / "report.md").read_text()
    assert "every finished member (1) was stopped as unstable; no pile to compare." in text
    assert f"- reduction1-paper-dt seed 0 unstable: stopped as unstable: {m['reason']}" in text
    assert "This study has no \"initial\" case" in text


def test_a_failed_member_makes_the_study_fail(tmp_path):
    scene = soft_pile(tmp_path)
    folder = tmp_path / "o" / "runs" / "initial" / "seed0"
    folder.mkdir(parents=True)
    (folder / "scene.toml").write_text(dump_toml(member_doc(str(scene), 1, 2.5e-5, 0)))
    (folder / "checkpoint.h5").write_bytes(b"not a checkpoint")
    out = pdem("study", "paper", "--scene", scene, "--cases", "initial=2.5e-5", "--out", "o",
               cwd=tmp_path)
    assert out.returncode == 1, out.stdout + out.stderr
    text = (tmp_path / "o" / "report.md").read_text()
    assert "- initial seed 0 failed: " in text and "--restart" in text
    assert read_csv(tmp_path / "o" / "study.csv")["initial"]["missing"] == "seed 0: failed"
    assert json.loads((tmp_path / "o" / "study.json").read_text())["ok"] is False


# ------------------------------------------------------------------------------------------
# the cases' steps
# ------------------------------------------------------------------------------------------

def test_accepted_steps_of_the_paper_sandpile():
    """reduction 1's largest accepted step is the embedded sandpile's 5e-6 s; reduction 2's is
    1e-5 s; the paper's 1e-5 s at reduction 1 is refused."""
    scene = load_scene("sandpile-full")
    cases = study.parse_cases("reduction1-paper-dt,reduction1,reduction2")
    plans = {p["key"]: p for p in study.plan_cases(scene, cases, log=lambda *a: None)}
    assert plans["reduction1"]["dt"] == load_scene("sandpile").simulation.dt == 5e-6
    s = plans["reduction1"]["search"]
    assert s["start"] == 1e-5 and 5e-6 <= s["bisection"] < 6e-6 and s["refusal"]
    assert plans["reduction2"]["dt"] == 1e-5
    assert plans["reduction2"]["search"]["start"] == pytest.approx(1e-5 * 10 ** 0.5)
    assert 1e-5 <= plans["reduction2"]["search"]["bisection"] < 2e-5
    assert not plans["reduction1"]["refusal"] and not plans["reduction2"]["refusal"]
    paper = plans["reduction1-paper-dt"]
    assert paper["dt"] == 1e-5 and "mis-resolves" in paper["refusal"]
    assert paper["micro"]["restitution_error_pp"] > 0.1
    assert "rounded down to 5e-06 s" in plans["reduction1"]["dt_source"]


@pytest.mark.parametrize("x,expect", [(5.33e-6, 5e-6), (5e-6, 5e-6), (1e-5, 1e-5),
                                      (1.33e-5, 1e-5), (9.99e-5, 9e-5), (1.0, 1.0),
                                      (0.000102, 1e-4), (2.9999e-3, 2e-3)])
def test_round_down(x, expect):
    assert study.round_down(x) == expect


def test_parse_cases():
    keys = [c.key for c in study.parse_cases(None)]
    assert keys == ["initial", "reduction1-paper-dt", "reduction1", "reduction2"]
    chosen = study.parse_cases("reduction2, initial=2e-6")
    assert [(c.key, c.reduction, c.dt) for c in chosen] == [("initial", 1.0, 2e-6),
                                                            ("reduction2", 100.0, None)]
    for bad, needle in (("bogus", "unknown case 'bogus'"), ("initial=x", "not a step"),
                        ("initial=-1e-6", "positive"), (" , ", "no case")):
        with pytest.raises(UsageError, match=needle):
            study.parse_cases(bad)


@pytest.mark.parametrize("args,needle", [
    (["--cases", "bogus"], "unknown case 'bogus'"),
    (["--duration", "-1"], "--duration"),
    (["--ranks", "0"], "--ranks"),
    (["--seeds", "0"], "--seeds"),
    (["--rest-ke", "0"], "--rest-ke"),
    (["--adopt", "nodir"], "CASE=DIR"),
    (["--cases", "initial", "--adopt", "reduction2=d"], "no such case"),
])
def test_bad_options_exit_2(tmp_path, capsys, args, needle):
    from pdem.app import cli
    assert cli.main(["study", "paper", *args, "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert needle in err and "Traceback" not in err
    assert not (tmp_path / "o").exists()


def test_study_under_an_mpi_launcher_exits_2(tmp_path, monkeypatch, capsys):
    """The study starts its members under mpiexec itself (--ranks); started under one, it refuses."""
    from pdem.app import cli
    monkeypatch.setenv("PMI_SIZE", "2")
    assert cli.main(["study", "paper", "--out", str(tmp_path / "o")]) == 2
    assert "without mpiexec" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_reproduce_paper_wrapper_help():
    out = subprocess.run([sys.executable, str(ROOT / "scripts" / "reproduce_paper.py"), "--help"],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    for opt in ("--duration", "--ranks", "--out", "--seeds", "--adopt", "--cases", "--no-run"):
        assert opt in out.stdout, opt


def test_sandpile_geometry():
    geo = pile_geometry(load_scene("sandpile"))
    assert geo["long_axis"] == 0 and geo["up_axis"] == 2
    assert [c["bounds"] for c in geo["compartments"]] == [(0.0, 0.2), (0.2, 0.3)]
    assert geo["compartments"][0]["name"] == "left of the baffle"


def test_first_landing_time_matches_the_first_floor_contact():
    """The first spheres' landing time (free fall, h = v0 t + g t^2 / 2) against the step at
    which the embedded pour scene's first wall contact appears in the simulation."""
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


def test_set_changes_every_member_and_is_in_the_command(tmp_path):
    """--set applies to each member's scene before its case's stiffness and step; the report's
    command carries it, so the study can be rerun as it was."""
    scene = soft_pile(tmp_path)
    out = pdem("study", "paper", "--scene", scene, "--cases", "initial=2.5e-5", "--seeds", "2",
               "--duration", "0.01", "--set", "interactions.0.friction=0.45", "--out", "o",
               cwd=tmp_path)
    assert out.returncode == 0, out.stdout + out.stderr
    for k in range(2):
        member = load_scene(str(tmp_path / "o" / "runs" / "initial" / f"seed{k}" / "scene.toml"))
        assert member.interactions[0].friction == 0.45
    plain = load_scene(str(scene))
    assert plain.interactions[0].friction != 0.45
    assert "--set 'interactions.0.friction=0.45'" in (tmp_path / "o" / "report.md").read_text()
    bad = pdem("study", "paper", "--scene", scene, "--set", "interactions.0.friction=-1",
               "--out", "b", cwd=tmp_path)
    assert bad.returncode == 2 and "friction" in bad.stderr and "Traceback" not in bad.stderr
    assert not (tmp_path / "b").exists()
