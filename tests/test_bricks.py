"""The 3-D brick decomposition: the layout (owners, cuts, neighbours, the grid choice), the
scene's ``[decomposition] grid``, checkpoints of the cuts of every axis, and with real
``mpiexec`` processes (the mpich wheel's; 6 and 8 ranks are oversubscribed on small machines)
ghost completeness across faces, edges and corners, migration, rebalancing, and the bitwise
equivalence of a poured, settling scene on 1, 2, 4 and 8 ranks cut into 2x1x1, 2x2x1, 1x1x4
and 2x2x2 bricks."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest

import decomposition as dc
from decomposition import (BrickDecomposition, BrickLayout, DecompositionError, SelfComm,
                           SlabLayout, choose_grid, grid_cost)
from pdem.engine.simulation import Simulation
from pdem.engine.state import (checkpoint_state, decomposition_layout,
                               load_checkpoint_collective, restore_insertion, saved_cuts)
from pdem.io import checkpoint as ckio
from pdem.io import read_checkpoint
from pdem.model import Model
from pdem.scene import SceneError, load_scene, parse_scene

HERE = Path(__file__).parent
SCENE = HERE / "scenes" / "brick_pour.toml"
MPIEXEC = Path(sys.executable).parent / "mpiexec"
CHECK = HERE / "mpi_scripts" / "brick_check.py"
STATES = HERE / "mpi_scripts" / "grid_states.py"
STEPS = 500
STATE_KEYS = ("id", "position", "v", "omega", "f", "torque", "radius", "mass", "type",
              "position_at_build", "pair_ids", "pair_springs", "wall_springs")
needs_mpiexec = pytest.mark.skipif(not MPIEXEC.exists(),
                                   reason=f"no mpiexec next to {sys.executable} (pip install mpich)")


class _FakeComm(SelfComm):
    """Only for constructor checks: pretends to have ``size`` ranks."""

    def __init__(self, size, rank=0):
        self.size, self.rank = size, rank


def _mpi_env():
    env = {k: v for k, v in os.environ.items() if not k.startswith(("PMI", "OMPI_", "PMIX", "HYDRA"))}
    env.pop("PDEM_FORCE_MPI", None)
    return env


def mpirun(n, *args, timeout=240):
    cmd = [str(MPIEXEC), "-n", str(n), sys.executable, *map(str, args)]
    try:
        return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=_mpi_env())
    except subprocess.TimeoutExpired as exc:  # a hang is a failure, with whatever was printed
        pytest.fail(f"{' '.join(cmd)} timed out after {timeout}s (hang?)\n{exc.stdout}\n{exc.stderr}")


# -- layout -------------------------------------------------------------------------------


def test_layout_owner_index_bounds():
    lay = BrickLayout([[0.0, 1.0, 3.0], [0.0, 2.0], [-1.0, 0.0, 1.0, 2.0]])
    assert lay.grid == (2, 1, 3) and lay.size == 6 and lay.cut_axes == [0, 2]
    for r in range(6):
        assert lay.rank(*lay.index(r)) == r
    assert lay.index(4) == (1, 0, 1)
    pts = np.array([[0.5, 1.0, -5.0], [1.0, 1.0, 0.0], [2.9, -9.0, 1.5], [9.0, 9.0, 9.0]])
    # half-open bricks; beyond the box, the end bricks
    assert lay.owner(pts).tolist() == [0, 4, 5, 5]
    lo, hi = lay.bounds(4)
    assert lo.tolist() == [1.0, 0.0, 0.0] and hi.tolist() == [3.0, 2.0, 1.0]
    np.testing.assert_array_equal(lay.widths(2), [1.0, 1.0, 1.0])
    assert lay.neighbour(4, 0, -1) == 1 and lay.neighbour(4, 0, 1) is None
    assert lay.neighbour(4, 1, 1) is None and lay.neighbour(4, 2, 1) == 5
    assert lay.neighbourhood(0) == [1, 3, 4]
    with pytest.raises(ValueError):
        lay.owner(pts[:, :2])
    with pytest.raises(ValueError):
        BrickLayout([[0.0, 1.0], [0.0, 0.0], [0.0, 1.0]])
    with pytest.raises(ValueError):
        BrickLayout([[0.0, np.inf, 2.0], [0.0, 1.0], [0.0, 1.0]])
    with pytest.raises(IndexError):
        lay.index(6)


def test_neighbourhood_of_an_interior_brick_is_26_and_symmetric():
    lay = BrickLayout.uniform((3, 3, 4), np.zeros(3), np.ones(3))
    centre = lay.rank(1, 1, 1)
    assert len(lay.neighbourhood(centre)) == 26
    for r in range(lay.size):
        for q in lay.neighbourhood(r):
            assert r in lay.neighbourhood(q)


def test_uniform_and_slab_layouts():
    lay = BrickLayout.uniform((2, 1, 4), [-1.0, 0.0, 0.0], [1.0, 0.3, 0.7])
    assert lay.cuts[0].tolist() == [-1.0, 0.0, 1.0]
    assert lay.cuts[2][0] == 0.0 and lay.cuts[2][-1] == 0.7
    # a slab layout is the grid with every rank along its axis, ranks numbered along it
    slab = SlabLayout(1, [0.0, 0.2, 0.5, 1.0])
    bricks = BrickLayout.slabs(1, slab.cuts)
    assert bricks.grid == (1, 3, 1)
    pts = np.random.default_rng(1).uniform(-0.2, 1.2, (500, 3))
    np.testing.assert_array_equal(bricks.owner(pts), slab.owner(pts))


def test_grid_cost_is_the_cut_area_per_volume():
    assert grid_cost((1, 1, 1), [0, 0, 0], [1, 2, 3]) == 0.0
    assert grid_cost((2, 1, 1), [0, 0, 0], [2, 1, 1]) == pytest.approx(0.5)
    assert grid_cost((10, 10, 10), [0, 0, 0], [1, 1, 1]) == pytest.approx(27.0)


def test_choose_grid():
    cube = ([0, 0, 0], [1, 1, 1])
    assert choose_grid(*cube, 1, 0.1) == (1, 1, 1)
    assert choose_grid(*cube, 8, 0.1) == (2, 2, 2)
    assert choose_grid(*cube, 1000, 0.05) == (10, 10, 10)
    assert choose_grid(*cube, 2, 0.1) == (2, 1, 1)          # ties: the lower axis
    assert choose_grid(*cube, 7, 0.1) == (7, 1, 1)          # a prime: slabs
    long_box = ([0, 0, 0], [4.0, 1.0, 1.0])
    assert choose_grid(*long_box, 2, 0.1) == (2, 1, 1)
    assert choose_grid(*long_box, 4, 0.1) == (4, 1, 1)      # 3/4 < 1/4 + 1/1
    assert choose_grid(*long_box, 16, 0.1) == (8, 2, 1)
    # the axes asked for first: 4 ranks in a cube without cutting z
    assert choose_grid(*cube, 4, 0.1, axes=(0, 1)) == (2, 2, 1)
    # ... but z too when they cannot take the ranks (10 bricks >= 0.1 wide per axis), as
    # little as the ghost surface allows: (5, 5, 8) has the same surface
    assert choose_grid(*cube, 200, 0.1, axes=(0, 1)) == (8, 5, 5)
    # bricks narrower than the ghost width are never chosen: 5 fit along x, 1 along y
    assert choose_grid([0, 0, 0], [1.0, 0.25, 1.0], 8, 0.2, axes=(0, 1)) == (4, 1, 2)
    with pytest.raises(DecompositionError, match="at most 3 x 3 x 3"):
        choose_grid([0, 0, 0], [0.3, 0.3, 0.3], 28, 0.1)
    with pytest.raises(DecompositionError, match="cannot be arranged"):
        choose_grid([0, 0, 0], [0.3, 0.3, 0.3], 11, 0.1)   # prime above 3 per axis


def test_one_rank_brick_decomposition_and_constructor_checks():
    dec = BrickDecomposition(SelfComm(), BrickLayout.uniform((1, 1, 1), np.zeros(3), np.ones(3)), 0.1)
    assert dec.neighbours == []
    rng = np.random.default_rng(0)
    rows = {"x": rng.uniform(0, 1, (40, 3)), "id": np.arange(40, dtype=np.int64)}
    out = dec.migrate(rows, "x", "id")
    np.testing.assert_array_equal(out["id"], rows["id"])
    g = dec.build_ghosts(out, "x", ["id"])  # the coordinates travel even when not asked for
    assert list(g) == ["id"] and g["id"].shape == (0,)
    dec.refresh_ghosts(out, ["id"], g)
    assert dec.rebalance(out["x"], None, 1.1) is False
    # a brick narrower than the ghost width along a cut axis
    with pytest.raises(DecompositionError, match="along axis 1 .* at most 3 rank"):
        BrickDecomposition(_FakeComm(8), BrickLayout.uniform((2, 4, 1), np.zeros(3), np.ones(3)), 0.3)
    with pytest.raises(DecompositionError, match="communicator has 4"):
        BrickDecomposition(_FakeComm(4), BrickLayout.uniform((2, 1, 1), np.zeros(3), np.ones(3)), 0.1)
    dec = BrickDecomposition(_FakeComm(12, rank=7), BrickLayout.uniform((2, 3, 2), np.zeros(3), np.ones(3)), 0.1)
    assert dec.layout.index(7) == (1, 0, 1) and len(dec.neighbours) == 7  # 2 x 2 x 2 - 1
    assert dc.SlabDecomposition.__mro__[1] is BrickDecomposition


# -- scene and model ----------------------------------------------------------------------


def _scene(extra="", name="bricks"):
    text = SCENE.read_text()
    if extra:
        text = text.replace("[stability]", "[decomposition]\n" + extra + "\n[stability]")
    return parse_scene(text, source=f"{name}.toml", name=name)


def test_scene_grid_key():
    assert _scene().decomposition.grid is None
    assert _scene("grid = [2, 2, 1]").decomposition.grid == (2, 2, 1)
    assert _scene('axis = "auto"\ngrid = [1, 1, 4]').decomposition.grid == (1, 1, 4)
    bad = {"grid = [2, 2]": "must be 3 integers [px, py, pz] in [1, 1000000]",
           "grid = [2, 0, 1]": "must be 3 integers",
           "grid = [2.0, 1, 1]": "must be 3 integers",
           "grid = [true, 1, 1]": "must be 3 integers",
           'grid = "2x2x1"': "must be 3 integers",
           'axis = "x"\ngrid = [2, 2, 1]': 'cannot be combined with decomposition.axis = "x"'}
    for text, message in bad.items():
        with pytest.raises(SceneError) as err:
            _scene(text)
        assert str(err.value).startswith("bricks.toml: decomposition.grid = "), str(err.value)
        assert message in str(err.value), str(err.value)


def test_model_grid_from_the_scene_the_axis_or_the_box():
    gw = 0.00575
    assert Model.from_scene(_scene("grid = [1, 2, 2]")).decomposition_grid(4, gw) == (1, 2, 2)
    with pytest.raises(SceneError) as err:
        Model.from_scene(_scene("grid = [2, 2, 1]")).decomposition_grid(8, gw)
    text = str(err.value)
    assert text.startswith("bricks.toml: decomposition.grid = [2, 2, 1]: ")
    assert "8 rank(s)" in text and "product is 8" in text
    assert Model.from_scene(_scene('axis = "z"')).decomposition_grid(4, gw) == (1, 1, 4)
    auto = Model.from_scene(_scene())
    assert auto.decomposition_grid(1, gw) == (1, 1, 1)
    assert auto.decomposition_grid(2, gw) == (2, 1, 1)   # the square box: x before y
    assert auto.decomposition_grid(4, gw) == (2, 2, 1)   # normal to gravity first
    assert auto.decomposition_grid(18, gw) == (6, 3, 1)  # 8 bricks fit along x and y
    assert auto.decomposition_grid(11, gw) == (1, 1, 11)  # then along gravity too


# -- checkpoints ---------------------------------------------------------------------------


def test_saved_cuts_and_the_layout_of_a_restart():
    lo, hi = np.zeros(3), np.array([1.0, 2.0, 3.0])
    moved = BrickLayout([[0.0, 0.3, 1.0], [0.0, 2.0], [0.0, 1.0, 1.2, 3.0]])
    state = {"decomposition_grid": np.array(moved.grid), "decomposition_cuts": np.concatenate(moved.cuts)}
    assert [c.tolist() for c in saved_cuts(state)] == [c.tolist() for c in moved.cuts]
    assert decomposition_layout((2, 1, 3), lo, hi, state) == moved
    assert decomposition_layout((2, 3, 1), lo, hi, state) == BrickLayout.uniform((2, 3, 1), lo, hi)
    assert decomposition_layout((2, 1, 3), lo, hi, None) == BrickLayout.uniform((2, 1, 3), lo, hi)
    # a checkpoint written before bricks: slab cuts, taken up by slabs over as many ranks
    legacy = {"slab_cuts": np.array([0.0, 0.8, 2.0])}
    assert decomposition_layout((1, 2, 1), lo, hi, legacy).cuts[1].tolist() == [0.0, 0.8, 2.0]
    # (they do not span x, so they were cut along another axis)
    assert decomposition_layout((2, 1, 1), lo, hi, legacy) == BrickLayout.uniform((2, 1, 1), lo, hi)
    assert decomposition_layout((1, 3, 1), lo, hi, legacy) == BrickLayout.uniform((1, 3, 1), lo, hi)


def test_a_checkpoint_written_before_bricks_is_read_and_continued(tmp_path, monkeypatch):
    """A checkpoint of the layout before bricks (bookkeeping/slab_cuts, a physics hash that
    counted the decomposition, a scene without ``grid``) is read and continued bit for bit."""
    scene = load_scene(str(SCENE))
    sim = Simulation(scene, check_impacts=False)
    for _ in range(60):
        sim.advance()
    state = checkpoint_state(sim)
    state["slab_cuts"] = np.array([-0.005, 0.075])
    resolved = ckio.resolved_scene(scene)
    del resolved["decomposition"]["grid"]
    path = tmp_path / "old.h5"
    with monkeypatch.context() as m:
        m.setattr(ckio, "BOOKKEEPING_FIELDS", ("removed_ids", "removed_energies",
                                               "energy_reference", "slab_cuts"))
        m.setattr(ckio, "NON_PHYSICS_KEYS", tuple(k for k in ckio.NON_PHYSICS_KEYS
                                                  if k != "decomposition"))
        ckio.write_checkpoint(path, state, scene_toml=SCENE.read_text(), scene_resolved=resolved,
                              scene_name=scene.name, scene_source=str(SCENE), pdem_version="0")
    with h5py.File(path, "r") as f:
        assert "bookkeeping/slab_cuts" in f and "bookkeeping/decomposition_grid" not in f
        stored_hash = f["scene"].attrs["physics_sha256"]
    assert stored_hash != ckio.physics_digest(ckio.resolved_scene(scene))
    ck = load_checkpoint_collective(path, scene, SelfComm())
    assert ck.state["slab_cuts"].tolist() == [-0.005, 0.075]
    resumed = Simulation(scene, restart=ck.state, check_impacts=False)
    restore_insertion(resumed, ck.state)
    for _ in range(40):
        sim.advance()
        resumed.advance()
    a, b = sim.global_state(), resumed.global_state()
    for k in STATE_KEYS:
        assert np.array_equal(a[k], b[k]), k
    # and a checkpoint of this layout holds the grid and the cuts of every axis
    path = tmp_path / "new.h5"
    ckio.write_checkpoint(path, checkpoint_state(resumed), scene_toml=SCENE.read_text(),
                          scene_resolved=ckio.resolved_scene(scene), scene_name=scene.name,
                          scene_source=str(SCENE), pdem_version="0")
    st = read_checkpoint(path).state
    assert st["decomposition_grid"].dtype == np.int64 and st["decomposition_grid"].tolist() == [1, 1, 1]
    assert [c.tolist() for c in saved_cuts(st)] == [[-0.005, 0.045], [-0.005, 0.045], [-0.005, 0.075]]


# -- with MPI ------------------------------------------------------------------------------


@pytest.mark.mpi
@needs_mpiexec
@pytest.mark.parametrize("n,grid", [(4, "2x2x1"), (6, "1x3x2"), (8, "2x2x2")])
def test_ghosts_are_complete_across_faces_edges_and_corners(n, grid):
    """Random moves in every direction: rows owned exactly once; every row inside a rank's
    ghost box (brute force) there exactly once, refreshed stage by stage; the cuts of each
    axis rebalanced."""
    out = mpirun(n, CHECK, "stress", grid)
    assert out.returncode == 0, f"stdout:\n{out.stdout}\nstderr:\n{out.stderr}"
    assert f"ALL OK mode=stress size={n}" in out.stdout, out.stdout


@pytest.mark.mpi
@needs_mpiexec
def test_a_row_two_bricks_away_raises_on_every_rank():
    out = mpirun(3, CHECK, "far", "1x3x1", timeout=60)
    assert out.returncode == 0, f"stdout:\n{out.stdout}\nstderr:\n{out.stderr}"
    by_rank = {int(ln.split()[1]): ln for ln in out.stdout.splitlines() if "MigrationError" in ln}
    assert sorted(by_rank) == [0, 1, 2], out.stdout
    bad_id = out.stdout.split("bad id ")[1].split()[0]
    assert f"particle id {bad_id} at (0.95, 0.95, 0.95)" in by_rank[0]
    assert "from rank 0" in by_rank[0] and "to rank 2" in by_rank[0]
    for r in (1, 2):
        assert "migration failed on rank 0" in by_rank[r]


@pytest.mark.mpi
@needs_mpiexec
def test_slabs_are_the_brick_grid_along_one_axis():
    out = mpirun(3, CHECK, "slabs", "1", timeout=60)
    assert out.returncode == 0, f"stdout:\n{out.stdout}\nstderr:\n{out.stderr}"
    assert "ALL OK mode=slabs size=3" in out.stdout, out.stdout


@pytest.fixture(scope="module")
def grid_states(tmp_path_factory):
    """The scene's state after STEPS steps on 1 rank and on 2, 4 and 8 ranks in bricks."""
    tmp = tmp_path_factory.mktemp("grids")
    states = {}
    for n, grids in ((1, ["auto"]), (2, ["auto"]), (4, ["auto", "1x1x4"]), (8, ["2x2x2"])):
        out = tmp / str(n)
        out.mkdir()
        proc = mpirun(n, STATES, SCENE, STEPS, out, *grids, timeout=400)
        assert proc.returncode == 0, proc.stdout + proc.stderr
        for g in grids:
            states[n, g] = dict(np.load(out / f"state_{g}.npz"))
    return states


@pytest.mark.mpi
@needs_mpiexec
@pytest.mark.parametrize("n,grid,expect", [(2, "auto", (2, 1, 1)), (4, "auto", (2, 2, 1)),
                                           (4, "1x1x4", (1, 1, 4)), (8, "2x2x2", (2, 2, 2))])
def test_bit_identical_to_serial_in_bricks(grid_states, n, grid, expect):
    serial, par = grid_states[1, "auto"], grid_states[n, grid]
    assert tuple(par["decomposition_grid"]) == expect
    # a busy run: a pour on a settling block, contacts with springs, many rebuilds
    assert serial["particles"] == 260 and serial["contacts"] > 50
    assert len(serial["pair_ids"]) > 50 and serial["rebuilds"] > 40
    moved = [not np.allclose(c, np.linspace(c[0], c[-1], len(c))) for c in saved_cuts(par)
             if len(c) > 2]
    assert any(moved), "the load balancer never moved the cuts"
    for key in STATE_KEYS:
        assert np.array_equal(serial[key], par[key]), f"{key} differs on {n} ranks ({grid})"


@pytest.mark.mpi
@needs_mpiexec
def test_cli_restart_on_another_grid_and_a_grid_that_does_not_fit(tmp_path):
    """A run on 2 ranks continued on 4 in 1x1x4 bricks (--set) ends where the serial run
    does; a grid whose product is not the rank count is one clear error (exit 2)."""
    def run(ranks, *args):
        cmd = [sys.executable, "-m", "pdem", "run", str(SCENE), "--no-frames", *map(str, args)]
        if ranks > 1:
            cmd = [str(MPIEXEC), "-n", str(ranks)] + cmd
        return subprocess.run(cmd, capture_output=True, text=True, timeout=300, cwd=tmp_path,
                              env=_mpi_env())

    full, split = tmp_path / "full", tmp_path / "split"
    for proc in (run(1, "--steps", 200, "--out", full), run(2, "--steps", 90, "--out", split),
                 run(4, "--restart", split / "checkpoint.h5", "--steps", 110,
                     "--set", "decomposition.grid=[1, 1, 4]")):
        assert proc.returncode == 0, proc.stdout + proc.stderr
    a, b = read_checkpoint(full / "checkpoint.h5").state, read_checkpoint(split / "checkpoint.h5").state
    assert b["step"] == 200 and b["decomposition_grid"].tolist() == [1, 1, 4]
    for key in ("id", "position", "v", "omega", "f", "torque", "pair_ids", "pair_springs"):
        assert np.array_equal(a[key], b[key]), key
    proc = run(2, "--steps", 5, "--out", tmp_path / "bad", "--set", "decomposition.grid=[2, 2, 1]")
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert "decomposition.grid = [2, 2, 1]: px * py * pz = 4, but the run has 2 rank(s)" in proc.stderr
    assert proc.stderr.count("error:") == 1 and "Traceback" not in proc.stderr
