"""``pdem calibrate`` (pdem.app.calibrate, pdem.analysis.calibration): the emulator and its
choices on a known noisy monotone response, the command on the embedded column-collapse scene
(an unseen target reached within its tolerance, the outputs, calibrated.toml loading, running
and differing only in the varied keys), resumption giving the uninterrupted result, and bad
targets and ranges refused with exit 2 naming the flag."""
from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from pdem.analysis import calibration as cal
from pdem.app.cli import main as cli_main

ROOT = Path(__file__).resolve().parent.parent
RESPONSE = ROOT / "docs" / "calibration" / "column-collapse-response.json"

try:
    import tomllib
except ModuleNotFoundError:  # pragma: no cover
    import tomli as tomllib  # type: ignore[no-redef]


def pdem(*args, cwd, timeout=900):
    return subprocess.run([sys.executable, "-m", "pdem", *map(str, args)], cwd=cwd,
                          capture_output=True, text=True, timeout=timeout)


# ------------------------------------------------------------------------------------------
# the method, on a known response with the column collapse's scatter
# ------------------------------------------------------------------------------------------

def _truth(r):
    """A monotone angle(rolling friction) shaped as the measured column collapse (8 to 30 deg)."""
    return 8.0 + 24.0 * (1.0 - math.exp(-r / 0.12))


def _calibrate(target, tol, seeds=3, budget=25, sd=3.4, seed=0):
    rng = np.random.default_rng(seed)
    t = [cal.Target("angle", target, tol)]
    us, ys, vs, gps = [], [], [], None
    for n in range(budget):
        u, _ = cal.propose(np.array(us).reshape(-1, 1), gps, t, 1)
        draws = _truth(0.3 * u[0]) + sd * rng.standard_normal(seeds)
        us.append(u)
        ys.append(draws.mean())
        vs.append(draws.var(ddof=1))
        pooled, _ = cal.pooled_variance(vs, [seeds] * len(vs))
        gps = [cal.fit_gp(np.array(us), ys, [seeds] * len(ys), pooled)]
        mode = cal.posterior(gps, t, 1)["mode"]
        if n + 1 >= len(cal.initial_design(1)) and cal.reached(gps, t, mode):
            return 0.3 * mode[0], n + 1
    return 0.3 * mode[0], None


def test_the_method_reaches_unseen_targets_in_a_bounded_number_of_evaluations():
    # the stopping rule is 95 % sure per target: most land within the tolerance, none far off
    errors = []
    for target in (15.0, 21.0, 27.0):
        r, n = _calibrate(target, 1.5)
        assert n is not None and n <= 25, (target, n)
        errors.append(abs(_truth(r) - target))
    assert max(errors) <= 1.5 * 1.5 and sum(e <= 1.5 for e in errors) >= 2, errors


def test_the_pooled_seed_variance_is_the_noise_and_the_emulator_knows_it():
    s2, dof = cal.pooled_variance([4.0, 9.0, math.nan], [3, 3, 1])
    assert (s2, dof) == (6.5, 4)
    u = np.linspace(0, 1, 6)[:, None]
    y = 10 + 5 * u[:, 0]
    gp = cal.fit_gp(u, y, [3] * 6, 9.0)
    _, s = gp.predict(u)
    # six evaluations of three seeds with sd 3: the mean is known to about 3/sqrt(3) at best
    assert np.all(s < 3.0 / math.sqrt(3)) and np.all(s > 0.3)
    gp_quiet = cal.fit_gp(u, y, [3] * 6, 0.01)
    assert np.all(gp_quiet.predict(u)[1] < s)


def test_two_parameters_against_one_target_give_a_correlated_posterior():
    # angle = 10 + 20 friction + 40 rolling: a ridge of equally good (friction, rolling)
    t = [cal.Target("angle", 26.0, 1.0)]
    u = cal.grid(2)[::97]
    y = 10 + 20 * u[:, 0] + 12 * u[:, 1]
    gp = cal.fit_gp(u, y, [3] * len(y), 1.0)
    post = cal.posterior([gp], t, 2)
    assert post["correlation"][0, 1] < -0.5
    assert post["hi95"][0] - post["lo95"][0] > 0.4


def test_the_proposals_are_deterministic():
    t = [cal.Target("angle", 20.0, 1.0)]
    u = np.array([[0.5], [0.25], [0.75]])
    gps = [cal.fit_gp(u, [20.0, 15.0, 26.0], [3, 3, 3], 4.0)]
    a = cal.propose(u, gps, t, 1)
    b = cal.propose(u.copy(), [cal.fit_gp(u, [20.0, 15.0, 26.0], [3, 3, 3], 4.0)], t, 1)
    assert np.array_equal(a[0], b[0]) and a[1] == b[1] == "most uncertain likelihood"


# ------------------------------------------------------------------------------------------
# the command on the column collapse
# ------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def calibration(tmp_path_factory):
    """An unseen target (20 +- 3 deg), rolling friction 0 to 0.3, two seeds, at most 6."""
    cwd = tmp_path_factory.mktemp("calibrate")
    out = pdem("calibrate", "column-collapse", "--target", "angle_of_repose=20+-3",
               "--vary", "rolling_friction=0.0:0.3", "--seeds", 2, "--budget", 6,
               "--confirm-seeds", 2, "--out", "cal", cwd=cwd)
    assert out.returncode == 0, out.stdout + out.stderr
    return cwd / "cal", out


def test_calibration_reaches_an_unseen_target_on_the_column_collapse(calibration):
    folder, out = calibration
    rec = json.loads((folder / "calibration.json").read_text())
    # two seeds of a 200-sphere pile scatter by 3-5 deg: six evaluations bring the emulator's
    # prediction at the calibrated point within the tolerance, not yet to 95 % certainty
    # (that rule is tested on the synthetic response above)
    assert rec["stopped"] in ("reached", "budget") and len(rec["evaluations"]) <= 6
    pred = rec["prediction"]["angle_of_repose"]
    assert abs(pred["mean"] - 20.0) <= 3.0 and pred["hit_probability"] > 0.5, pred
    # the measured response (docs/calibration/column-collapse-response.json, friction 0.5:
    # 18.3 deg at 0.1, 24.3 deg at 0.2) puts 20 +- 3 deg between about 0.03 and 0.25
    best = rec["best"]["rolling_friction"]
    assert 0.03 <= best <= 0.25, best
    # every evaluation: its seeds (fresh offsets), the measures, the wall time
    offsets = [m["offset"] for e in rec["evaluations"] for m in e["members"]]
    assert offsets == list(range(len(offsets)))
    for e in rec["evaluations"]:
        assert all(m["wall_seconds"] > 0 and math.isfinite(m["measures"]["angle_of_repose"])
                   for m in e["members"])
    conf = rec["confirmation"][0]
    assert [m["offset"] for m in conf["members"]] == [1_000_000, 1_000_001]
    assert "progress" in rec and "best so far" in out.stdout and "left" in out.stdout
    for name in ("report.md", "measures.png", "convergence.png", "posterior.png"):
        assert (folder / name).is_file(), name
    report = (folder / "report.md").read_text()
    assert "Confirmation with fresh seeds" in report and "credible interval" in report


def test_calibrated_toml_differs_only_in_the_varied_keys_and_runs(calibration, tmp_path):
    folder, _ = calibration
    from pdem.scene import embedded_scene_text, load_scene
    best = json.loads((folder / "calibration.json").read_text())["best"]["rolling_friction"]
    new = tomllib.loads((folder / "calibrated.toml").read_text())
    old = tomllib.loads(embedded_scene_text("column-collapse"))
    for i, entry in enumerate(old["interactions"]):
        assert new["interactions"][i].pop("rolling_friction") == best
        entry.pop("rolling_friction")
    assert new == old
    scene = load_scene(folder / "calibrated.toml")
    assert scene.particles[0].seed == 1
    run = pdem("run", folder / "calibrated.toml", "--steps", 20, "--no-frames", "--out", "r",
               cwd=tmp_path)
    assert run.returncode == 0, run.stderr


def test_remeasure_measures_the_recorded_members_again_without_running_them(calibration,
                                                                             tmp_path):
    """A record whose first member carries a wrong angle (as one made by a measure since fixed)
    gets the members' angles back from their folders; nothing is run again."""
    import shutil
    folder, _ = calibration
    work = tmp_path / "w"
    shutil.copytree(folder.parent, work)
    path = work / "cal" / "calibration.json"
    good = json.loads(path.read_text())
    rec = json.loads(path.read_text())
    rec["evaluations"][0]["members"][0]["measures"]["angle_of_repose"] = 99.0
    rec["evaluations"][0]["measures"]["angle_of_repose"]["mean"] = 99.0
    rec["evaluations"][0]["measures"]["angle_of_repose"]["variance"] = 3000.0
    rec["pooled_variance"]["angle_of_repose"]["variance"] = 1000.0
    path.write_text(json.dumps(rec))
    runs_before = sorted(p.stat().st_mtime for p in (work / "cal").rglob("diagnostics.csv"))
    n = len(good["evaluations"])
    out = pdem("calibrate", "column-collapse", "--target", "angle_of_repose=20+-3", "--vary",
               "rolling_friction=0.0:0.3", "--seeds", 2, "--budget", n, "--confirm-seeds", 2,
               "--resume", "--remeasure", "--out", "cal", cwd=work)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "remeasured evaluation 1" in out.stdout and "99 ->" in out.stdout, out.stdout
    assert f"remeasured {n} evaluation(s), 1 changed" in out.stdout
    again = json.loads(path.read_text())
    assert [e["measures"] for e in again["evaluations"]] == \
        [e["measures"] for e in good["evaluations"]]
    assert again["remeasured"][-1]["changed"][0].startswith("evaluation 1 (")
    # the scatter the report quotes is the members' again, not the record's stale one
    assert again["pooled_variance"] == good["pooled_variance"]
    assert "Measured again" in (work / "cal" / "report.md").read_text()
    assert sorted(p.stat().st_mtime for p in (work / "cal").rglob("diagnostics.csv")) == \
        runs_before
    alone = pdem("calibrate", "column-collapse", "--target", "angle_of_repose=20+-3", "--vary",
                 "rolling_friction=0.0:0.3", "--remeasure", "--out", "cal", cwd=work)
    assert alone.returncode == 2 and "--remeasure" in alone.stderr and "--resume" in alone.stderr


def test_members_run_side_by_side_give_the_same_evaluations(calibration, tmp_path):
    """--jobs 2 runs an evaluation's two seeds at once: the first three evaluations are those
    of the calibration that ran them one after the other (the proposals are deterministic and
    every run is)."""
    folder, _ = calibration
    out = pdem("calibrate", "column-collapse", "--target", "angle_of_repose=20+-3", "--vary",
               "rolling_friction=0.0:0.3", "--seeds", 2, "--budget", 3, "--confirm-seeds", 0,
               "--jobs", 2, "--out", "cal", cwd=tmp_path)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "calibrate: stopped (budget spent after 3 evaluation(s))" in out.stdout

    def key(rec):
        return [(e["parameters"], e["why"], e["measures"],
                 [(m["offset"], m["measures"]) for m in e["members"]])
                for e in rec["evaluations"][:3]]
    a = json.loads((folder / "calibration.json").read_text())
    b = json.loads((tmp_path / "cal" / "calibration.json").read_text())
    assert key(a) == key(b)


def test_resumption_gives_the_uninterrupted_result(tmp_path):
    common = ["calibrate", "column-collapse", "--target", "angle_of_repose=25+-1",
              "--vary", "rolling_friction=0.0:0.3", "--seeds", 1, "--duration", 0.2,
              "--confirm-seeds", 1]
    whole = pdem(*common, "--budget", 4, "--out", "whole", cwd=tmp_path)
    assert whole.returncode == 0, whole.stderr
    part = pdem(*common, "--budget", 2, "--out", "part", cwd=tmp_path)
    assert part.returncode == 0, part.stderr
    again = pdem(*common, "--budget", 4, "--out", "part", cwd=tmp_path)
    assert again.returncode == 2 and "--resume" in again.stderr
    # stopped after the members of evaluation 1 ended but before the record took it in: the
    # resumed calibration proposes that point again and reads its member folder
    path = tmp_path / "part" / "calibration.json"
    rec = json.loads(path.read_text())
    rec["evaluations"], rec["progress"] = rec["evaluations"][:1], rec["progress"][:1]
    path.write_text(json.dumps(rec))
    resumed = pdem(*common, "--budget", 4, "--resume", "--out", "part", cwd=tmp_path)
    assert resumed.returncode == 0, resumed.stderr
    a = json.loads((tmp_path / "whole" / "calibration.json").read_text())
    b = json.loads((tmp_path / "part" / "calibration.json").read_text())

    def key(rec):
        return [(e["parameters"], e["why"], e["measures"]) for e in rec["evaluations"]]
    assert key(a) == key(b) and len(a["evaluations"]) == 4
    assert a["best"] == b["best"] and a["posterior"] == b["posterior"]
    other = pdem(*common[:-2], "--seeds", 2, "--budget", 4, "--resume", "--out", "part",
                 cwd=tmp_path)
    assert other.returncode == 2 and "seeds" in other.stderr


# ------------------------------------------------------------------------------------------
# bad input: exit 2 naming the flag
# ------------------------------------------------------------------------------------------

BASE = ["calibrate", "column-collapse", "--out", "never"]


@pytest.mark.parametrize("extra, needle", [
    (["--target", "angle_of_repose=32", "--vary", "friction=0.1:0.9"], "--target"),
    (["--target", "angle_of_repose=32+-0", "--vary", "friction=0.1:0.9"], "--target"),
    (["--target", "angle_of_repose=120+-1", "--vary", "friction=0.1:0.9"], "--target"),
    (["--target", "slope=32+-1", "--vary", "friction=0.1:0.9"], "--target slope"),
    (["--target", "angle_of_repose=abc+-1", "--vary", "friction=0.1:0.9"], "--target"),
    (["--vary", "friction=0.1:0.9"], "--target"),
    (["--target", "angle_of_repose=32+-1", "--vary", "friction=0.9:0.1"], "--vary"),
    (["--target", "angle_of_repose=32+-1", "--vary", "friction=-0.5:0.5"], "--vary"),
    (["--target", "angle_of_repose=32+-1", "--vary", "friction"], "--vary"),
    (["--target", "angle_of_repose=32+-1", "--vary", "restitution=0.5:1.5"], "--vary"),
    (["--target", "angle_of_repose=32+-1", "--vary", "stiffness=1:2"], "--vary"),
    (["--target", "angle_of_repose=32+-1", "--vary", "alumina-steel.friction=0.1:0.9"],
     "--vary"),
    (["--target", "angle_of_repose=32+-1"], "--vary"),
    (["--target", "angle_of_repose=32+-1", "--vary", "friction=0.1:0.9", "--seeds", "0"],
     "--seeds"),
    (["--target", "angle_of_repose=32+-1", "--vary", "friction=0.1:0.9", "--budget", "0"],
     "--budget"),
    (["--target", "angle_of_repose=32+-1", "--vary", "friction=0.1:0.9", "--jobs", "0"],
     "--jobs"),
    (["--target", "angle_of_repose=32+-1", "--vary", "friction=0.1:0.9", "--reduction",
      "0.5"], "--reduction"),
])
def test_bad_targets_and_ranges_exit_2_naming_the_flag(extra, needle, capsys, tmp_path,
                                                       monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert cli_main(BASE + extra) == 2
    err = capsys.readouterr().err
    assert needle in err and "Traceback" not in err, err
    assert not (tmp_path / "never").exists()


def test_rolling_friction_of_a_scene_without_rolling_resistance_is_refused(capsys, tmp_path,
                                                                          monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert cli_main(["calibrate", "sandpile", "--target", "angle_of_repose=32+-1", "--vary",
                     "rolling_friction=0:0.3", "--out", "never"]) == 2
    assert "--vary rolling_friction" in capsys.readouterr().err


def test_one_pair_of_materials_is_one_key():
    from pdem.app.calibrate import parse_vary
    from pdem.scene import embedded_scene_text, load_scene
    doc = tomllib.loads(embedded_scene_text("column-collapse"))
    scene = load_scene("column-collapse")
    assert parse_vary("glass-alumina.friction=0.1:0.9", doc, scene).keys == \
        ("interactions.1.friction",)
    assert parse_vary("friction=0.1:0.9", doc, scene).keys == \
        ("interactions.0.friction", "interactions.1.friction")
    assert parse_vary("materials.alumina.density=3800:4200", doc, scene).keys == \
        ("materials.alumina.density",)


def test_each_experiment_scene_offers_its_own_measures_as_targets():
    """The drum, the lifted cylinder and the hopper name the measures their runs write; a pile
    names none of them, and a measure of another experiment is refused."""
    from pdem.app.calibrate import measure_names, parse_target
    from pdem.scene import load_scene
    expected = {"rotating-drum": {"drum_angle"},
                "cylinder-lift": {"heap_angle", "heap_com_angle"},
                "hopper": {"hopper_rate"}, "sandpile": set()}
    experiment = {"drum_angle", "heap_angle", "heap_com_angle", "hopper_rate"}
    for name, mine in expected.items():
        scene = load_scene(name)
        assert set(measure_names(scene)) & experiment == mine, name
    t = parse_target("drum_angle=40+-2", load_scene("rotating-drum"))
    assert (t.name, t.value, t.tolerance) == ("drum_angle", 40.0, 2.0)
    with pytest.raises(Exception, match="unknown measure 'drum_angle'"):
        parse_target("drum_angle=40+-2", load_scene("sandpile"))
    with pytest.raises(Exception, match="outside"):
        parse_target("hopper_rate=-0.1+-0.01", load_scene("hopper"))


def test_an_experiment_measure_is_read_from_the_members_json(tmp_path):
    """measure() takes a drum's mean angle, a heap's two angles and a hopper's rate from the
    file the member's run wrote, and is NaN where the run wrote none."""
    from pdem.app.calibrate_members import measure
    (tmp_path / "drum.json").write_text(json.dumps({"mean_angle_deg": 41.5, "std_angle_deg": 3}))
    (tmp_path / "heap.json").write_text(json.dumps({"angle_deg": 18.8, "com_angle_deg": 26.3}))
    assert measure({}, "drum_angle", tmp_path) == 41.5
    assert (measure({}, "heap_angle", tmp_path), measure({}, "heap_com_angle", tmp_path)) == \
        (18.8, 26.3)
    assert math.isnan(measure({}, "hopper_rate", tmp_path))
    assert math.isnan(measure({}, "drum_angle", None))
