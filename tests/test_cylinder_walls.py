"""Finite cylinder walls (pdem.core.walls.cylinder_separation) against closed forms.

* Geometry: the separation and normal of points inside, outside, on the axis and beyond the
  ends, for each side, computed here from the cylinder's definition.
* A sphere at rest in a horizontal cylinder (inner side) sits at its bottom under the wall force
  m g, pressed in by the static Hertz overlap delta = (m g / (4/3 E* sqrt(R)))^(2/3) (Johnson
  1985, Contact Mechanics, sec. 4.2, with R* = R: the wall is locally flat).
* An elastic (e = 1) impact on the inner surface, head-on and oblique without friction, returns
  the sphere's kinetic energy.
* A sphere rolling without slipping inside a horizontal cylinder is a pendulum of length
  R_c - R with the inertia 7/5 m: small oscillations have the period
  T = 2 pi sqrt(7 (R_c - R) / (5 g)) (e.g. Goldstein, Poole & Safko 2002, Classical Mechanics,
  ch. 1 exercises; Landau & Lifshitz, Mechanics, sec. 5), the large-amplitude correction is
  1 + theta_0^2 / 16.
"""
import math

import numpy as np
import pytest

from pdem.core.walls import (CYLINDER_SIDES, G_COLUMNS, G_AXIS1, G_KIND, G_LENGTH1, G_NORMAL,
                             G_POINT, G_RADIUS, G_SIDE, WALL_CYLINDER, cylinder_frame,
                             wall_separation)
from pdem.engine.driver import run_simulation
from pdem.engine.simulation import Simulation
from pdem.io import write_walls_vtu
from pdem.scene import SceneError, parse_scene
from wall_scenes import DENSITY, e_star_wall, scene_text, sphere_block

RC = 0.02        # cylinder radius [m]
R = 0.005        # sphere radius [m]
AXIS_Z = 0.05    # height of the horizontal axis [m]
G = 9.81


def _geometry(end1, end2, radius, side):
    g = np.zeros((1, G_COLUMNS))
    p, a, e1, _, length = cylinder_frame(end1, end2)
    g[0, G_KIND] = WALL_CYLINDER
    g[0, G_POINT:G_POINT + 3] = p
    g[0, G_NORMAL:G_NORMAL + 3] = a
    g[0, G_AXIS1:G_AXIS1 + 3] = e1
    g[0, G_LENGTH1] = length
    g[0, G_RADIUS] = radius
    g[0, G_SIDE] = CYLINDER_SIDES[side]
    return g


@pytest.mark.parametrize("side", ["inner", "outer", "both"])
def test_separation_on_the_lateral_surface(side):
    # vertical cylinder x^2 + y^2 = 0.02^2, 0 <= z <= 0.1
    g = _geometry((0, 0, 0), (0, 0, 0.1), RC, side)
    for rho in (0.005, 0.015, 0.019, 0.021, 0.03):
        x = rho * np.array([0.6, 0.8, 0.0]) + np.array([0, 0, 0.04])
        d, nx, ny, nz = wall_separation(x[0], x[1], x[2], g, 0)
        radial = np.array([0.6, 0.8, 0.0])
        if side == "inner":
            expect, n = RC - rho, -radial
        elif side == "outer":
            expect, n = rho - RC, radial
        else:
            expect, n = abs(rho - RC), radial * np.sign(rho - RC)
        assert d == pytest.approx(expect, abs=1e-15)
        assert np.allclose([nx, ny, nz], n, atol=1e-15)


@pytest.mark.parametrize("side", ["inner", "outer", "both"])
def test_beyond_the_ends_the_rim_circle_is_the_nearest_point(side):
    g = _geometry((0, 0, 0), (0, 0, 0.1), RC, side)
    for x in ([0.01, 0.0, -0.004], [0.03, 0.0, 0.103], [0.0, 0.0, -0.01]):
        x = np.array(x, float)
        d, nx, ny, nz = wall_separation(x[0], x[1], x[2], g, 0)
        z_end = 0.0 if x[2] < 0 else 0.1
        rho = math.hypot(x[0], x[1])
        radial = np.array([x[0], x[1], 0.0]) / rho if rho > 0 else np.array(
            g[0, G_AXIS1:G_AXIS1 + 3])
        rim = radial * RC + np.array([0.0, 0.0, z_end])
        assert d == pytest.approx(np.linalg.norm(x - rim), abs=1e-15)
        assert np.allclose([nx, ny, nz], (x - rim) / np.linalg.norm(x - rim), atol=1e-14)


def _resting_scene(**kw):
    walls = f"""[[walls]]
name = "drum"
kind = "cylinder"
end1 = [0.0, 0.0, {AXIS_Z}]
end2 = [0.0, 0.02, {AXIS_Z}]
radius = {RC}
material = "steel"
"""
    return scene_text(walls, kw.pop("particles"), **kw)


def _one(position, velocity=(0.0, 0.0, 0.0)):
    return sphere_block(R, position, velocity)


def test_sphere_rests_at_the_bottom_under_m_g():
    sim = Simulation(parse_scene(_resting_scene(particles=_one((0.0, 0.01, 0.036)))))
    while sim.step < 15000:
        sim.advance_up_to(15000 - sim.step)
    m = DENSITY * 4.0 / 3.0 * math.pi * R ** 3
    delta = (m * G / (4.0 / 3.0 * e_star_wall() * math.sqrt(R))) ** (2.0 / 3.0)
    x = sim.local["position"][0]
    assert x[0] == 0.0 and x[1] == 0.01
    assert x[2] == pytest.approx(AXIS_Z - RC + R - delta, abs=1e-4 * delta)
    f = sim.wall_force.sum(axis=0)
    assert f[2] == pytest.approx(m * G, rel=1e-6)
    assert np.all(f[[0, 1, 3, 4, 5]] == 0.0)


@pytest.mark.parametrize("direction", [(0.0, -1.0), (-0.6, -0.8)])
def test_elastic_impact_on_the_inner_surface_returns_the_energy(direction):
    """No gravity, e = 1, no friction: a sphere leaving the axis at 0.5 m/s comes back with its
    speed (the normal impulse reverses the radial velocity, the axial one is untouched)."""
    v0 = 0.5
    vx, vz = v0 * direction[0], v0 * direction[1]
    text = _resting_scene(particles=_one((0.0, 0.01, AXIS_Z), (vx, 0.02, vz)),
                          restitution=1.0, friction=0.0, gravity=(0.0, 0.0, 0.0))
    sim = Simulation(parse_scene(text))
    hit = False
    while sim.step < 6000:
        sim.advance_up_to(50)
        hit = hit or sim.last_wall_contacts > 0
        if hit and sim.last_wall_contacts == 0:
            break
    assert hit and sim.last_wall_contacts == 0
    v = sim.local["velocity"][0]
    # to the accuracy of velocity Verlet over a contact of ~40 steps (4.5e-5 measured)
    assert float(v @ v) == pytest.approx(v0 ** 2 + 0.02 ** 2, rel=2e-4)
    assert v[1] == 0.02
    # head-on: straight back through the axis
    rel = sim.local["position"][0] - np.array([0.0, sim.local["position"][0, 1], AXIS_Z])
    assert abs(np.cross(rel, v)[1]) <= 1e-6 * np.linalg.norm(rel) * v0


def _pendulum(theta0, fused=True):
    arm = RC - R - 1e-7       # released just clear of the wall
    pos = (arm * math.sin(theta0), 0.01, AXIS_Z - arm * math.cos(theta0))
    text = _resting_scene(particles=_one(pos), restitution=0.9, friction=1.0)
    return Simulation(parse_scene(text), fused_steps=fused)


def test_sphere_rolling_inside_swings_with_the_rolling_pendulum_period():
    theta0 = 0.1
    sim = _pendulum(theta0)
    xs, ts, slip = [], [], []
    while sim.time < 0.75:
        sim.advance_up_to(10)
        x = sim.local["position"][0]
        n = (x - [0.0, x[1], AXIS_Z]) / np.linalg.norm(x - [0.0, x[1], AXIS_Z])
        # velocity of the sphere's contact point, v + w x (R n): zero when rolling
        slip.append(np.linalg.norm(sim.local["velocity"][0]
                                   + np.cross(sim.local["angular_velocity"][0], R * n)))
        xs.append(x[0])
        ts.append(sim.time)
    xs, ts, slip = np.array(xs), np.array(ts), np.array(slip)
    # downward zero crossings of x (linear interpolation): one per period
    k = np.flatnonzero((xs[:-1] > 0) & (xs[1:] <= 0))
    tc = ts[k] + (ts[k + 1] - ts[k]) * xs[k] / (xs[k] - xs[k + 1])
    assert len(tc) >= 2
    period = float(np.mean(np.diff(tc)))
    expect = 2 * math.pi * math.sqrt(7 * (RC - R) / (5 * G)) * (1 + theta0 ** 2 / 16)
    assert period == pytest.approx(expect, rel=1e-3)        # 9e-5 measured
    # rolling, not sliding, once the release has settled (peak speed ~0.03 m/s)
    assert np.max(slip[ts > 0.1]) < 1e-5


def test_cylinder_runs_in_the_compiled_steps_with_the_same_bits():
    a = _pendulum(0.3, fused=True)
    b = _pendulum(0.3, fused=False)
    assert a._fused and not b._fused
    run_simulation(a, 3000, None, log=lambda m: None, write_frames=False)
    run_simulation(b, 3000, None, log=lambda m: None, write_frames=False)
    assert a.timers["steps"] > 0.0 and b.timers["steps"] == 0.0
    sa, sb = a.global_state(), b.global_state()
    for key in sb:
        assert np.array_equal(np.asarray(sa[key]), np.asarray(sb[key])), key


def test_particle_outside_an_inner_cylinder_is_refused():
    text = _resting_scene(particles=_one((0.0, 0.01, AXIS_Z - RC - 2 * R)))
    with pytest.raises(SceneError) as err:
        Simulation(parse_scene(text, source="drum.toml"))
    msg = str(err.value)
    assert "drum.toml" in msg and "lies behind walls[0] ('drum'), a cylinder (inner side)" in msg


@pytest.mark.parametrize("old, new, expect", [
    ("radius = 0.02\n", "", "walls[0].radius: missing"),
    ("end2 = [0.0, 0.02, 0.05]\n", "", "walls[0].end2: missing"),
    ("end2 = [0.0, 0.02, 0.05]", "end2 = [0.0, 0.0, 0.05]",
     "walls[0].end2 = [0.0, 0.0, 0.05]: must differ from end1"),
    ("radius = 0.02", "radius = 0.0", "walls[0].radius = 0.0: must be in [1e-07, 1e+06] [m]"),
    ("radius = 0.02", 'radius = 0.02\nside = "middle"',
     'walls[0].side = "middle": unknown value; allowed: "inner", "outer", "both"'),
    ("radius = 0.02", "radius = 0.02\nnormal = [0.0, 0.0, 1.0]",
     'walls[0].normal: unknown key; allowed keys in a [[walls]] table of kind = "cylinder"'),
])
def test_bad_cylinder_keys_are_refused_by_name(old, new, expect):
    text = _resting_scene(particles=_one((0.0, 0.01, 0.036)))
    assert old in text
    with pytest.raises(SceneError) as err:
        parse_scene(text.replace(old, new, 1), source="drum.toml")
    assert str(err.value).startswith("drum.toml: " + expect)


def test_cylinder_is_written_to_the_walls_vtu(tmp_path):
    meshio = pytest.importorskip("meshio")
    sim = Simulation(parse_scene(_resting_scene(particles=_one((0.0, 0.01, 0.036)))))
    write_walls_vtu(tmp_path / "walls.vtu", sim.walls.as_dicts(), [-1, -1, -1], [1, 1, 1])
    mesh = meshio.read(tmp_path / "walls.vtu")
    pts = mesh.points
    rho = np.hypot(pts[:, 0], pts[:, 2] - AXIS_Z)
    assert np.allclose(rho, RC) and set(np.round(pts[:, 1], 12)) == {0.0, 0.02}
    assert sum(len(c.data) for c in mesh.cells) == 48
    normals = np.vstack(mesh.cell_data["normal"])
    centres = np.array([pts[c].mean(axis=0) for block in mesh.cells for c in block.data])
    radial = centres - np.array([0.0, 0.0, AXIS_Z]) * [1, 0, 1] - centres * [0, 1, 0]
    assert np.all(np.einsum("ij,ij->i", normals, radial) > 0)    # outwards


def _tube_jump(z0):
    """A 3 mm sphere at 1000 m/s crossing (or passing beyond the end of) a thin vertical tube
    of radius 2 cm, 0 <= z <= 0.04, in one step of 8 us: 4 mm clear of it before and after."""
    walls = """[[walls]]
name = "tube"
kind = "cylinder"
end1 = [0.0, 0.0, 0.0]
end2 = [0.0, 0.0, 0.04]
radius = 0.02
side = "both"
material = "steel"
"""
    text = scene_text(walls, sphere_block(0.003, (0.016, 0.0, z0), (1000.0, 0.0, 0.0)),
                      gravity=(0.0, 0.0, 0.0), dt=8e-6, lo=(-0.05, -0.05, -0.05),
                      hi=(0.05, 0.05, 0.1))
    return Simulation(parse_scene(text), force=True, check_impacts=False)


def test_a_step_across_a_thin_tube_stops_the_run():
    from pdem.engine.monitor import InstabilityError
    sim = _tube_jump(0.02)
    with pytest.raises(InstabilityError) as err:
        run_simulation(sim, 5, None, log=lambda m: None, write_frames=False)
    assert ("has gone through walls[0] ('tube'), a cylinder (both side)" in str(err.value)
            and "crossed the tube's wall from one face to the other" in str(err.value))


def test_a_step_beyond_a_thin_tube_s_end_is_no_crossing():
    sim = _tube_jump(0.05)
    run_simulation(sim, 3, None, log=lambda m: None, write_frames=False)
    assert sim.local["velocity"][0, 0] == 1000.0 and sim.local["position"][0, 0] > 0.03
