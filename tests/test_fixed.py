"""Fixed particles ([[particles]] fixed = true): never integrated, but in contact. A sphere
resting on a fixed sphere settles at the Hertz overlap of its weight while the fixed one does
not move to the bit; one dropped on a bed of fixed spheres comes to rest on it; the compiled
quiet steps and step-by-step agree; a restart carries the flag."""
from __future__ import annotations

import math

import numpy as np
import pytest

from pdem.engine.simulation import Simulation
from pdem.scene import SceneError, parse_scene

R = 0.002
E, NU, RHO = 1e7, 0.25, 2500.0


def scene_text(blocks: str, periodic="[false, false, false]") -> str:
    return f"""
[simulation]
dt = 1e-5
duration = 1.0
gravity = [0.0, 0.0, -9.81]
[domain]
lo = [0.0, 0.0, 0.0]
hi = [0.04, 0.04, 0.04]
periodic = {periodic}
[materials.a]
density = {RHO}
youngs_modulus = {E}
poisson_ratio = {NU}
[[interactions]]
materials = ["a", "a"]
restitution = 0.3
friction = 0.5
{blocks}
[output]
interval = 1.0
diagnostics_every = 100
"""


ON_TOP = """[[particles]]
material = "a"
radius = 0.002
fixed = true
positions = [[0.02, 0.02, 0.01]]
[[particles]]
material = "a"
radius = 0.002
positions = [[0.02, 0.02, 0.0141]]
"""

BED = """[[particles]]
material = "a"
radius = 0.002
fixed = true
count = 9
arrangement = "lattice"
region = { lo = [0.0138, 0.0138, 0.005], hi = [0.0262, 0.0262, 0.0091] }
[[particles]]
material = "a"
radius = 0.002
positions = [[0.0201, 0.0199, 0.02]]
"""


def test_the_fixed_key_and_its_errors():
    scene = parse_scene(scene_text(ON_TOP))
    assert [b.fixed for b in scene.particles] == [True, False]
    assert parse_scene(scene_text(BED)).particles[0].fixed
    with pytest.raises(SceneError, match=r"particles\[0\]\.fixed = 1: must be true or false"):
        parse_scene(scene_text(ON_TOP.replace("fixed = true", "fixed = 1")))
    moving = ON_TOP.replace("fixed = true", "fixed = true\nvelocities = [[0.0, 0.0, 1.0]]")
    with pytest.raises(SceneError, match=r"particles\[0\]\.velocities = .*a fixed block "
                                         r"\(fixed = true\) is at rest"):
        parse_scene(scene_text(moving))
    still = ON_TOP.replace("fixed = true", "fixed = true\nvelocities = [[0.0, 0.0, 0.0]]")
    parse_scene(scene_text(still))


def test_a_sphere_resting_on_a_fixed_sphere_settles_at_the_hertz_overlap():
    sim = Simulation(parse_scene(scene_text(ON_TOP)), check_impacts=False)
    start = sim.global_state()
    assert start["fixed"].tolist() == [True, False]
    done = 0
    while done < 30000:                           # 0.3 s: settled (e = 0.3)
        done += sim.advance_up_to(30000 - done)
    end = sim.global_state()
    for key in ("position", "v", "omega"):
        assert np.array_equal(end[key][0], start[key][0]), key      # not moved to the bit
    assert not end["f"][0].any()                  # the force on it is ignored
    # Hertz (Johnson 1985): m g = 4/3 E* sqrt(R*) delta^1.5, E* = E / (2 (1 - nu^2)), R* = R/2
    m = RHO * 4.0 / 3.0 * math.pi * R ** 3
    e_star = E / (2.0 * (1.0 - NU ** 2))
    delta = (m * 9.81 / (4.0 / 3.0 * e_star * math.sqrt(R / 2.0))) ** (2.0 / 3.0)
    gap = end["position"][1, 2] - end["position"][0, 2]
    assert 2 * R - gap == pytest.approx(delta, rel=1e-3)
    assert abs(end["v"][1]).max() < 1e-6
    assert sim.diagnostics()["contacts"] == 1


def _dropped(fused: bool, steps: int):
    sim = Simulation(parse_scene(scene_text(BED)), check_impacts=False, fused_steps=fused)
    done = 0
    while done < steps:
        done += sim.advance_up_to(steps - done)
    return sim


def test_a_sphere_dropped_on_a_bed_of_fixed_spheres_comes_to_rest_on_it():
    sim = _dropped(True, 30000)
    start = Simulation(parse_scene(scene_text(BED)), check_impacts=False).global_state()
    end = sim.global_state()
    bed = end["fixed"]
    assert bed.sum() == 9 and not bed[9]
    for key in ("position", "v", "omega"):
        assert np.array_equal(end[key][bed], start[key][bed]), key
    assert not end["v"][bed].any() and not end["omega"][bed].any()
    # at rest in the hollow between four bed spheres (lattice spacing s = 2.04 R): its centre
    # sqrt((2 R)^2 - s^2 / 2) above theirs, less the small static overlaps
    top = end["position"][9]
    s = 2.04 * R
    z_bed = start["position"][0, 2]
    assert top[2] - z_bed == pytest.approx(math.sqrt(4 * R * R - s * s / 2.0), abs=2e-5)
    assert abs(end["v"][9]).max() < 1e-4
    assert sim.diagnostics()["contacts"] == 4      # the bed spheres (1.02 d apart) do not touch


def test_the_compiled_quiet_steps_hold_fixed_particles_as_step_by_step_does():
    fused, plain = _dropped(True, 4000), _dropped(False, 4000)
    a, b = fused.global_state(), plain.global_state()
    for key in ("position", "v", "omega", "f", "torque", "pair_ids", "pair_springs"):
        assert np.array_equal(a[key], b[key]), key
    assert fused.timers["steps"] > 0 and plain.timers["steps"] == 0


def test_a_restart_keeps_the_fixed_flags(tmp_path):
    from pdem.engine.state import write_checkpoint_collective
    from pdem.io.checkpoint import read_checkpoint
    sim = _dropped(False, 2000)
    write_checkpoint_collective(sim, tmp_path / "ck.h5", scene_text(BED))
    state = read_checkpoint(tmp_path / "ck.h5").state
    assert state["fixed"].dtype == bool and state["fixed"].sum() == 9
    again = Simulation(parse_scene(scene_text(BED)), restart=state, check_impacts=False)
    for _ in range(500):
        sim.advance()
        again.advance()
    a, b = sim.global_state(), again.global_state()
    for key in ("position", "v", "fixed"):
        assert np.array_equal(a[key], b[key]), key
