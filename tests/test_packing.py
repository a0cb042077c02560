"""Packings in: ``[[particles]] file = ...`` (pdem.scene.parse_files, pdem.engine.packings) and
the readers and writers of pdem.io.packing (LAMMPS/LIGGGHTS data, CSV, pdem frames)."""
from __future__ import annotations

import numpy as np
import pytest

from pdem.engine.generate import build_particles
from pdem.engine.packings import kind_counts
from pdem.io import XdmfParticleWriter
from pdem.io.packing import (PackingError, read_csv_packing, read_lammps_data, read_pdem_frame,
                             write_csv_packing, write_lammps_data)
from pdem.scene import SceneError, load_scene, parse_scene

R = 0.003

BASE = """
[simulation]
duration = 0.01
gravity = [0.0, 0.0, -9.81]
[domain]
lo = [0.0, 0.0, -0.01]
hi = [0.1, 0.1, 0.1]
[materials.alumina]
density = 4000.0
youngs_modulus = 380e9
poisson_ratio = 0.23
[materials.glass]
density = 2500.0
youngs_modulus = 70e9
poisson_ratio = 0.25
[[interactions]]
materials = ["alumina", "alumina"]
restitution = 0.9
friction = 0.1
[[interactions]]
materials = ["alumina", "glass"]
restitution = 0.9
friction = 0.1
[[interactions]]
materials = ["glass", "glass"]
restitution = 0.9
friction = 0.1
[[walls]]
kind = "plane"
point = [0.0, 0.0, 0.0]
normal = [0.0, 0.0, 1.0]
material = "glass"
[output]
interval = 0.001
"""


def scene_with(tmp_path, block: str, extra: str = ""):
    path = tmp_path / "scene.toml"
    path.write_text(BASE + "[[particles]]\n" + block + "\n" + extra)
    return load_scene(str(path))


def packing(n=3, seed=0, touching=False):
    """n separated spheres (or a touching pair first) with velocities and spins."""
    rng = np.random.default_rng(seed)
    pos = np.array([[0.01 + 0.0065 * k, 0.05, 0.02] for k in range(n)])
    if touching:
        pos[1] = pos[0] + [2 * R - 1e-5, 0.0, 0.0]
    return {"id": np.arange(1, n + 1) * 10, "type": np.array([1, 2] * n)[:n],
            "radius": np.full(n, R), "density": np.array([4000.0, 2500.0] * n)[:n],
            "position": pos, "velocity": rng.normal(size=(n, 3)),
            "omega": rng.normal(size=(n, 3))}


# ------------------------------------------------------------------------------ pdem.io.packing
def test_lammps_data_round_trip_is_exact(tmp_path):
    p = packing(5)
    write_lammps_data(tmp_path / "a.data", p, (0, 0, -0.01), (0.1, 0.1, 0.1), atom_types=3)
    text = (tmp_path / "a.data").read_text()
    assert "\nAtoms # sphere\n" in text and "\nVelocities\n" in text and "3 atom types" in text
    back = read_lammps_data(tmp_path / "a.data")
    for k in ("id", "type", "radius", "density", "position", "velocity", "omega"):
        assert np.array_equal(back[k], p[k]), k
    assert back["atom_types"] == 3 and np.array_equal(back["hi"], [0.1, 0.1, 0.1])


def test_lammps_data_as_lammps_writes_it(tmp_path):
    """write_data style: title, header, other sections skipped, image flags, ids out of order,
    comments and a Velocities section."""
    (tmp_path / "w.data").write_text(
        "LAMMPS data file via write_data, version 2Aug2023, timestep = 1000, units = si\n\n"
        "2 atoms\n1 atom types\n\n0 1 xlo xhi\n0 1 ylo yhi\n-1 1 zlo zhi\n\n"
        "Masses\n\n1 1.0\n\n"
        "Atoms # sphere\n\n7 1 0.5 2 0.25 0.5 0.5 0 0 0\n3 1 0.25 2 0.75 0.5 0.5 -1 0 1  # c\n\n"
        "Velocities\n\n3 1 2 3 4 5 6\n7 0 0 0 0 0 0\n")
    p = read_lammps_data(tmp_path / "w.data")
    assert p["id"].tolist() == [3, 7]
    assert p["position"].tolist() == [[-0.25, 0.5, 2.5], [0.25, 0.5, 0.5]]
    assert p["radius"].tolist() == [0.125, 0.25] and p["density"].tolist() == [2.0, 2.0]
    assert p["velocity"][0].tolist() == [1, 2, 3] and p["omega"][0].tolist() == [4, 5, 6]
    assert p["line"].tolist() == [17, 16]


HEAD = "t\n\n1 atoms\n1 atom types\n0 1 xlo xhi\n0 1 ylo yhi\n0 1 zlo zhi\n\n"


@pytest.mark.parametrize("text, needles", [
    (HEAD + "Atoms\n\n1 1 0.1 2 0.5 0.5\n", ["line 11", "7 columns (id type diameter "
                                            "density x y z) or 10", "this one has 6"]),
    (HEAD + "Atoms # atomic\n\n1 1 0.5 0.5 0.5\n", ["Atoms # atomic", "sphere and granular"]),
    (HEAD + "Atoms\n\n1 1 0 2 0.5 0.5 0.5\n", ["diameter 0.0: must be > 0"]),
    (HEAD + "Atoms\n\n1 2 0.1 2 0.5 0.5 0.5\n", ["atom type 2: must be in [1, 1]"]),
    (HEAD + "Atoms\n\n1 1 0.1 2 0.5 0.5 x\n", ["line 11", "must be numbers"]),
    (HEAD + "Atoms\n\n1 1 0.1 2 0.5 0.5 0.5\n2 1 0.1 2 0.5 0.5 0.5\n",
     ["header says 1 atoms, the Atoms section has 2"]),
    (HEAD.replace("1 atoms", "2 atoms") + "Atoms\n\n1 1 0.1 2 0.5 0.5 0.5\n1 1 0.1 2 0 0 0\n",
     ["line 12: id 1 appears twice"]),
    (HEAD + "Atoms\n\n1 1 0.1 2 0.5 0.5 0.5\n\nVelocities\n\n2 0 0 0 0 0 0\n",
     ["Velocities of atom 2, which the Atoms section does not have"]),
    (HEAD + "Atoms\n\n1 1 0.1 2 0.5 0.5 0.5\n\nVelocities\n\n1 0 0 0\n", ["7 columns (id vx vy vz "
                                                                         "wx wy wz)"]),
    (HEAD.replace("0 1 zlo zhi", "0 0 0 xy xz yz") + "Atoms\n\n", ["triclinic"]),
    (HEAD.replace("0 1 zlo zhi\n", "") + "Atoms\n\n1 1 0.1 2 0.5 0.5 0.5\n",
     ["lacks the box bounds of axis z"]),
    ("t\n\n1 atom types\n", ["no 'N atoms' line"]),
])
def test_lammps_data_errors_name_the_file_and_line(tmp_path, text, needles):
    (tmp_path / "bad.data").write_text(text)
    with pytest.raises(PackingError) as err:
        read_lammps_data(tmp_path / "bad.data")
    assert str(err.value).startswith(str(tmp_path / "bad.data"))
    for n in needles:
        assert n in str(err.value), (n, str(err.value))


def test_csv_round_trip_and_column_order(tmp_path):
    p = packing(4)
    del p["density"]
    write_csv_packing(tmp_path / "a.csv", p)
    back = read_csv_packing(tmp_path / "a.csv")
    for k in ("id", "type", "radius", "position", "velocity", "omega"):
        assert np.array_equal(back[k], p[k]), k
    (tmp_path / "b.csv").write_text("# a comment\nz, x ,y\n3,1,2\n\n6,4,5\n")
    b = read_csv_packing(tmp_path / "b.csv")
    assert b["position"].tolist() == [[1, 2, 3], [4, 5, 6]] and "radius" not in b
    assert b["id"].tolist() == [0, 1] and not b["velocity"].any()


@pytest.mark.parametrize("text, needles", [
    ("x,y,z,r\n1,2,3,4\n", ["unknown column 'r'", "x, y, z, radius"]),
    ("x,y\n1,2\n", ["columns x, y, z go together and are required"]),
    ("x,y,z,vx\n1,2,3,4\n", ["columns vx, vy, vz go together"]),
    ("x,y,z\n1,2\n", ["line 2: 2 values, the header names 3 columns"]),
    ("x,y,z\n1,2,a\n", ["line 2: values must be numbers"]),
    ("x,y,z,type\n1,2,3,1.5\n", ["line 2: type = 1.5: must be an integer"]),
    ("x,x,y,z\n1,1,2,3\n", ["a column is named twice"]),
    ("", ["empty"]),
])
def test_csv_errors_name_the_file_and_line(tmp_path, text, needles):
    (tmp_path / "bad.csv").write_text(text)
    with pytest.raises(PackingError) as err:
        read_csv_packing(tmp_path / "bad.csv")
    for n in needles:
        assert n in str(err.value), (n, str(err.value))


def write_run(run_dir, frames):
    with XdmfParticleWriter(run_dir) as w:
        for step, time, p in frames:
            w.write_frame(step, time, {"position": p["position"], "id": p["id"],
                                       "type": p["type"], "radius": p["radius"],
                                       "mass": p["mass"], "v": p["velocity"],
                                       "omega": p["omega"]})


def pdem_packing(n=3, shift=0.0):
    p = packing(n)
    p["id"] = np.arange(n)[::-1].copy()
    p["type"] = np.zeros(n, np.int32)
    p["position"] = p["position"] + shift
    p["mass"] = 4000.0 * 4.0 / 3.0 * np.pi * p["radius"] ** 3
    return p


def test_pdem_frame_by_step_time_or_last(tmp_path):
    frames = [(0, 0.0, pdem_packing()), (100, 0.5, pdem_packing(shift=0.001)),
              (200, 1.0, pdem_packing(shift=0.002))]
    write_run(tmp_path / "run", frames)
    assert read_pdem_frame(tmp_path / "run")["step"] == 200
    assert read_pdem_frame(tmp_path / "run", step=100)["time"] == 0.5
    assert read_pdem_frame(tmp_path / "run" / "particles.h5", time=0.74)["step"] == 100
    assert read_pdem_frame(tmp_path / "run", time=0.75)["step"] == 100   # tie: the earlier
    p = read_pdem_frame(tmp_path / "run", step=0)
    assert p["id"].tolist() == [0, 1, 2]
    assert np.array_equal(p["position"], frames[0][2]["position"][::-1])
    with pytest.raises(PackingError, match="no frame at step 50 .*steps: 0, 100, 200"):
        read_pdem_frame(tmp_path / "run", step=50)
    with pytest.raises(PackingError, match="no particles.h5"):
        read_pdem_frame(tmp_path)


# --------------------------------------------------------------------------------- the scene
def test_file_block_keys_are_checked(tmp_path):
    write_lammps_data(tmp_path / "bed.data", packing(), (0, 0, -0.01), (0.1, 0.1, 0.1))
    s = scene_with(tmp_path, 'file = "bed.data"\nformat = "lammps-data"\n'
                   'types = { 2 = "glass", 1 = "alumina" }\noverlaps = "allow"')
    b = s.particles[0]
    assert b.file.path == "bed.data" and b.file.format == "lammps-data"
    assert b.file.types == ((1, "alumina"), (2, "glass")) and b.overlaps == "allow"
    assert b.material == "" and b.radius == 0.0


F = 'file = "bed.data"\nformat = "lammps-data"\n'


@pytest.mark.parametrize("block, needles", [
    ('file = "nope.data"\nformat = "csv"\nmaterial = "alumina"',
     ["particles[0].file = \"nope.data\"", "nope.data: no such file"]),
    ('file = "bed.data"\nformat = "xyz"\nmaterial = "alumina"',
     ['particles[0].format = "xyz": unknown value; allowed: "lammps-data", "csv", "pdem"']),
    (F, ["needs exactly one of material", "it has neither"]),
    (F + 'material = "alumina"\ntypes = { 1 = "alumina" }', ["it has both"]),
    (F + 'types = { 0 = "alumina" }', ["particles[0].types.0", "integer >= 1"]),
    (F + 'types = { 1 = "steel" }', ["particles[0].types.1 = \"steel\"", "defined materials"]),
    (F + 'types = {}', ["particles[0].types", "non-empty table"]),
    (F + 'material = "alumina"\nradius = 0.003', ["particles[0].radius", "only a csv file"]),
    (F + 'material = "alumina"\nstep = 3', ['only format = "pdem" picks a frame']),
    (F + 'material = "alumina"\noverlaps = "ignore"',
     ['particles[0].overlaps = "ignore": unknown value; allowed: "error", "allow"']),
    (F + 'material = "alumina"\ncount = 3', ["particles[0].count: unknown key",
                                             "with file = ..."]),
])
def test_file_block_errors(tmp_path, block, needles):
    write_lammps_data(tmp_path / "bed.data", packing(), (0, 0, -0.01), (0.1, 0.1, 0.1))
    with pytest.raises(SceneError) as err:
        scene_with(tmp_path, block)
    assert str(err.value).startswith(str(tmp_path / "scene.toml"))
    for n in needles:
        assert n in str(err.value), (n, str(err.value))


def test_pdem_frame_needs_step_or_time_not_both(tmp_path):
    write_run(tmp_path / "run", [(0, 0.0, pdem_packing())])
    with pytest.raises(SceneError, match="give step or time"):
        scene_with(tmp_path, 'file = "run"\nformat = "pdem"\nmaterial = "alumina"\nstep = 0\n'
                             'time = 0.0')


def test_relative_file_is_relative_to_the_scene_file(tmp_path, monkeypatch):
    (tmp_path / "sub").mkdir()
    write_lammps_data(tmp_path / "sub" / "bed.data", packing(), (0, 0, -0.01), (0.1, 0.1, 0.1))
    (tmp_path / "sub" / "scene.toml").write_text(
        BASE + "[[particles]]\n" + F + 'types = { 1 = "alumina", 2 = "glass" }\n')
    monkeypatch.chdir(tmp_path)
    s = load_scene("sub/scene.toml")
    assert len(build_particles(s)["radius"]) == 3


def test_file_materials_need_their_own_interaction(tmp_path):
    write_lammps_data(tmp_path / "bed.data", packing(), (0, 0, -0.01), (0.1, 0.1, 0.1))
    path = tmp_path / "scene.toml"
    text = BASE.replace('[[interactions]]\nmaterials = ["glass", "glass"]', '[[x]]\nm = [1]')
    text = text.split("[[x]]")[0] + "[output]" + text.split("[output]")[1]
    path.write_text(text + "[[particles]]\n" + F + 'types = { 1 = "alumina", 2 = "glass" }\n')
    with pytest.raises(SceneError, match=r'\["glass", "glass"\].*particles\[0\] reads "glass" '
                                         "particles from a file"):
        load_scene(str(path))


# --------------------------------------------------------------------------- building them
def test_lammps_particles_are_loaded_exactly(tmp_path):
    p = packing(4)
    write_lammps_data(tmp_path / "bed.data", p, (0, 0, -0.01), (0.1, 0.1, 0.1))
    s = scene_with(tmp_path, F + 'types = { 1 = "alumina", 2 = "glass" }',
                   '[[particles]]\nmaterial = "alumina"\nradius = 0.002\n'
                   'positions = [[0.05, 0.05, 0.08]]\n')
    a = build_particles(s)
    assert np.array_equal(a["position"][:4], p["position"])
    assert np.array_equal(a["velocity"][:4], p["velocity"])
    assert np.array_equal(a["angular_velocity"][:4], p["omega"])
    assert a["radius"].tolist() == [R] * 4 + [0.002]
    assert a["material"].tolist() == [0, 1, 0, 1, 0] and a["gid"].tolist() == [0, 1, 2, 3, 4]
    assert kind_counts(s) == {("alumina", R): 2, ("glass", R): 2, ("alumina", 0.002): 1}


def test_polydisperse_kinds_are_the_extremes(tmp_path):
    p = packing(4)
    p["radius"] = np.array([0.002, 0.003, 0.0025, 0.003])
    p["type"][:] = 1
    p["density"][:] = 4000.0
    write_lammps_data(tmp_path / "bed.data", p, (0, 0, -0.01), (0.1, 0.1, 0.1))
    s = scene_with(tmp_path, F + 'material = "alumina"')
    assert kind_counts(s) == {("alumina", 0.002): 4, ("alumina", 0.003): 4}


@pytest.mark.parametrize("change, block, needles", [
    (lambda p: p["density"].__setitem__(1, 2600.0), F + 'types = { 1 = "alumina", 2 = "glass" }',
     ["line 13 (id 20): density 2600.0 kg/m^3 differs from 2500.0", "material 'glass'",
      "set materials.glass.density"]),
    (None, F + 'types = { 1 = "alumina" }', ["line 13 (id 20): type 2 has no material",
                                             'add 2 = "NAME" to types']),
    (lambda p: p["position"].__setitem__((2, 2), 0.2), F + 'types = { 1 = "alumina", 2 = '
     '"glass" }', ["line 14 (id 30): centre", "strictly inside the domain"]),
    (lambda p: p["velocity"].__setitem__((0, 0), 2e3), F + 'types = { 1 = "alumina", 2 = '
     '"glass" }', ["line 12 (id 10): velocity", "[-1000, 1000] [m/s]"]),
    (lambda p: p["radius"].__setitem__(0, 1e-8), F + 'types = { 1 = "alumina", 2 = "glass" }',
     ["radius 1e-08: must be in [1e-07, 1e+06] [m]"]),
])
def test_bad_file_contents_name_the_block_file_and_particle(tmp_path, change, block, needles):
    p = packing()
    if change is not None:
        change(p)
    write_lammps_data(tmp_path / "bed.data", p, (0, 0, -0.01), (0.1, 0.1, 0.1))
    with pytest.raises(SceneError) as err:
        build_particles(scene_with(tmp_path, block))
    assert str(err.value).startswith(f'{tmp_path / "scene.toml"}: particles[0].file = "bed.data": ')
    for n in needles:
        assert n in str(err.value), (n, str(err.value))


def test_overlapping_packing_needs_overlaps_allow(tmp_path):
    p = packing(touching=True)
    write_lammps_data(tmp_path / "bed.data", p, (0, 0, -0.01), (0.1, 0.1, 0.1))
    block = F + 'types = { 1 = "alumina", 2 = "glass" }'
    with pytest.raises(SceneError, match=r'particles 0 .* and 1 .* overlap by 1e-05 m; initial '
                                         r'particles must not overlap .*overlaps = "allow"'):
        build_particles(scene_with(tmp_path, block))
    a = build_particles(scene_with(tmp_path, block + '\noverlaps = "allow"'))
    assert np.array_equal(a["position"], p["position"])


def test_allow_covers_walls_touched_not_crossed(tmp_path):
    p = packing()
    p["position"][0, 2] = R - 1e-5             # resting on the floor, slightly pressed in
    write_lammps_data(tmp_path / "bed.data", p, (0, 0, -0.01), (0.1, 0.1, 0.1))
    block = F + 'types = { 1 = "alumina", 2 = "glass" }'
    with pytest.raises(SceneError, match='must not touch walls .*overlaps = "allow"'):
        build_particles(scene_with(tmp_path, block))
    build_particles(scene_with(tmp_path, block + '\noverlaps = "allow"'))
    p["position"][0, 2] = -1e-4                # behind the floor: refused even so
    write_lammps_data(tmp_path / "bed.data", p, (0, 0, -0.01), (0.1, 0.1, 0.1))
    with pytest.raises(SceneError, match="lies behind"):
        build_particles(scene_with(tmp_path, block + '\noverlaps = "allow"'))


def test_explicit_block_may_allow_overlaps(tmp_path):
    block = ('material = "alumina"\nradius = 0.003\n'
             'positions = [[0.05, 0.05, 0.05], [0.0555, 0.05, 0.05]]\n')
    with pytest.raises(SceneError, match='overlaps = "allow"'):
        build_particles(scene_with(tmp_path, block))
    assert len(build_particles(scene_with(tmp_path, block + 'overlaps = "allow"'))["gid"]) == 2


def test_later_blocks_are_placed_around_an_allowed_packing(tmp_path):
    p = packing(touching=True)
    write_lammps_data(tmp_path / "bed.data", p, (0, 0, -0.01), (0.1, 0.1, 0.1))
    block = F + 'types = { 1 = "alumina", 2 = "glass" }\noverlaps = "allow"'
    clash = ('[[particles]]\nmaterial = "alumina"\nradius = 0.003\n'
             f'positions = [[{p["position"][2][0] + 0.001}, 0.05, 0.02]]\n')
    with pytest.raises(SceneError, match=r"particles\[1\]: particles 2 .* and 3"):
        build_particles(scene_with(tmp_path, block, clash))
    rand = ('[[particles]]\nmaterial = "alumina"\nradius = 0.003\ncount = 200\n'
            'arrangement = "random"\nregion = { lo = [0, 0, 0.006], hi = [0.1, 0.1, 0.05] }\n')
    a = build_particles(scene_with(tmp_path, block, rand))
    d = np.linalg.norm(a["position"][3:, None] - a["position"][None, :3], axis=2)
    assert d.min() >= 2 * R


def test_csv_radius_from_column_or_block(tmp_path):
    p = packing()
    no_radius = {k: v for k, v in p.items() if k not in ("radius", "density", "type")}
    write_csv_packing(tmp_path / "bed.csv", no_radius)
    C = 'file = "bed.csv"\nformat = "csv"\nmaterial = "glass"\n'
    with pytest.raises(SceneError, match="has no radius column; give the block radius"):
        build_particles(scene_with(tmp_path, C))
    a = build_particles(scene_with(tmp_path, C + "radius = 0.003"))
    assert a["radius"].tolist() == [R] * 3 and a["material"].tolist() == [1] * 3
    assert np.array_equal(a["velocity"], p["velocity"])
    write_csv_packing(tmp_path / "bed.csv", {k: v for k, v in p.items() if k != "density"})
    with pytest.raises(SceneError, match="has a radius column and the block gives radius"):
        build_particles(scene_with(tmp_path, C + "radius = 0.003"))
    t = 'file = "bed.csv"\nformat = "csv"\ntypes = { 1 = "alumina", 2 = "glass" }\n'
    assert build_particles(scene_with(tmp_path, t))["material"].tolist() == [0, 1, 0]
    write_csv_packing(tmp_path / "bed.csv", {k: v for k, v in p.items() if k != "type"})
    with pytest.raises(SceneError, match="has no type column for types"):
        build_particles(scene_with(tmp_path, t))


def test_pdem_frame_block(tmp_path):
    frames = [(0, 0.0, pdem_packing()), (100, 0.5, pdem_packing(shift=0.001))]
    write_run(tmp_path / "run", frames)
    s = scene_with(tmp_path, 'file = "run"\nformat = "pdem"\ntypes = { 0 = "alumina" }\n'
                             "time = 0.1")
    a = build_particles(s)
    assert np.array_equal(a["position"], frames[0][2]["position"][::-1])
    s = scene_with(tmp_path, 'file = "run/particles.h5"\nformat = "pdem"\n'
                             'material = "glass"')
    with pytest.raises(SceneError, match=r"particle id 0: mass .* differs .*material 'glass'"):
        build_particles(s)


def test_parse_scene_from_text_resolves_against_the_working_folder(tmp_path, monkeypatch):
    write_lammps_data(tmp_path / "bed.data", packing(), (0, 0, -0.01), (0.1, 0.1, 0.1))
    monkeypatch.chdir(tmp_path)
    s = parse_scene(BASE + "[[particles]]\n" + F + 'types = { 1 = "alumina", 2 = "glass" }')
    assert len(build_particles(s)["gid"]) == 3
