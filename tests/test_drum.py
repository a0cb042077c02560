"""The rotating drum's dynamic angle of repose (pdem.analysis.drum): the free-surface fit on
point sets with a known surface (a circle segment below a tilted line), the drum found in a
scene, and a short run of the embedded rotating-drum scene that writes drum.json."""
from __future__ import annotations

import json
import math
import re
import subprocess
import sys

import numpy as np
import pytest

from pdem.analysis.drum import drum_geometry, measure_drum, surface_angle
from pdem.analysis.piles import frame_index
from pdem.scene import load_scene

R_DRUM = 0.05
R = 0.003


def segment(angle_deg, axis, depth=0.01, n=20000, seed=0):
    """Sphere centres filling the circle segment of a drum (radius R_DRUM, centre 0, axis along
    ``axis``) below the line through the point ``depth`` below the centre at slope
    tan(angle), in the coordinates s = (x . (up x axis)), z = x . up: every sphere's top
    (z + R) is on or below the line, and the top-most sphere of a thin column touches it."""
    rng = np.random.default_rng(seed)
    up = np.array([0.0, 0.0, 1.0])
    a = np.asarray(axis, float)
    h = np.cross(up, a)
    s = rng.uniform(-R_DRUM, R_DRUM, n)
    z = rng.uniform(-R_DRUM, R_DRUM, n)
    y = rng.uniform(R, 0.03 - R, n)
    line = -depth + math.tan(math.radians(angle_deg)) * s
    keep = (np.hypot(s, z) <= R_DRUM - R) & (z + R <= line)
    pos = s[keep, None] * h + z[keep, None] * up + y[keep, None] * a
    return pos, np.full(keep.sum(), R)


@pytest.mark.parametrize("angle", [5.0, 20.0, 35.0])
@pytest.mark.parametrize("axis", [(0.0, 1.0, 0.0), (0.0, -1.0, 0.0), (1.0, 0.0, 0.0)])
def test_the_surface_angle_of_a_circle_segment_is_the_line_s(angle, axis):
    pos, rad = segment(angle, axis)
    fit = surface_angle(pos, rad, (0.0, 0.0, 0.0), axis, (0.0, 0.0, 1.0))
    assert fit["angle_deg"] == pytest.approx(angle, abs=0.5)
    assert fit["rms_residual"] < 0.2 * R and fit["n_points"] >= 4


def test_the_angle_is_positive_where_the_shell_lifts_the_bed():
    # omega along +y: the shell rises at -x (omega x (-x) = +z), so a bed high at -x has a
    # positive angle about +y and a negative one about -y
    pos, rad = segment(25.0, (0.0, 1.0, 0.0))
    assert pos[np.argmax(pos[:, 2]), 0] < 0.0
    down = surface_angle(pos, rad, (0.0, 0.0, 0.0), (0.0, -1.0, 0.0), (0.0, 0.0, 1.0))
    assert down["angle_deg"] == pytest.approx(-25.0, abs=0.5)


def test_only_the_middle_of_the_surface_is_fitted():
    # a flat surface that bends up next to the shell at one end (x = -0.045 m, s = +0.045 m):
    # the full fit tilts up toward it, the
    # middle 60 % does not
    pos, rad = segment(0.0, (0.0, 1.0, 0.0))
    lip = np.array([[-0.045 + 0.002 * k, 0.015, 0.0 + 0.004 * (10 - k)] for k in range(6)])
    pos, rad = np.vstack([pos, lip]), np.concatenate([rad, np.full(6, R)])
    mid = surface_angle(pos, rad, (0, 0, 0), (0, 1, 0), (0, 0, 1))
    full = surface_angle(pos, rad, (0, 0, 0), (0, 1, 0), (0, 0, 1), middle=1.0)
    assert abs(mid["angle_deg"]) < 0.5 and full["angle_deg"] > 3.0


def test_too_few_surface_points_is_an_error():
    with pytest.raises(ValueError, match="free-surface point"):
        surface_angle([[0.0, 0.0, -0.04], [0.001, 0.0, -0.04]], [R, R], (0, 0, 0), (0, 1, 0),
                      (0, 0, 1))


def test_the_embedded_drum_is_found_and_its_froude_number_is_the_comment_s():
    scene = load_scene("rotating-drum")
    geo = drum_geometry(scene)
    assert geo is not None and geo["name"] == "drum"
    assert np.allclose(geo["axis"], [0, 1, 0]) and np.allclose(geo["across"], [-1, 0, 0])
    fr = geo["omega"] ** 2 * geo["radius"] / 9.81
    stated = float(re.search(r"Froude number ([0-9.e-]+)", scene.description).group(1))
    assert fr == pytest.approx(stated, rel=0.01) and 1e-3 <= fr <= 1e-2
    assert drum_geometry(load_scene("sandpile")) is None


def test_a_static_or_vertical_cylinder_is_no_drum():
    from dataclasses import replace
    scene = load_scene("rotating-drum")
    drum = scene.walls[0]
    static = replace(scene, walls=(replace(drum, rotation=None),) + scene.walls[1:])
    assert drum_geometry(static) is None
    upright = replace(drum, end2=(0.0, 0.0, 0.03),
                      rotation=replace(drum.rotation, omega=(0.0, 0.0, 1.0)))
    assert drum_geometry(replace(scene, walls=(upright,))) is None


def test_a_short_drum_run_writes_drum_json(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "pdem", "run", "rotating-drum", "--duration",
                           "0.3", "--set", "output.interval=0.1", "--out", str(tmp_path / "d")],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "dynamic angle of repose, drum (Fr = 0.0051)" in proc.stdout
    assert "not steady" in proc.stdout
    result = json.loads((tmp_path / "d" / "drum.json").read_text())
    assert not (tmp_path / "d" / "pile.json").exists()
    assert result["steady"] is False and result["frames_measured"] == 1
    assert result["frames"][0]["time"] == pytest.approx(0.3)
    assert math.isfinite(result["mean_angle_deg"])
    # the same frames measured from an earlier spin-up: mean and spread over 0.1 - 0.3 s
    frames = frame_index(tmp_path / "d" / "particles.h5")
    late = measure_drum(tmp_path / "d", load_scene("rotating-drum"), frames, spin_up=0.1)
    angles = [f["angle_deg"] for f in late["frames"]]
    assert late["steady"] and [f["time"] for f in late["frames"]] == pytest.approx([0.1, 0.2, 0.3])
    assert late["mean_angle_deg"] == pytest.approx(np.mean(angles))
    assert late["std_angle_deg"] == pytest.approx(np.std(angles, ddof=1))
