"""The lifted cylinder's heap angle (pdem.analysis.heap): both methods (flank of the radial
surface profile, centre of mass of a cone) on synthetic cones of known angle, the lifted
cylinder found in a scene, and a short run of the embedded cylinder-lift scene that writes
heap.json."""
from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from pdem.analysis.heap import heap_angle, heap_geometry
from pdem.scene import load_scene

UP = (0.0, 0.0, 1.0)


def cone(angle_deg, radius, base=0.06, n=300000, seed=0, floor=0.0, centre=(0.01, -0.02)):
    """Centres of spheres of ``radius`` filling the cone of base radius ``base`` [m] and slope
    ``angle_deg`` on the floor at height ``floor`` (axis through ``centre``): every sphere lies
    on the floor or above (z >= radius) and its top below the cone's surface."""
    rng = np.random.default_rng(seed)
    h = base * math.tan(math.radians(angle_deg))
    rho = base * np.sqrt(rng.uniform(0.0, 1.0, n))      # uniform over the disc
    phi = rng.uniform(0.0, 2.0 * math.pi, n)
    z = rng.uniform(0.0, h, n)
    keep = (z >= radius) & (z + radius <= h * (1.0 - rho / base))
    pos = np.stack([centre[0] + rho * np.cos(phi), centre[1] + rho * np.sin(phi),
                    floor + z], axis=1)[keep]
    return pos, np.full(len(pos), radius)


@pytest.mark.parametrize("angle", [20.0, 30.0, 40.0])
def test_the_flank_fit_of_a_cone_of_spheres_gives_its_angle(angle):
    pos, rad = cone(angle, 0.003, floor=0.01)
    m = heap_angle(pos, rad, (0.01, -0.02, 0.0), UP, floor=0.01)
    assert m["angle_deg"] == pytest.approx(angle, abs=0.5)
    assert m["n_points"] >= 30 and m["rms_residual"] < 0.001


@pytest.mark.parametrize("angle", [20.0, 30.0, 40.0])
def test_the_centre_of_mass_of_a_full_cone_gives_its_angle(angle):
    # volume elements filling the whole cone (tiny spheres): zbar = h / 4, <rho^2> = 3 R^2 / 10
    pos, rad = cone(angle, 1e-6, n=400000, seed=1)
    m = heap_angle(pos, rad, (0.01, -0.02, 0.0), UP, column_width=0.003)
    h = 0.06 * math.tan(math.radians(angle))
    assert m["com_height"] == pytest.approx(h / 4.0, rel=0.01)
    assert m["cone_radius"] == pytest.approx(0.06, rel=0.01)
    assert m["com_angle_deg"] == pytest.approx(angle, abs=0.5)
    assert m["angle_deg"] == pytest.approx(angle, abs=0.5)


def test_spheres_that_rolled_away_do_not_count_in_the_centre_of_mass():
    pos, rad = cone(30.0, 1e-6, n=200000, seed=2)
    far = np.array([[0.01 + 0.2, -0.02, 1e-6], [0.01 - 0.15, -0.02, 1e-6]])
    m0 = heap_angle(pos, rad, (0.01, -0.02, 0.0), UP, column_width=0.003)
    m1 = heap_angle(np.vstack([pos, far]), np.concatenate([rad, [1e-6, 1e-6]]),
                    (0.01, -0.02, 0.0), UP, column_width=0.003)
    assert m1["n_heap"] == m0["n_heap"] and m1["com_angle_deg"] == m0["com_angle_deg"]


def test_a_flat_layer_is_no_heap():
    x, y = np.meshgrid(np.arange(-0.05, 0.05, 0.006), np.arange(-0.05, 0.05, 0.006))
    pos = np.stack([x.ravel(), y.ravel(), np.full(x.size, 0.003)], axis=1)
    with pytest.raises(ValueError, match="no heap"):
        heap_angle(pos, np.full(len(pos), 0.003), (0, 0, 0), UP)


def test_the_embedded_lifted_cylinder_is_found():
    geo = heap_geometry(load_scene("cylinder-lift"))
    assert geo is not None and geo["name"] == "tube" and geo["floor"] == 0.0
    assert np.allclose(geo["up"], UP) and geo["lift_stop"] == 5.3
    for other in ("sandpile", "rotating-drum"):
        assert heap_geometry(load_scene(other)) is None


def test_a_short_lift_run_writes_heap_json(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "pdem", "run", "cylinder-lift", "--duration",
                           "0.25", "--out", str(tmp_path / "h")],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "heap angle of repose" in proc.stdout
    assert "not at rest: the cylinder is still being lifted" in proc.stdout
    result = json.loads((tmp_path / "h" / "heap.json").read_text())
    assert not (tmp_path / "h" / "pile.json").exists()
    assert result["lifted"] is False and result["time"] == pytest.approx(0.25)
    assert math.isfinite(result["angle_deg"]) and math.isfinite(result["com_angle_deg"])
