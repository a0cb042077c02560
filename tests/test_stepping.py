"""The compiled quiet steps (pdem.core.steps, pdem.engine.stepping) against the step-by-step path.

On one rank the driver advances through ``Simulation.advance_up_to``, which runs the steps that
need no Python in one compiled call. It must give the same bits as ``advance()`` called step by
step (``fused_steps=False``), through rebuilds, insertion batches and rectangle walls, and stop an
unstable run at the same step with the same message.
"""
import numpy as np
import pytest

from pdem.engine.driver import run_simulation
from pdem.engine.monitor import InstabilityError
from pdem.engine.simulation import Simulation
from pdem.scene import load_scene


def _quiet(*args, **kwargs):
    pass


def _run(scene, steps, fused, **kw):
    sim = Simulation(scene, fused_steps=fused, **kw)
    summary = run_simulation(sim, steps, None, log=_quiet, write_frames=False)
    return sim, summary


@pytest.mark.parametrize("name, steps", [("pour", 3000), ("sandpile", 6000)])
def test_fused_steps_give_the_same_bits(name, steps):
    scene = load_scene(name)
    a, sa = _run(scene, steps, fused=True)
    b, sb = _run(scene, steps, fused=False)
    assert a.step == b.step == steps
    assert a.rebuilds == b.rebuilds > 0
    assert a.timers["steps"] > 0.0 and b.timers["steps"] == 0.0   # the paths really differ
    sa_state, sb_state = a.global_state(), b.global_state()
    for key in sb_state:
        assert np.array_equal(np.asarray(sa_state[key]), np.asarray(sb_state[key])), key
    assert sa.particle_steps == sb.particle_steps > 0
    assert sa.last_diagnostics == sb.last_diagnostics | {
        "wall_seconds": sa.last_diagnostics["wall_seconds"]}


def test_fused_steps_stop_an_unstable_run_at_the_same_step():
    """Two spheres at 10x the Rayleigh step, forced: the overlap limit stops both paths at the
    same step with the same message (the compiled loop hands the failing step to Python)."""
    scene = load_scene("two-spheres")
    messages = []
    for fused in (True, False):
        sim = Simulation(scene, fused_steps=fused, dt=20 * Simulation(scene).timestep.rayleigh,
                         force=True)
        with pytest.raises(InstabilityError) as err:
            run_simulation(sim, 100000, None, log=_quiet, write_frames=False)
        messages.append((sim.step, str(err.value)))
    assert messages[0] == messages[1]
