"""Stages: ``pdem run --restart CK --scene NEW`` continues a checkpoint's particles under a
changed scene (pdem.engine.stages).

Checked against closed forms (a friction changed between stages: Coulomb deceleration mu g in
each; a floor removed: free fall), against the plain restart (a stage of the unchanged scene
follows the bit-exact continuation to round-off, and would not without the carried springs),
on two ranks against one, and every refusal (exit 2, one message naming the problem).
"""
from __future__ import annotations

import math
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

from pdem.io import read_checkpoint
from pdem.scene.writer import dump_toml

HERE = Path(__file__).parent
MPIEXEC = Path(sys.executable).parent / "mpiexec"
G = 9.81
R = 0.003
K_LIN = 1.0e5              # N/m, normal = "linear"
MASS = 4000.0 * 4.0 / 3.0 * math.pi * R ** 3


def sliding_scene(friction: float, floor: bool = True, inlet: bool = False,
                  density: float = 4000.0, lo_x: float = -0.05) -> str:
    """The scene of an alumina sphere on a glass floor (linear spring), without the sphere: the
    first stage adds it (first_stage), later stages take it from the checkpoint."""
    text = f"""
[simulation]
dt = 2e-6
duration = 0.02
gravity = [0.0, 0.0, -9.81]
max_impact_speed = 1.0
[domain]
lo = [{lo_x}, -0.02, -0.05]
hi = [0.2, 0.02, 0.05]
[contact]
normal = "linear"
linear_stiffness = {K_LIN}
damping = "restitution"
tangential = "mindlin"
[materials.alumina]
density = {density}
youngs_modulus = 3.8e10
shear_modulus = 1.54e10
poisson_ratio = 0.23
[materials.glass]
density = 2500.0
youngs_modulus = 7e9
shear_modulus = 2.8e9
poisson_ratio = 0.25
[[interactions]]
materials = ["alumina", "alumina"]
restitution = 0.5
friction = {friction}
[[interactions]]
materials = ["alumina", "glass"]
restitution = 0.5
friction = {friction}
[output]
interval = 0.01
diagnostics_every = 100
"""
    if floor:
        text += """
[[walls]]
name = "floor"
kind = "plane"
point = [0.0, 0.0, 0.0]
normal = [0.0, 0.0, 1.0]
material = "glass"
"""
    if inlet:
        text += """
[[inlets]]
material = "alumina"
radius = 0.003
count = 5
rate = 1000.0
region = { lo = [0.1, -0.01, 0.02], hi = [0.15, 0.01, 0.04] }
velocity = [0.0, 0.0, 0.0]
seed = 3
"""
    return text


def first_stage(friction: float) -> str:
    z = R - MASS * G / K_LIN
    return sliding_scene(friction) + f"""
[[particles]]
material = "alumina"
radius = {R}
positions = [[0.0, 0.0, {z!r}]]
velocities = [[1.0, 0.0, 0.0]]
overlaps = "allow"
"""


def pdem(*args, ranks=1, timeout=300):
    cmd = [sys.executable, "-m", "pdem", *map(str, args)]
    if ranks > 1:
        cmd = [str(MPIEXEC), "-n", str(ranks)] + cmd
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)


def ok(proc):
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return proc


def refused(proc, *needles):
    assert proc.returncode == 2, proc.stdout + proc.stderr
    err = proc.stderr.strip()
    assert "Traceback" not in err and len(err.splitlines()) == 1, err
    for needle in needles:
        assert needle in err, err
    return err


@pytest.fixture(scope="module")
def sliding(tmp_path_factory):
    """Stage A: mu = 0.1 for 0.02 s, from the sphere's initial state."""
    d = tmp_path_factory.mktemp("sliding")
    (d / "a.toml").write_text(first_stage(0.1))
    ok(pdem("run", d / "a.toml", "--out", d / "a", "--no-frames"))
    return d


def test_friction_changed_in_a_stage_decelerates_by_coulomb(sliding, tmp_path):
    """Sliding sphere: dv/dt = -mu g in each stage (the contact slips throughout: the slip
    v - R w = v0 - 7/2 g sum(mu t) stays positive), so v = v0 - g (mu1 t1 + mu2 t2)."""
    b = tmp_path / "b.toml"
    b.write_text(sliding_scene(0.3))
    proc = ok(pdem("run", "--restart", sliding / "a" / "checkpoint.h5", "--scene", b,
                   "--out", tmp_path / "b", "--no-frames"))
    assert "stage: 1 particles from the checkpoint (step 10000, t = 0.02 s" in proc.stdout
    assert "tangential springs" in proc.stdout
    a = read_checkpoint(sliding / "a" / "checkpoint.h5").state
    s = read_checkpoint(tmp_path / "b" / "checkpoint.h5").state
    v_a = 1.0 - 0.1 * G * 0.02
    v_b = v_a - 0.3 * G * 0.02
    assert a["v"][0, 0] == pytest.approx(v_a, rel=2e-4)
    assert s["v"][0, 0] == pytest.approx(v_b, rel=2e-4)
    # with the first stage's friction kept, the sphere would be at v_a - 0.1 g 0.02
    assert abs(s["v"][0, 0] - (v_a - 0.1 * G * 0.02)) > 50 * abs(s["v"][0, 0] - v_b)
    # the stage's own clock: 10000 steps from t = 0; the particle keeps its id
    assert s["step"] == 10000 and s["time"] == pytest.approx(0.02)
    assert list(s["id"]) == [0]
    x_b = a["position"][0, 0] + 0.5 * (v_a + v_b) * 0.02
    assert s["position"][0, 0] == pytest.approx(x_b, rel=1e-4)


def test_floor_removed_in_a_stage_lets_the_sphere_fall_freely(sliding, tmp_path):
    b = tmp_path / "b.toml"
    b.write_text(sliding_scene(0.1, floor=False))
    proc = ok(pdem("run", "--restart", sliding / "a" / "checkpoint.h5", "--scene", b,
                   "--out", tmp_path / "b", "--no-frames"))
    assert "wall springs of 0 of 0 wall(s)" in proc.stdout
    a = read_checkpoint(sliding / "a" / "checkpoint.h5").state
    s = read_checkpoint(tmp_path / "b" / "checkpoint.h5").state
    t = 0.02
    # the first half kick still uses the checkpoint's last force (the floor's m g): the fall
    # lags by half a step, dt/2 g t in position and dt/2 g in velocity (dt = 2e-6 s)
    assert s["v"][0, 2] == pytest.approx(a["v"][0, 2] - G * t, abs=G * 2e-6)
    assert s["position"][0, 2] == pytest.approx(a["position"][0, 2] - 0.5 * G * t * t,
                                                abs=G * 2e-6 * t)
    # no wall: x moves at constant speed once the checkpoint's friction force (mu m g) has
    # acted for that half step
    assert s["v"][0, 0] == pytest.approx(a["v"][0, 0] - 0.1 * G * 1e-6, abs=1e-12)


def test_inlet_added_in_a_stage_numbers_on_and_restart_of_the_stage(sliding, tmp_path):
    b = tmp_path / "b.toml"
    b.write_text(sliding_scene(0.1, inlet=True))
    ok(pdem("run", "--restart", sliding / "a" / "checkpoint.h5", "--scene", b,
            "--out", tmp_path / "b", "--no-frames", "--duration", 0.01))
    s = read_checkpoint(tmp_path / "b" / "checkpoint.h5").state
    assert sorted(s["id"].tolist()) == [0, 1, 2, 3, 4, 5]
    # the stage's checkpoint belongs to the stage scene: a plain restart of it continues
    ok(pdem("run", b, "--restart", tmp_path / "b" / "checkpoint.h5", "--no-frames",
            "--duration", 0.002))
    assert read_checkpoint(tmp_path / "b" / "checkpoint.h5").state["step"] == 6000


def _stage_text(scene_text: str) -> str:
    """The same scene without its [[particles]] blocks (a stage's particles are the
    checkpoint's)."""
    doc = tomllib.loads(scene_text)
    doc.pop("particles")
    return dump_toml(doc)


@pytest.fixture(scope="module")
def dense(tmp_path_factory):
    """dense_box (420 frictional spheres, walls, a baffle): 300 steps, then a checkpoint with
    contacts and tangential springs between particles and with walls."""
    d = tmp_path_factory.mktemp("dense")
    text = (HERE / "scenes" / "dense_box.toml").read_text()
    (d / "box.toml").write_text(text)
    (d / "stage.toml").write_text(_stage_text(text))
    ok(pdem("run", d / "box.toml", "--out", d / "a", "--no-frames", "--steps", 300))
    return d


def _advance(restart, scene, steps):
    from pdem.engine.simulation import Simulation
    sim = Simulation(scene, restart=restart, check_impacts=False)
    for _ in range(steps):
        sim.advance()
    return sim.global_state()


def test_stage_of_the_unchanged_scene_follows_the_restart(dense):
    """Same physics: the stage rebuilds its lists (summation order changes) but must follow the
    exact continuation to round-off; zeroing the carried springs puts it visibly off."""
    from pdem.engine.stages import stage_state
    from pdem.scene import load_scene
    ck = read_checkpoint(dense / "a" / "checkpoint.h5")
    assert np.count_nonzero(ck.state["pair_springs"]) and np.count_nonzero(ck.state["wall_springs"])
    box = load_scene(str(dense / "box.toml"))
    stage_scene = load_scene(str(dense / "stage.toml"), stage=True)
    plain = _advance(ck.state, box, 200)
    restart, _ = stage_state(ck, stage_scene)
    staged = _advance(restart, stage_scene, 200)
    order_p, order_s = np.argsort(plain["id"]), np.argsort(staged["id"])
    diff = np.abs(plain["position"][order_p] - staged["position"][order_s]).max()
    assert diff < 1e-12
    restart["pair_springs"][:] = 0.0
    restart["wall_springs"][:] = 0.0
    forgetful = _advance(restart, stage_scene, 200)
    off = np.abs(plain["position"][order_p] - forgetful["position"][np.argsort(forgetful["id"])]).max()
    # about 1e-9 m after 200 steps: the springs carry real force
    assert off > 1e-11 and off > 1e3 * diff


@pytest.mark.skipif(not MPIEXEC.exists(), reason="no mpiexec (pip install mpich)")
def test_stage_on_two_ranks_equals_one(dense, tmp_path):
    ck = dense / "a" / "checkpoint.h5"
    for ranks in (1, 2):
        ok(pdem("run", "--restart", ck, "--scene", dense / "stage.toml", "--steps", 150,
                "--out", tmp_path / f"r{ranks}", "--no-frames", ranks=ranks))
    one = read_checkpoint(tmp_path / "r1" / "checkpoint.h5").state
    two = read_checkpoint(tmp_path / "r2" / "checkpoint.h5").state
    for key in ("id", "position", "v", "omega", "f", "torque", "pair_ids", "pair_springs",
                "wall_springs"):
        assert np.array_equal(one[key], two[key]), key


def test_stage_refusals(sliding, tmp_path):
    ck = sliding / "a" / "checkpoint.h5"

    def stage(text, *extra):
        f = tmp_path / "s.toml"
        f.write_text(text)
        return pdem("run", "--restart", ck, "--scene", f, "--out", tmp_path / "o", "--no-frames",
                    *extra)

    refused(pdem("run", "--scene", sliding / "a.toml"), "--restart CHECKPOINT")
    refused(pdem("run", "sandpile", "--restart", ck, "--scene", sliding / "a.toml"),
            "two scenes given")
    f = tmp_path / "same.toml"
    f.write_text(sliding_scene(0.3))
    refused(pdem("run", "--restart", ck, "--scene", f, "--out", sliding / "a"), "--out DIR")
    refused(stage(first_stage(0.1)), "[[particles]] blocks (1)", "inlets")
    refused(stage(sliding_scene(0.1, density=3000.0)), "density = 3000", "4000")
    refused(stage(sliding_scene(0.1).replace("materials.alumina", "materials.steel")
                  .replace('"alumina"', '"steel"')), "'alumina'", "does not define")
    refused(stage(sliding_scene(0.1, lo_x=0.05)), "outside the stage scene's domain", "id 0")
    lid = sliding_scene(0.1) + """
[[walls]]
name = "lid"
kind = "plane"
point = [0.0, 0.0, 0.004]
normal = [0.0, 0.0, -1.0]
material = "glass"
"""
    refused(stage(lid), "walls[1]", "'lid'", "new to the stage")
    no_pair = sliding_scene(0.1).replace(
        '[[interactions]]\nmaterials = ["alumina", "glass"]', '[[interactions]]\nmaterials = ["glass", "glass"]')
    refused(stage(no_pair), "interactions", "walls[0]")
    refused(pdem("run", "--restart", tmp_path / "missing.h5", "--scene", f, "--out", tmp_path / "x"),
            "cannot start a stage")


def test_history_columns_follow_the_kernels_layout():
    """The stage's column map must match ContactModel.history_width's order and widths for every
    combination of history sub-models."""
    from itertools import product
    from pdem.engine.stages import history_columns
    from pdem.model.contact import ContactModel
    for normal, tangential, rolling in product(("hertz", "walton_braun"), ("none", "mindlin"),
                                               ("none", "epsd")):
        cols = history_columns({"normal": normal, "tangential": tangential, "rolling": rolling})
        width = ContactModel(normal, "none", tangential, rolling, None, ()).history_width
        assert sum(c.stop - c.start for c in cols.values()) == width
        order = [k for k in ("tangential", "normal", "rolling") if k in cols]
        assert list(cols) == order and (not cols or cols[order[0]].start == 0)


def test_a_cylinder_new_to_the_stage_is_checked_against_the_particles(sliding, tmp_path):
    """The sphere sits at the origin's height R: a tube through it is refused, one clear of it
    is accepted."""
    ck = sliding / "a" / "checkpoint.h5"
    x = read_checkpoint(ck).state["position"][0]

    def tube(radius):
        return sliding_scene(0.1) + f"""
[[walls]]
name = "tube"
kind = "cylinder"
end1 = [{x[0] - 0.01}, {x[1]}, 0.02]
end2 = [{x[0] + 0.01}, {x[1]}, 0.02]
radius = {radius}
side = "outer"
material = "glass"
"""
    f = tmp_path / "t.toml"
    f.write_text(tube(0.019))
    refused(pdem("run", "--restart", ck, "--scene", f, "--out", tmp_path / "o", "--no-frames",
                 "--steps", 1), "walls[1]", "'tube'", "new to the stage")
    f.write_text(tube(0.005))
    ok(pdem("run", "--restart", ck, "--scene", f, "--out", tmp_path / "o", "--no-frames",
            "--steps", 1))
