"""The embedded chute scene (LAMMPS bench/in.chute in SI units): periodic in x and y, a frozen
base of fixed spheres under a granular layer, gravity 26 degrees off the base's normal, a
linear spring-dashpot with tangential history; it runs, and the base stays put."""
from __future__ import annotations

import math

import numpy as np
import pytest

from pdem.engine.simulation import Simulation
from pdem.scene import load_scene


def test_the_chute_scene_is_lammps_chute_in_spirit():
    scene = load_scene("chute")
    assert scene.domain.periodic == (True, True, False)
    gx, gy, gz = scene.simulation.gravity
    assert math.degrees(math.atan2(gx, -gz)) == pytest.approx(26.0, abs=1e-4) and gy == 0.0
    assert math.hypot(gx, gz) == pytest.approx(9.81, rel=1e-5)
    assert scene.contact.normal == "linear" and scene.contact.tangential == "mindlin"
    base, layer = scene.particles
    assert base.fixed and not layer.fixed and scene.walls == ()


def test_the_base_lattice_tiles_the_period():
    # a wider gap at the periodic seam would be a hole a sphere falls through
    sim = Simulation(load_scene("chute"), check_impacts=False)
    state = sim.global_state()
    x = state["position"][state["fixed"]]
    period = sim.domain_hi - sim.domain_lo
    for a in (0, 1):
        column = np.unique(np.round(x[:, a], 12))
        spacing = np.diff(column)
        seam = column[0] + period[a] - column[-1]
        assert np.allclose(spacing, 2.04e-3, rtol=1e-9) and seam == pytest.approx(2.04e-3, rel=1e-9)


def test_the_chute_runs_and_its_base_stays_put():
    sim = Simulation(load_scene("chute"), check_impacts=False)
    start = sim.global_state()
    assert start["fixed"].sum() == 406 and len(start["id"]) == 2406
    for _ in range(200):
        sim.advance()
    end = sim.global_state()
    base = end["fixed"]
    assert np.array_equal(end["position"][base], start["position"][base])
    assert not end["v"][base].any()
    # the layer falls along the tilted gravity (dt 2e-6 s, 200 steps)
    g = np.asarray(sim.gravity)
    assert np.allclose(end["v"][~base].mean(axis=0), g * 200 * sim.dt, rtol=1e-9)
