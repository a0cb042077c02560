"""``--set KEY=VALUE``: scene overrides applied before validation (pdem.scene.overrides), on
``pdem run``, in the banner and in the checkpoint's stored scene text."""
from __future__ import annotations

import dataclasses
import subprocess
import sys

import h5py
import pytest

from pdem.scene import SceneError, embedded_scene_text, load_scene, parse_scene, source_text
from pdem.scene.overrides import apply_overrides, split_override


def pdem(*args, cwd, timeout=300):
    return subprocess.run([sys.executable, "-m", "pdem", *map(str, args)], cwd=cwd,
                          capture_output=True, text=True, timeout=timeout)


def test_split_override_parses_toml_values():
    assert split_override("simulation.dt=2e-6", "s") == (["simulation", "dt"], 2e-6)
    assert split_override('contact.normal="linear"', "s") == (["contact", "normal"], "linear")
    assert split_override("simulation.gravity=[0, 0, -1]", "s")[1] == [0, 0, -1]
    assert split_override("a.b = true", "s") == (["a", "b"], True)


def test_overrides_reach_every_kind_of_key():
    s = load_scene("sandpile", overrides=[
        "simulation.dt=2e-6", "interactions.0.friction=0.3", "materials.alumina.density=3900",
        'contact.normal="linear"', "contact.linear_stiffness=1e5", "simulation.gravity.2=-5",
        "neighbor.skin=0.001"])
    assert s.simulation.dt == 2e-6
    assert s.interactions[0].friction == 0.3
    assert s.materials[0].density == 3900.0
    assert s.contact.normal == "linear" and s.contact.linear_stiffness == 1e5
    assert s.simulation.gravity == (0.0, 0.0, -5.0)
    assert s.neighbor.skin == 0.001
    assert len(s.overrides) == 7


def test_later_override_wins_and_the_document_is_not_changed():
    doc = {"simulation": {"dt": 1.0}}
    out = apply_overrides(doc, ["simulation.dt=2", "simulation.dt=3"], "s")
    assert out["simulation"]["dt"] == 3 and doc["simulation"]["dt"] == 1.0


@pytest.mark.parametrize("item, needles", [
    ("simulation.dtt=1", ["simulation.dtt: unknown key", "allowed keys in [simulation]",
                          "as changed by --set simulation.dtt=1"]),
    ("interactions.9.friction=0.3", ["--set interactions.9.friction=0.3", "interactions.9: no "
                                     "such entry", "indices 0 to 1"]),
    ("interactions.x.friction=0.3", ["interactions is an array", "zero-based index in [0, 1]"]),
    ("simulation.dt=abc", ["'abc' is not a TOML value", "quoted string"]),
    ("nosuch.x=1", ["'nosuch' is not a section of the scene format", "simulation, domain"]),
    ("simulation.dt.x=1", ["simulation.dt = 5e-06 is a value", "simulation.dt.x does not exist"]),
    ("simulation.dt=-1", ["simulation.dt = -1: must be in (0, 1] [s]", "as changed by --set"]),
    ("simulation.dt", ["must be KEY=VALUE"]),
    ("materials.alumina.poisson_ratio=0.7", ["poisson_ratio = 0.7: must be in [0, 0.5)"]),
])
def test_bad_overrides_name_the_item_and_what_is_allowed(item, needles):
    with pytest.raises(SceneError) as err:
        load_scene("sandpile", overrides=[item])
    assert str(err.value).startswith("<embedded sandpile>: ")
    for n in needles:
        assert n in str(err.value), (n, str(err.value))


def test_an_array_of_tables_the_scene_lacks_cannot_be_changed():
    with pytest.raises(SceneError, match=r"the scene has no \[\[walls\]\] entries to change"):
        load_scene("two-spheres", overrides=['walls.0.material="alumina"'])


def test_source_text_of_an_overridden_scene_parses_to_the_same_scene():
    s = load_scene("two-spheres", overrides=["simulation.dt=1e-6", "interactions.0.friction=0.3"])
    text = source_text(s)
    assert "--set simulation.dt=1e-6" in text
    back = parse_scene(text, source=s.source, name=s.name)
    assert back.overrides == ()
    assert dataclasses.replace(back, overrides=s.overrides) == s
    # without overrides the text is the source's, byte for byte
    assert source_text(load_scene("two-spheres")) == embedded_scene_text("two-spheres")


def test_run_with_set_banner_checkpoint_and_restart(tmp_path):
    sets = ["--set", "simulation.dt=1e-6", "--set", "interactions.0.friction=0.3"]
    out = pdem("run", "two-spheres", "--steps", "20", "--no-frames", "--out", "a", *sets,
               cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    assert "changed by --set simulation.dt=1e-6, --set interactions.0.friction=0.3" in out.stdout
    assert "dt = 1.000e-06 s (given)" in out.stdout
    with h5py.File(tmp_path / "a" / "checkpoint.h5") as h5:
        stored = h5["scene/toml"][()].decode()
    scene = load_scene("two-spheres", overrides=sets[1::2])
    assert dataclasses.replace(parse_scene(stored, source=scene.source, name=scene.name),
                               overrides=scene.overrides) == scene
    # the same --set continues the run; so does the stored text, which needs none
    again = pdem("run", "two-spheres", "--steps", "5", "--no-frames", "--out", "b", *sets,
                 "--restart", "a/checkpoint.h5", cwd=tmp_path)
    assert again.returncode == 0, again.stderr
    (tmp_path / "stored.toml").write_text(stored)
    stored_run = pdem("run", "stored.toml", "--steps", "5", "--no-frames", "--out", "c",
                      "--restart", "a/checkpoint.h5", cwd=tmp_path)
    assert stored_run.returncode == 0, stored_run.stderr
    # without the changes the checkpoint belongs to another scene
    plain = pdem("run", "two-spheres", "--steps", "5", "--no-frames", "--out", "d",
                 "--restart", "a/checkpoint.h5", cwd=tmp_path)
    assert plain.returncode == 2 and "interactions[0].friction" in plain.stderr, plain.stderr


def test_run_with_a_bad_set_is_an_input_error(tmp_path):
    out = pdem("run", "two-spheres", "--steps", "1", "--set", "simulation.dt=0", cwd=tmp_path)
    assert out.returncode == 2, out.stderr
    assert "simulation.dt = 0: must be in (0, 1] [s]" in out.stderr
    assert "Traceback" not in out.stderr
