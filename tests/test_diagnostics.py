"""Global diagnostics: the particle-count audit and the removal of escaping particles."""
import numpy as np
import pytest

from pdem.scene import load_scene, parse_scene, embedded_scene_text
from pdem.engine.simulation import Simulation


def test_a_lost_particle_is_an_error_naming_its_id():
    sim = Simulation(load_scene("two-spheres"))
    sim.diagnostics()
    lost = int(sim.local["gid"][sim.n_owned - 1])
    sim.n_owned -= 1          # simulate a row dropped by a faulty exchange
    with pytest.raises(RuntimeError, match=f"missing ids {lost}"):
        sim.diagnostics()


def test_escaping_particle_is_removed_counted_and_named():
    text = embedded_scene_text("two-spheres")
    # one sphere flies out of the open box: it is removed at a rebuild and counted
    text = text.replace("velocities = [[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]]",
                        "velocities = [[-20.0, 0.0, 0.0], [-1.0, 0.0, 0.0]]")
    scene = parse_scene(text, source="escape.toml", name="escape")
    sim = Simulation(scene)
    for _ in range(3000):
        sim.advance()
    row = sim.diagnostics()
    assert row["removed"] == 1 and row["particles"] == 1
    assert sim.removed_ids == [0]
