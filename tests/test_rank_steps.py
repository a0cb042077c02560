"""The compiled steps of a parallel run (pdem.core.rank_steps, decomposition.compiled) against
the step-by-step path, on real mpiexec processes from the mpich wheel.

The compiled ghost refresh puts the Python refresh's bits into the ghost rows (slabs, bricks,
periodic sides whose neighbour is the rank itself or one peer on both sides); the driver's
compiled steps on 2 and 4 ranks give the bits of ``advance()`` step by step
(``fused_steps=False``) through a pour's insertions and rebuilds and contacts across cuts and
periodic sides, in slabs and bricks; a particle through a wall on one rank stops every rank at the
step and with the message of the step-by-step path (no rank left waiting). The compiled
exchanges serve a communicator other than the world's (the ranks in reverse order), and a second
run of a parallel scene compiles nothing (every kernel, the compiled steps included, comes from
Numba's disk cache).
"""
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

HERE = Path(__file__).parent
MPIEXEC = Path(sys.executable).parent / "mpiexec"
FUSED = HERE / "mpi_scripts" / "fused_state.py"
REFRESH = HERE / "mpi_scripts" / "refresh_check.py"
CACHE = HERE / "mpi_scripts" / "cache_check.py"
PERIODIC = HERE / "scenes" / "periodic_box.toml"

pytestmark = [pytest.mark.mpi,
              pytest.mark.skipif(not MPIEXEC.exists(),
                                 reason=f"no mpiexec next to {sys.executable} (pip install mpich)")]

STATE_KEYS = ("id", "position", "v", "omega", "f", "torque", "radius", "mass", "type",
              "position_at_build", "pair_ids", "pair_springs", "wall_springs")

# a sphere shot into the floor at 120 m/s on the second rank's side of the cut, four at rest:
# in its first step the centre goes behind the plane without a rebuild (skin 3 R), so only
# that rank leaves the compiled call to record the tunnel
TUNNEL_SCENE = """
[simulation]
dt = 1e-5
duration = 1e-3
gravity = [0.0, 0.0, 0.0]

[domain]
lo = [-0.02, -0.02, -0.02]
hi = [0.02, 0.02, 0.02]

[neighbor]
skin = 0.003

[contact]
normal = "hertz"
tangential = "mindlin"

[stability]
max_overlap_ratio = 0.5

[materials.glass]
density = 2500.0
youngs_modulus = 5e7
poisson_ratio = 0.25

[[interactions]]
materials = ["glass", "glass"]
restitution = 0.5
friction = 0.3

[[walls]]
kind = "plane"
point = [0.0, 0.0, -0.01]
normal = [0.0, 0.0, 1.0]
material = "glass"
name = "floor"

[[particles]]
material = "glass"
radius = 0.001
overlaps = "allow"
positions = [[-0.012, 0.0, 0.0], [-0.006, 0.0, 0.0], [0.006, 0.0, 0.0], [0.012, 0.0, 0.0],
             [0.009, 0.0, -0.0091]]
velocities = [[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0],
              [0.0, 0.0, -120.0]]

[output]
interval = 1.0
diagnostics_every = 50
"""


def _mpiexec(n, args, timeout=300):
    proc = subprocess.run([str(MPIEXEC), "-n", str(n), sys.executable] + [str(a) for a in args],
                          capture_output=True, text=True, timeout=timeout)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return proc.stdout


def _fused_runs(n, runs, tmp_path):
    """{name: (fused state, step-by-step state)} of fused_state.py's runs on n ranks."""
    _mpiexec(n, [FUSED, tmp_path] + [":".join(map(str, r)) for r in runs])
    return {r[0]: tuple(dict(np.load(tmp_path / f"{r[0]}_{mode}.npz"))
                        for mode in ("fused", "stepwise")) for r in runs}


def _assert_same(fused, stepwise, what):
    assert fused["fused"] and not stepwise["fused"], what
    assert fused["steps_time"] > 0.0 and stepwise["steps_time"] == 0.0, what   # paths differ
    for key in ("step", "rebuilds", "next_id", "diagnostics", "failure") + STATE_KEYS:
        assert np.array_equal(fused[key], stepwise[key]), f"{key} differs ({what})"


@pytest.mark.parametrize("ranks, runs", [
    (2, [("periodic", PERIODIC, 100, "2x1x1", "1x2x1"),
         ("box", HERE / "scenes" / "dense_box.toml", 100, "auto")]),
    (4, [("bricks", HERE / "scenes" / "dense_box.toml", 100, "2x2x1", "4x1x1")]),
])
def test_compiled_ghost_refresh_puts_the_python_refresh_bits(ranks, runs, tmp_path):
    for _, scene, steps, *grids in runs:
        out = _mpiexec(ranks, [REFRESH, scene, steps] + grids)
        lines = [line.split() for line in out.splitlines() if line.startswith("grid ")]
        assert len(lines) == len(grids) + 1, out   # the first grid again on reversed ranks
        assert [w[-1] for w in lines] == ["world"] * len(grids) + ["reversed"], out
        for words in lines:
            info = dict(zip(words[::2], words[1::2]))
            assert info["same"] == "1", out
            assert int(info["ghosts"]) > 50 and info["spin"] == "1", out
            if "periodic_box" in str(scene):
                # one brick along the other periodic axis: its own neighbour on both sides
                assert int(info["self-sends"]) > 0 and info["stages"] == "2", out


def test_fused_steps_on_two_ranks_give_the_step_by_step_bits(tmp_path):
    """Slabs: the sandpile's pour shortened (insertion batches, rebuilds; only the steps that
    need no Python are compiled) and the periodic box (contacts across the cut and the
    periodic sides; one brick along y, its own neighbour)."""
    runs = _fused_runs(2, [("pour", "sandpile", 1500, "auto"),
                           ("periodic", PERIODIC, 1500, "2x1x1")], tmp_path)
    pour, periodic = runs["pour"], runs["periodic"]
    _assert_same(*pour, "sandpile on 2 ranks")
    _assert_same(*periodic, "periodic box on 2 ranks")
    assert pour[0]["next_id"] > 200 and pour[0]["rebuilds"] > 10 and pour[0]["ghosts"] > 0
    assert len(periodic[0]["pair_ids"]) > 50 and periodic[0]["ghosts"] > 100


def test_fused_steps_on_four_ranks_give_the_step_by_step_bits(tmp_path):
    """Bricks (2 x 2) for the pour and the periodic box (the slabs of 2 ranks above)."""
    runs = _fused_runs(4, [("pour", "sandpile", 600, "2x2x1"),
                           ("bricks", PERIODIC, 600, "2x2x1")], tmp_path)
    for name, grid in (("pour", (2, 2, 1)), ("bricks", (2, 2, 1))):
        fused, stepwise = runs[name]
        assert tuple(fused["grid"]) == grid
        _assert_same(fused, stepwise, f"{name} on 4 ranks")
    assert runs["pour"][0]["next_id"] > 200 and runs["pour"][0]["rebuilds"] > 5
    assert len(runs["bricks"][0]["pair_ids"]) > 20 and runs["bricks"][0]["ghosts"] > 100


def test_a_tunnel_on_one_rank_stops_every_rank_at_the_same_step(tmp_path):
    scene = tmp_path / "tunnel.toml"
    scene.write_text(TUNNEL_SCENE)
    fused, stepwise = _fused_runs(2, [("tunnel", scene, 100, "auto")], tmp_path)["tunnel"]
    assert "has gone through walls[0] ('floor')" in str(stepwise["failure"])
    _assert_same(fused, stepwise, "tunnel on 2 ranks")


def test_a_second_parallel_run_compiles_nothing_on_a_reversed_communicator():
    """The first launch may compile (a cold cache); the second must load every kernel of pdem
    and decomposition from the cache, the compiled steps on both ranks included, and its fused
    run on the communicator of reversed ranks gives the step-by-step bits of the world's."""
    args = [CACHE, PERIODIC, 300]
    _mpiexec(2, args)
    words = _mpiexec(2, args).split()
    info = dict(zip(words[0:6:2], words[1:6:2]))
    assert info == {"compiled": "0", "loaded": "2", "same": "1"}, words
