"""``scripts/bench --scene``: the LIGGGHTS input written from a pdem scene (walls, the baffle
mesh, inlet batches, model, skin, dt), the refusal of what it cannot express, pdem's batch
schedule and the phases. The one test that runs LIGGGHTS skips only where its binary is
absent; nothing here is timed."""
from __future__ import annotations

import math
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

SCRIPTS = Path(__file__).resolve().parents[1] / "scripts"
sys.path.insert(0, str(SCRIPTS))
from bench import other_codes, scene_bench, scene_input  # noqa: E402

from pdem.engine.insertion import _InletState  # noqa: E402
from pdem.model import Model  # noqa: E402
from pdem.scene import load_scene, parse_scene  # noqa: E402

DT = 5e-6


def _lines(text, prefix):
    return [s for s in text.splitlines() if s.startswith(prefix)]


@pytest.fixture(scope="module")
def sandpile():
    scene = load_scene("sandpile")
    return scene, scene_input.liggghts_scene_input(scene, [408000, 583700, 1000000])


def test_sandpile_model_box_skin_and_dt(sandpile):
    scene, inp = sandpile
    t = inp.text
    assert inp.dt == DT and _lines(t, "timestep ") == ["timestep 5e-06"]
    # pdem's skin, 0.3 R_max, rebuilt on the displacement check every step
    assert inp.skin == pytest.approx(0.0009) and f"neighbor {inp.skin!r} bin" in t
    assert "neigh_modify delay 0" in t
    assert "region domain block -0.01 0.31 -0.01 0.04 -0.01 0.7 units box" in t
    assert "create_box 2 domain" in t and "boundary f f f" in t
    assert _lines(t, "hard_particles") and "processors * 1 1" in t
    assert "pair_style gran model hertz tangential history limitForce on" in t
    assert "fix grav all gravity 9.81 vector 0.0 0.0 -1.0" in t
    assert "youngsModulus peratomtype 38000000000.0 7000000000.0" in t
    assert "poissonsRatio peratomtype 0.23 0.25" in t
    assert "coefficientFriction peratomtypepair 2 0.092 0.092 0.092 0.0" in t
    e_l = scene_input.liggghts_restitution("restitution", 0.98)
    assert f"coefficientRestitution peratomtypepair 2 {e_l!r} {e_l!r} {e_l!r} 0.5" in t
    assert _lines(t, "run ") == ["run 408000 upto", "run 583700 upto", "run 1000000 upto"]
    assert "dump frames all custom 10000 frames/frame_*.dump" in t and "thermo 100" in t
    assert any("G = 1.54e+11 Pa in pdem" in n for n in inp.notes)


def test_sandpile_walls_and_baffle_mesh(sandpile):
    _, inp = sandpile
    walls = _lines(inp.text, "fix w_")
    model = "all wall/gran model hertz tangential history"
    assert walls[:5] == [f"fix w_{n} {model} primitive type 2 {p} limitForce on" for n, p in
                         (("floor", "zplane 0.0"), ("left", "xplane 0.0"), ("right", "xplane 0.3"),
                          ("front", "yplane 0.0"), ("back", "yplane 0.03"))]
    assert "fix mesh_baffle all mesh/surface file baffle.stl type 2" in inp.text
    assert walls[5] == f"fix w_meshes {model} mesh n_meshes 1 meshes mesh_baffle limitForce on"
    stl = inp.files["baffle.stl"]
    vertices = [tuple(float(x) for x in s.split()[1:]) for s in stl.splitlines()
                if s.strip().startswith("vertex")]
    assert stl.count("facet normal") == 2 and len(vertices) == 6
    assert set(vertices) == {(0.2, 0.0, 0.0), (0.2, 0.03, 0.0), (0.2, 0.03, 0.06), (0.2, 0.0, 0.06)}


def test_sandpile_insertion_follows_pdem_batches(sandpile):
    scene, inp = sandpile
    assert inp.batches == [[(1, 267)] + [(26700 * k, 267) for k in range(1, 14)] + [(373800, 262)]]
    fixes = _lines(inp.text, "fix ins0_")
    assert len(fixes) == 2
    first, rest = fixes
    for line, n, start, every in ((first, 267, 1, 1), (rest, 3733, 26700, 26700)):
        f = line.split()
        assert f[f.index("nparticles") + 1] == str(n) and f[f.index("start") + 1] == str(start)
        assert f[f.index("insert_every") + 1] == str(every)
        # LIGGGHTS inserts int(rate * every * dt + u), u in [0, 1): exactly the batch count
        per = float(f[f.index("particlerate") + 1]) * (every * DT)
        assert 267 <= per < 267 + 1e-9
        assert "vel constant 0.0 0.0 -1.0" in line and line.endswith("region ins0")
        assert "overlapcheck yes all_in yes" in line
    assert "region ins0 block 0.06 0.14 0.0 0.03 0.22 0.32 units box" in inp.text
    assert "radius constant 0.003" in inp.text and "density constant 4000.0" in inp.text


def _pdem_batches(inlet, steps):
    """The steps on which pdem's inserter runs a batch, and how many each adds, asked of
    pdem.engine.insertion itself (every batch assumed to fit)."""
    s = _InletState(inlet, 0, 4000.0)
    out = []
    for step in range(1, steps + 1):
        t = (step - 1) * DT + DT
        if s.due(t, DT):
            k = s.batch_index(t, DT)
            n = s.target(k) - s.inserted
            s.inserted, s.next_batch = s.target(k), k + 1
            out.append((step, n))
    return out


@pytest.mark.parametrize("sets", [(), ("inlets.0.start=0.0123", "inlets.0.interval=0.0071",
                                       "inlets.0.rate=2345.0")])
def test_inlet_batches_are_pdem_schedule(sets):
    inlet = load_scene("sandpile", overrides=sets).inlets[0]
    mine = scene_input.inlet_batches(inlet, DT)
    assert mine == _pdem_batches(inlet, mine[-1][0] + 30000)
    assert sum(n for _, n in mine) == inlet.count


def test_irregular_batches_get_a_fix_each():
    scene = load_scene("sandpile", overrides=("inlets.0.interval=0.0071", "inlets.0.rate=2345.0",
                                              "inlets.0.count=200"))
    inp = scene_input.liggghts_scene_input(scene, [1000])
    fixes = _lines(inp.text, "fix ins0_")
    assert len(fixes) == len(inp.batches[0]) > 2
    for line, (step, n) in zip(fixes, inp.batches[0]):
        f = line.split()
        assert f[f.index("start") + 1] == str(step) and f[f.index("nparticles") + 1] == str(n)


def test_pour_end_and_phases():
    scene = load_scene("sandpile")
    t = scene_input.pour_end_time(Model.from_scene(scene), DT)
    fall = (-1.0 + math.sqrt(1.0 + 2 * 9.81 * (0.32 - 0.003 - 0.003))) / 9.81
    assert t == pytest.approx(373800 * DT + fall, rel=1e-12)
    assert scene_bench.pour_end_step(scene, DT, 1000000) == 408000
    assert scene_bench.pour_end_step(scene, DT, 100000) == 100000          # cut by --duration
    assert scene_bench.phases_from(1000000, 408000, 583700) == [
        ("pouring", 0, 408000), ("settling", 408000, 583700), ("at rest", 583700, 1000000)]
    assert scene_bench.phases_from(1000000, 408000, None) == [
        ("pouring", 0, 408000), ("settling", 408000, 1000000)]
    assert scene_bench.phases_from(100000, 100000, None) == [("pouring", 0, 100000)]
    assert scene_bench.phases_from(5000, None, 2000) == [("settling", 0, 2000),
                                                         ("at rest", 2000, 5000)]


def test_restitution_gives_pdem_dashpot():
    from pdem.core.damping import damping_ratio
    for damping, e in (("restitution", 0.98), ("restitution", 0.5), ("paper", 0.9)):
        e_l = scene_input.liggghts_restitution(damping, e)
        beta = -math.log(e_l) / math.sqrt(math.log(e_l) ** 2 + math.pi ** 2)
        assert math.sqrt(1.25) * beta == pytest.approx(damping_ratio(damping, "hertz", e), rel=1e-12)
    assert scene_input.liggghts_restitution("none", 0.7) == 1.0


def test_refuses_what_it_cannot_express():
    scene = load_scene("sandpile", overrides=('contact.normal="linear"',
                                              "contact.linear_stiffness=1e5",
                                              'contact.rolling="constant_torque"',
                                              "interactions.0.rolling_friction=0.1",
                                              "interactions.1.rolling_friction=0.1"))
    with pytest.raises(scene_input.UnsupportedScene) as err:
        scene_input.liggghts_scene_input(scene, [10])
    assert "contact.normal = 'linear'" in str(err.value)
    assert "contact.rolling = 'constant_torque'" in str(err.value)


def test_cli_refusal_is_exit_2(tmp_path):
    out = subprocess.run([sys.executable, str(SCRIPTS / "bench"), "--scene", "sandpile",
                          "--set", 'contact.tangential="none"', "--vs", "liggghts",
                          "--out", str(tmp_path)], capture_output=True, text=True, timeout=300)
    assert out.returncode == 2, out.stdout + out.stderr
    assert "cannot express" in out.stderr and "contact.tangential = 'none'" in out.stderr


def test_oblique_plane_becomes_a_mesh_inside_the_box():
    lo, hi = np.array([0.0, 0.0, 0.0]), np.array([1.0, 2.0, 3.0])
    n = np.array([1.0, 1.0, 1.0]) / math.sqrt(3.0)
    tris = scene_input.plane_triangles((0.5, 1.0, 1.5), n, lo, hi)
    pts = np.array([v for t in tris for v in t])
    assert np.allclose((pts - (0.5, 1.0, 1.5)) @ n, 0.0, atol=1e-12)
    assert np.all(pts >= lo - 1e-12) and np.all(pts <= hi + 1e-12)
    normals = [np.cross(b - a, c - a) for a, b, c in tris]
    assert all(abs(abs(m @ n) - np.linalg.norm(m)) < 1e-12 for m in normals)   # flat, one plane
    assert scene_input.plane_triangles((5.0, 0, 0), (1.0, 0, 0), lo, hi) == []


def test_initial_particles_go_to_a_data_file():
    scene = parse_scene(_with_block(), name="blk")
    inp = scene_input.liggghts_scene_input(scene, [10])
    assert "read_data particles.data" in inp.text and "create_box" not in inp.text
    data = inp.files["particles.data"]
    assert "\n30 atoms\n" in data and "\nVelocities\n" in data and "2 atom types" in data


def _with_block():
    from pdem.scene import read_scene_source
    return read_scene_source("sandpile")[0] + """
[[particles]]
material = "alumina"
radius = 0.003
count = 30
arrangement = "random"
region = { lo = [0.21, 0.0, 0.0], hi = [0.3, 0.03, 0.05] }
seed = 2
velocity = [0.0, 0.0, -0.5]
"""


@pytest.mark.skipif(shutil.which("liggghts") is None, reason="LIGGGHTS (liggghts) is not installed")
def test_liggghts_runs_the_sandpile_input(tmp_path):
    """The first 300 steps in LIGGGHTS: one batch of 267 inserted at step 1 (after that step's
    first half kick, as in pdem), falling freely: v = 1 m/s + g (300 - 1/2) dt at step 300,
    KE = N m v^2 / 2, which is pdem's row too (its step-100 row: 0.0609849182904 J)."""
    scene = load_scene("sandpile")
    r = scene_bench.liggghts_scene_run(scene, [("pouring", 0, 200), ("settling", 200, 300)], 1,
                                       tmp_path / "lg", timeout=300)
    assert [p["atoms"] for p in r["phases"]] == [267, 267]
    assert [p["steps"] for p in r["phases"]] == [200, 100]
    th = r["phases"][-1]["thermo_end"]
    m = 4000.0 * 4.0 / 3.0 * math.pi * 0.003 ** 3
    v = 1.0 + 9.81 * 299.5 * DT
    assert th["ke"] == pytest.approx(267 * 0.5 * m * v * v, rel=1e-9) and th["cns"] == 0
    assert (tmp_path / "lg" / "in.liggghts").exists() and (tmp_path / "lg" / "baffle.stl").exists()


def test_parse_run_details():
    log = """Loop time of 0.04 on 1 procs for 2000 steps with 267 atoms, finish time x

Pair  time (%) = 0.006 (12.7)
Neigh time (%) = 0.011 (23.1)
Other time (%) = 0.025 (53.7)
Neighbor list builds = 24
Step Atoms ke rke cns
INFO: Particle insertion ins0_1: inserted 267 particle templates (mass 1.2e-01) at step 26700
 - a total of 267 particle templates (mass 1.2e-01) inserted so far.
   26800 534 0.5 0 2
Loop time of 0.6 on 1 procs for 28000 steps with 534 atoms, finish time x
"""
    d = other_codes.parse_run_details(log)
    assert d[0] == {"breakdown": {"Pair": 0.006, "Neigh": 0.011, "Other": 0.025},
                    "neighbour_builds": 24}
    assert d[1] == {"breakdown": {}, "neighbour_builds": None}
    th = other_codes.parse_thermo(log, ("step", "atoms", "ke", "rke", "cns"))
    assert th[26800]["atoms"] == 534
