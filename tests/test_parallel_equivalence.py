"""Serial and parallel runs agree bit for bit (real mpiexec processes from the mpich wheel).

The scene (tests/scenes/dense_box.toml) throws a block of 420 polydisperse frictional spheres
across a walled box with a baffle: particles cross the slab cuts, the load balancer moves the
cuts (the block starts on one side), neighbour lists are rebuilt ~180 times, and at the end
~250 pair contacts carry tangential springs. Positions, velocities, angular velocities, forces
and every contact spring (pairs keyed by id, walls by particle) must be identical, not close,
on 1, 2, 3 and 4 ranks.
"""
import os
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest

from pdem.engine.state import saved_cuts

HERE = Path(__file__).parent
SCENE = HERE / "scenes" / "dense_box.toml"
SCRIPT = HERE / "mpi_scripts" / "run_state.py"
MPIEXEC = Path(sys.executable).parent / "mpiexec"
STEPS = 10000

pytestmark = [pytest.mark.mpi,
              pytest.mark.skipif(not MPIEXEC.exists(),
                                 reason=f"no mpiexec next to {sys.executable} (pip install mpich)")]


def run_ranks(n, tmp_path, steps=STEPS):
    out = tmp_path / f"state{n}.npz"
    proc = subprocess.run([str(MPIEXEC), "-n", str(n), sys.executable, str(SCRIPT), str(SCENE),
                           str(steps), str(out)], capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return dict(np.load(out))


@pytest.fixture(scope="module")
def serial(tmp_path_factory):
    return run_ranks(1, tmp_path_factory.mktemp("serial"))


@pytest.mark.parametrize("ranks", [2, 3, 4])
def test_bit_identical_to_serial(serial, ranks, tmp_path):
    par = run_ranks(ranks, tmp_path)
    # the test is only meaningful if the run was busy
    assert serial["contacts"] > 200
    assert len(serial["pair_ids"]) > 200          # pairs with a non-zero tangential spring
    assert par["rebuilds"] > 100
    moved = [not np.allclose(c, np.linspace(c[0], c[-1], len(c))) for c in saved_cuts(par)
             if len(c) > 2]
    assert any(moved), "the load balancer never moved the cuts"
    # f and torque: the forces and torques of the last step, gathered by id like the rest
    for key in ("id", "position", "v", "omega", "f", "torque", "radius", "mass", "type",
                "pair_ids", "pair_springs", "wall_springs"):
        assert np.array_equal(serial[key], par[key]), f"{key} differs on {ranks} ranks"
    # the forces are a real comparison only if most spheres are in contact or hit by gravity
    assert np.count_nonzero(np.any(serial["f"] != 0, axis=1)) == len(serial["id"])
    assert np.count_nonzero(np.any(serial["torque"] != 0, axis=1)) > 200


def test_cli_two_ranks_writes_the_same_frames_as_serial(tmp_path):
    cmd = [sys.executable, "-m", "pdem", "run", str(SCENE), "--steps", "600"]
    serial = subprocess.run(cmd + ["--out", str(tmp_path / "s")], capture_output=True, text=True,
                            timeout=240, cwd=tmp_path)
    assert serial.returncode == 0, serial.stderr
    par = subprocess.run([str(MPIEXEC), "-n", "2"] + cmd + ["--out", str(tmp_path / "p")],
                         capture_output=True, text=True, timeout=240, cwd=tmp_path)
    assert par.returncode == 0, par.stdout + par.stderr
    assert "on 2 rank(s)" in par.stdout
    assert par.stdout.count("done:") == 1, "only rank 0 prints"
    # the ghost refresh's persistent MPI requests are freed before MPI finalizes (MPICH warns
    # about each one left, which a user would see at the end of every parallel run)
    assert "persistent request" not in par.stdout + par.stderr
    with h5py.File(tmp_path / "s" / "particles.h5", "r") as a, \
            h5py.File(tmp_path / "p" / "particles.h5", "r") as b:
        assert sorted(a["frames"]) == sorted(b["frames"])
        for frame in a["frames"]:
            for name in a["frames"][frame]:
                x, y = a["frames"][frame][name][()], b["frames"][frame][name][()]
                assert np.array_equal(x, y), f"frame {frame} field {name}"
            ids = a["frames"][frame]["id"][()]
            assert np.array_equal(ids, np.sort(ids)) and len(np.unique(ids)) == len(ids)
    # Diagnostics: every column bitwise except total_kinetic_energy, a sum of per-rank partial
    # sums whose rounding depends on how particles are split (the trajectories themselves are
    # bitwise, above): equal to 1e-12 relative. imbalance and wall_seconds naturally differ.
    import csv
    with open(tmp_path / "s" / "diagnostics.csv") as fs, open(tmp_path / "p" / "diagnostics.csv") as fp:
        rows_s, rows_p = list(csv.DictReader(fs)), list(csv.DictReader(fp))
    assert len(rows_s) == len(rows_p) > 3
    for rs, rp in zip(rows_s, rows_p):
        for col in rs:
            if col in ("imbalance", "wall_seconds"):
                continue
            if col == "total_kinetic_energy":
                assert float(rs[col]) == pytest.approx(float(rp[col]), rel=1e-12)
            else:
                assert rs[col] == rp[col], (col, rs["step"])


def test_too_many_ranks_is_a_clear_error(tmp_path):
    # the 0.13 m long box with a ghost width of ~9 mm holds 14 slabs; ask for more via a narrow axis
    text = SCENE.read_text().replace("[stability]", '[decomposition]\naxis = "y"\n\n[stability]')
    scene = tmp_path / "narrow.toml"
    scene.write_text(text)
    proc = subprocess.run([str(MPIEXEC), "-n", "4", sys.executable, "-m", "pdem", "run", str(scene),
                           "--steps", "5", "--out", str(tmp_path / "o")], capture_output=True,
                          text=True, timeout=120, cwd=tmp_path)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert "at most 3 rank(s)" in proc.stderr
    assert proc.stderr.count("error:") == 1, proc.stderr
    assert "Traceback" not in proc.stderr


def test_launcher_mismatch_is_reported(tmp_path):
    env = dict(os.environ, OMPI_COMM_WORLD_SIZE="2", OMPI_COMM_WORLD_RANK="0")
    proc = subprocess.run([sys.executable, "-m", "pdem", "run", "two-spheres", "--steps", "1",
                           "--out", str(tmp_path / "o")], capture_output=True, text=True,
                          timeout=120, env=env, cwd=tmp_path)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert "mpiexec" in proc.stderr and "one-rank" in proc.stderr, proc.stderr
