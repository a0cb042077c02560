"""Scene parsing and validation (pdem.scene): every bad input is a SceneError naming the file,
the key path and what is allowed; good scenes load with their defaults."""
from __future__ import annotations

import copy
import dataclasses
import json
import math

import pytest

from pdem.scene import (
    SceneError,
    embedded_scene_text,
    list_embedded_scenes,
    load_scene,
    parse_scene,
)


# --------------------------------------------------------------------------------------------
# A tiny TOML writer for the test documents (tables, arrays of tables, inline tables).
# --------------------------------------------------------------------------------------------

def _value(v):
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, float):
        return repr(v) if math.isfinite(v) else ("nan" if math.isnan(v) else
                                                 ("inf" if v > 0 else "-inf"))
    if isinstance(v, int):
        return str(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{k} = {_value(x)}" for k, x in v.items()) + " }"
    raise TypeError(v)


def _is_table_array(v):
    return isinstance(v, list) and v and all(isinstance(x, dict) for x in v)


def dump(doc: dict) -> str:
    """TOML text of ``doc``: dicts are [sections] (nested: [a.b]), lists of dicts [[arrays]]
    whose own dict values are written inline; top-level scalars come first."""
    head, lines = [], []

    def section(prefix, t):
        lines.append(f"[{prefix}]")
        for k, v in t.items():
            if not isinstance(v, dict):
                lines.append(f"{k} = {_value(v)}")
        for k, v in t.items():
            if isinstance(v, dict):
                section(f"{prefix}.{k}", v)

    for key, val in doc.items():
        if _is_table_array(val):
            for entry in val:
                lines.append(f"[[{key}]]")
                lines.extend(f"{k} = {_value(v)}" for k, v in entry.items())
        elif isinstance(val, dict):
            section(key, val)
        else:
            head.append(f"{key} = {_value(val)}")
    return "\n".join(head + lines) + "\n"


BASE = {
    "simulation": {"dt": "auto", "duration": 1.0},
    "domain": {"lo": [0.0, 0.0, 0.0], "hi": [0.3, 0.03, 0.4]},
    "contact": {"normal": "hertz", "damping": "restitution", "tangential": "mindlin",
                "rolling": "none", "stiffness_reduction": 10},
    "materials": {
        "alumina": {"density": 4000.0, "youngs_modulus": 380e9, "shear_modulus": 154e9,
                    "poisson_ratio": 0.23},
        "glass": {"density": 2500.0, "youngs_modulus": 70e9, "poisson_ratio": 0.25},
    },
    "interactions": [
        {"materials": ["glass", "alumina"], "restitution": 0.9, "friction": 0.092},
        {"materials": ["alumina", "alumina"], "restitution": 0.9, "friction": 0.092},
    ],
    "walls": [
        {"kind": "plane", "point": [0.0, 0.0, 0.0], "normal": [0.0, 0.0, 2.0],
         "material": "glass", "name": "floor"},
        {"kind": "rectangle", "corner": [0.15, 0.0, 0.0], "edge1": [0.0, 0.03, 0.0],
         "edge2": [0.0, 0.0, 0.05], "material": "glass"},
    ],
    "particles": [
        {"material": "alumina", "radius": 0.003, "count": 50, "arrangement": "random",
         "region": {"lo": [0.0, 0.0, 0.1], "hi": [0.3, 0.03, 0.4]}, "seed": 1},
        {"material": "alumina", "radius": 0.003, "positions": [[0.1, 0.015, 0.05]],
         "velocities": [[0.0, 0.0, -1.0]]},
    ],
    "output": {"interval": 0.05, "diagnostics_every": 100},
}


def write(tmp_path, doc, name="scene.toml"):
    path = tmp_path / name
    path.write_text(dump(doc) if isinstance(doc, dict) else doc)
    return path


def base():
    return copy.deepcopy(BASE)


def error_of(tmp_path, doc) -> str:
    path = write(tmp_path, doc)
    with pytest.raises(SceneError) as info:
        load_scene(str(path))
    msg = str(info.value)
    assert "scene.toml" in msg, msg
    assert "\n" not in msg, msg
    return msg


# --------------------------------------------------------------------------------------------
# Good scenes
# --------------------------------------------------------------------------------------------

def test_dump_round_trips_base(tmp_path):
    import tomllib
    assert tomllib.loads(dump(BASE)) == json.loads(json.dumps(BASE))


def test_base_scene_loads_with_normalised_normal_sorted_pairs_and_defaults(tmp_path):
    path = write(tmp_path, base())
    s = load_scene(str(path))
    assert s.name == "scene" and s.source == str(path)
    assert s.simulation.dt is None
    assert s.simulation.dt_fraction == 0.2
    assert s.simulation.gravity == (0.0, 0.0, -9.81)
    assert s.simulation.max_impact_speed == 3.0
    assert s.contact.stiffness_reduction == 10.0
    assert s.contact.linear_stiffness is None and s.contact.collision_duration is None
    assert [m.name for m in s.materials] == ["alumina", "glass"]
    assert s.materials[0].shear_modulus == 154e9
    glass = s.materials[1]
    assert glass.shear_modulus == pytest.approx(70e9 / (2 * 1.25), rel=1e-15)
    assert [it.materials for it in s.interactions] == [("alumina", "glass"),
                                                       ("alumina", "alumina")]
    assert s.interactions[0].rolling_friction == 0.0
    assert s.walls[0].normal == (0.0, 0.0, 1.0) and s.walls[0].name == "floor"
    assert s.walls[1].kind == "rectangle" and s.walls[1].edge2 == (0.0, 0.0, 0.05)
    gen, expl = s.particles
    assert gen.count == 50 and gen.arrangement == "random" and gen.seed == 1
    assert gen.region_lo == (0.0, 0.0, 0.1) and gen.region_hi == (0.3, 0.03, 0.4)
    assert gen.velocity == (0.0, 0.0, 0.0) and gen.positions is None
    assert expl.positions == ((0.1, 0.015, 0.05),)
    assert expl.velocities == ((0.0, 0.0, -1.0),) and expl.angular_velocities is None
    assert s.output.progress_every == 2.0
    assert s.neighbor.skin is None
    assert s.decomposition.axis == "auto" and s.decomposition.imbalance_threshold == 1.1
    assert s.stability.max_overlap_ratio == 0.05
    assert s.description == ""


def test_minimal_scene_defaults(tmp_path):
    doc = {
        "simulation": {"duration": 0.1},
        "domain": {"lo": [0, 0, 0], "hi": [1, 1, 1]},
        "materials": {"a": {"density": 1000, "youngs_modulus": 1e7, "poisson_ratio": 0.25}},
        "particles": [{"material": "a", "radius": 0.01, "positions": [[0.5, 0.5, 0.5]]}],
        "output": {"interval": 0.01},
    }
    s = load_scene(str(write(tmp_path, "# tiny scene\n" + dump(doc), name="tiny.toml")))
    assert s.name == "tiny" and s.description == "tiny scene"
    assert s.domain.hi == (1.0, 1.0, 1.0) and isinstance(s.domain.hi[0], float)
    c = s.contact
    assert (c.normal, c.damping, c.tangential, c.rolling, c.stiffness_reduction) == \
        ("hertz", "restitution", "mindlin", "none", 1.0)
    assert s.interactions == () and s.walls == ()   # a lone particle needs no pair entry
    assert s.output.diagnostics_every == 100
    assert s.materials[0].shear_modulus == pytest.approx(1e7 / 2.5)


def test_explicit_optional_values(tmp_path):
    doc = base()
    doc["simulation"].update(dt=1e-5, dt_fraction=1.0, gravity=[0, 0, 0], max_impact_speed=2)
    doc["contact"] = {"normal": "linear", "collision_duration": 1e-4}
    doc["interactions"][0]["rolling_friction"] = 0.01
    doc["particles"][1]["angular_velocities"] = [[1.0, 2.0, 3.0]]
    doc["particles"][0]["velocity"] = [0.0, 0.0, -0.5]
    doc["output"]["progress_every"] = 5
    doc["neighbor"] = {"skin": 0.001}
    doc["decomposition"] = {"axis": "z", "imbalance_threshold": 1.5}
    doc["stability"] = {"max_overlap_ratio": 0.1}
    s = load_scene(str(write(tmp_path, doc)))
    assert s.simulation.dt == 1e-5 and s.simulation.dt_fraction == 1.0
    assert s.simulation.max_impact_speed == 2.0
    assert s.contact.normal == "linear" and s.contact.collision_duration == 1e-4
    assert s.interactions[0].rolling_friction == 0.01
    assert s.particles[1].angular_velocities == ((1.0, 2.0, 3.0),)
    assert s.particles[0].velocity == (0.0, 0.0, -0.5)
    assert s.output.progress_every == 5.0
    assert s.neighbor.skin == 0.001
    assert s.decomposition.axis == "z" and s.decomposition.imbalance_threshold == 1.5
    assert s.stability.max_overlap_ratio == 0.1
    doc["contact"] = {"normal": "linear", "linear_stiffness": 1e5}
    assert load_scene(str(write(tmp_path, doc))).contact.linear_stiffness == 1e5


def test_scene_is_frozen(tmp_path):
    s = load_scene(str(write(tmp_path, base())))
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.simulation.duration = 2.0  # type: ignore[misc]


def test_embedded_scenes_all_load():
    scenes = dict(list_embedded_scenes())
    assert {"sandpile", "sandpile-full", "two-spheres", "sphere-on-plane"} <= set(scenes)
    for name, description in scenes.items():
        assert description and not description.startswith("#")
        s = load_scene(name)
        assert s.name == name and s.source == f"<embedded {name}>"
        assert s.description == description
        assert embedded_scene_text(name).startswith("# ")


def test_sandpile_matches_the_paper():
    s = load_scene("sandpile")
    full = load_scene("sandpile-full")
    assert s.simulation.dt == 5e-6 and s.contact.stiffness_reduction == 10
    assert full.simulation.dt == 1e-6 and full.contact.stiffness_reduction == 1
    assert s.simulation.duration == 5.0 and s.simulation.max_impact_speed == 3.0
    assert (s.contact.normal, s.contact.damping, s.contact.tangential) == \
        ("hertz", "restitution", "mindlin")
    mats = {m.name: m for m in s.materials}
    assert (mats["alumina"].density, mats["alumina"].youngs_modulus,
            mats["alumina"].shear_modulus, mats["alumina"].poisson_ratio) == \
        (4000.0, 380e9, 154e9, 0.23)
    assert (mats["glass"].density, mats["glass"].youngs_modulus,
            mats["glass"].shear_modulus, mats["glass"].poisson_ratio) == \
        (2500.0, 70e9, 28e9, 0.25)
    assert {it.materials for it in s.interactions} == {("alumina", "alumina"),
                                                       ("alumina", "glass")}
    assert all(it.friction == 0.092 and it.restitution == 0.98 for it in s.interactions)
    # poured from an inlet, as Zhou et al. (1999) fed their pile
    assert not s.particles and sum(i.count for i in s.inlets) == 4000
    assert all(i.radius == 0.003 for i in s.inlets)
    assert [w.kind for w in s.walls].count("rectangle") == 1
    assert s.output.interval == 0.05 and s.output.diagnostics_every == 100
    # identical apart from the stiffness reduction, dt and the description
    same = dataclasses.replace(full, name=s.name, source=s.source, description=s.description,
                               simulation=s.simulation, contact=s.contact)
    assert same == s


def test_file_path_wins_and_unknown_name(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    write(tmp_path, base(), name="sandpile")
    assert load_scene("sandpile").source == "sandpile"  # an existing file wins
    with pytest.raises(SceneError, match=r"nosuch: no such scene file.*embedded scenes: .*sandpile"):
        load_scene("nosuch")
    with pytest.raises(SceneError, match="no embedded scene"):
        embedded_scene_text("nosuch")
    (tmp_path / "adir").mkdir()
    with pytest.raises(SceneError, match="adir: not a file"):
        load_scene("adir")


def test_missing_file(tmp_path):
    missing = tmp_path / "absent.toml"
    with pytest.raises(SceneError) as info:
        load_scene(str(missing))
    assert str(missing) in str(info.value) and "no such scene file" in str(info.value)


def test_broken_toml_reports_line_and_column(tmp_path):
    text = dump(base()).replace("duration = 1.0", "duration = = 1.0")
    msg = error_of(tmp_path, text)
    assert "invalid TOML" in msg and "line 3" in msg and "column" in msg


def test_parse_scene_names_its_source():
    with pytest.raises(SceneError, match=r"^my-source: simulation: missing"):
        parse_scene("", source="my-source")


# --------------------------------------------------------------------------------------------
# Bad scenes: (edit of the base document, substrings the message must contain)
# --------------------------------------------------------------------------------------------

def _set(path, value):
    """An edit setting doc[path...] = value (path: tuple of keys/indices)."""
    def edit(doc):
        target = doc
        for k in path[:-1]:
            target = target[k]
        target[path[-1]] = value
    return edit


def _delete(path):
    def edit(doc):
        target = doc
        for k in path[:-1]:
            target = target[k]
        del target[path[-1]]
    return edit


def _also(*edits):
    def edit(doc):
        for e in edits:
            e(doc)
    return edit


MAT = ("materials", "alumina")
INT0 = ("interactions", 0)
GEN = ("particles", 0)
EXPL = ("particles", 1)

BAD = {
    # unknown keys, listing the allowed ones
    "unknown top key": (_set(("extras",), {"a": 1}), ["extras: unknown key", "simulation",
                                                      "stability"]),
    "unknown simulation key": (_set(("simulation", "dtt"), 1.0),
                               ["simulation.dtt: unknown key", "dt_fraction", "max_impact_speed"]),
    "unknown material key": (_set(MAT + ("colour",), "red"),
                             ["materials.alumina.colour: unknown key", "density",
                              "poisson_ratio"]),
    "unknown interaction key": (_set(INT0 + ("cor",), 0.5),
                                ["interactions[0].cor: unknown key", "restitution"]),
    "unknown wall key": (_set(("walls", 1, "normal"), [1.0, 0.0, 0.0]),
                         ["walls[1].normal: unknown key", "rectangle", "edge1"]),
    "unknown region key": (_set(GEN + ("region",), {"lo": [0, 0, 0.1], "hi": [0.3, 0.03, 0.4],
                                                    "mid": [0, 0, 0]}),
                           ["particles[0].region.mid: unknown key", "lo, hi"]),
    "explicit key in generated block": (_set(GEN + ("velocities",), [[0, 0, 0]]),
                                        ["particles[0].velocities: unknown key", "velocity"]),
    "unknown output key": (_set(("output", "every"), 3), ["output.every: unknown key",
                                                           "interval"]),
    # types
    "string for number": (_set(MAT + ("density",), "4000"),
                          ['materials.alumina.density = "4000"', "must be a number in [1, 100000] [kg/m^3]",
                           "a string"]),
    "bool for number": (_set(INT0 + ("restitution",), True),
                        ["interactions[0].restitution = true", "a boolean"]),
    "nan": (_set(MAT + ("density",), float("nan")), ["materials.alumina.density", "finite"]),
    "table for number": (_set(("simulation", "duration"), {"a": 1}),
                         ["simulation.duration", "must be a number in (0, 1e+06] [s]"]),
    "float count": (_set(GEN + ("count",), 2.5), ["particles[0].count = 2.5",
                                                  "must be an integer in [1, 100000000]"]),
    "string dt": (_set(("simulation", "dt"), "fast"),
                  ['simulation.dt = "fast"', 'a number in (0, 1] [s] or "auto"']),
    "bool dt": (_set(("simulation", "dt"), False), ["simulation.dt = false", '"auto"']),
    "number enum": (_set(("contact", "normal"), 1), ["contact.normal = 1", '"hertz", "linear"']),
    "materials not a table": (_set(("materials",), 3), ["materials = 3", "must be a table"]),
    "particles not table array": (_set(("particles",), 3), ["particles = 3", "[[particles]]"]),
    # vectors
    "short gravity": (_set(("simulation", "gravity"), [0.0, -9.81]),
                      ["simulation.gravity = [0.0, -9.81]", "3 numbers", "got 2"]),
    "string in vector": (_set(("domain", "lo"), [0, "a", 0]), ["domain.lo", "3 numbers"]),
    "long position": (_set(EXPL + ("positions",), [[0.1, 0.01, 0.05, 1.0]]),
                      ["particles[1].positions[0]", "3 numbers", "got 4"]),
    "empty positions": (_set(EXPL + ("positions",), []),
                        ["particles[1].positions = []", "non-empty array of 3-vectors"]),
    # ranges
    "poisson 0.7": (_set(MAT + ("poisson_ratio",), 0.7),
                    ["materials.alumina.poisson_ratio = 0.7: must be in [0, 0.5)"]),
    "poisson 0.5": (_set(MAT + ("poisson_ratio",), 0.5),
                    ["materials.alumina.poisson_ratio = 0.5: must be in [0, 0.5)"]),
    "poisson negative": (_set(MAT + ("poisson_ratio",), -0.1), ["= -0.1: must be in [0, 0.5)"]),
    "restitution > 1": (_set(INT0 + ("restitution",), 1.2),
                        ["interactions[0].restitution = 1.2: must be in [0, 1]"]),
    "restitution < 0": (_set(INT0 + ("restitution",), -0.2), ["must be in [0, 1]"]),
    "friction < 0": (_set(INT0 + ("friction",), -0.1),
                     ["interactions[0].friction = -0.1: must be in [0, 100]"]),
    "rolling friction < 0": (_set(INT0 + ("rolling_friction",), -1.0),
                             ["interactions[0].rolling_friction = -1.0: must be in [0, 100]"]),
    "zero radius": (_set(GEN + ("radius",), 0.0), ["particles[0].radius = 0.0: must be in [1e-07, 1e+06] [m]"]),
    "negative density": (_set(MAT + ("density",), -1),
                         ["materials.alumina.density = -1: must be in [1, 100000] [kg/m^3]"]),
    "zero youngs": (_set(MAT + ("youngs_modulus",), 0),
                    ["materials.alumina.youngs_modulus = 0: must be in [1000, 1e+13] [Pa]"]),
    "zero shear": (_set(MAT + ("shear_modulus",), 0.0),
                   ["materials.alumina.shear_modulus = 0.0: must be in [1000, 1e+13] [Pa]"]),
    "zero duration": (_set(("simulation", "duration"), 0),
                      ["simulation.duration = 0: must be in (0, 1e+06] [s]"]),
    "zero dt": (_set(("simulation", "dt"), 0.0), ["simulation.dt = 0.0: must be in (0, 1] [s]"]),
    "negative dt": (_set(("simulation", "dt"), -1e-5), ["simulation.dt = -1e-05: must be in (0, 1] [s]"]),
    "zero interval": (_set(("output", "interval"), 0.0), ["output.interval = 0.0: must be in (0, 1e+06] [s]"]),
    "zero progress": (_set(("output", "progress_every"), 0), ["output.progress_every = 0",
                                                               "must be in (0, 1e+09] [s]"]),
    "zero impact speed": (_set(("simulation", "max_impact_speed"), 0.0),
                          ["simulation.max_impact_speed = 0.0: must be in [0.001, 1000] [m/s]"]),
    "dt_fraction 0": (_set(("simulation", "dt_fraction"), 0.0),
                      ["simulation.dt_fraction = 0.0: must be in [0.001, 1]"]),
    "dt_fraction 1.5": (_set(("simulation", "dt_fraction"), 1.5),
                        ["simulation.dt_fraction = 1.5: must be in [0.001, 1]"]),
    "stiffness reduction < 1": (_set(("contact", "stiffness_reduction"), 0.5),
                                ["contact.stiffness_reduction = 0.5: must be in [1, 1e+06]"]),
    "domain lo >= hi": (_set(("domain", "hi"), [0.3, 0.0, 0.4]),
                        ["domain.hi = [0.3, 0.0, 0.4]", "must be > domain.lo", "fails on y"]),
    "diagnostics_every 0": (_set(("output", "diagnostics_every"), 0),
                            ["output.diagnostics_every = 0: must be in [1, 1000000000]"]),
    "axis w": (_set(("decomposition",), {"axis": "w"}),
               ['decomposition.axis = "w"', '"auto", "x", "y", "z"']),
    "imbalance 1": (_set(("decomposition",), {"imbalance_threshold": 1.0}),
                    ["decomposition.imbalance_threshold = 1.0: must be in (1, 100]"]),
    "max overlap 0": (_set(("stability",), {"max_overlap_ratio": 0.0}),
                      ["stability.max_overlap_ratio = 0.0: must be in (0, 1)"]),
    "max overlap 1": (_set(("stability",), {"max_overlap_ratio": 1}),
                      ["stability.max_overlap_ratio = 1: must be in (0, 1)"]),
    "skin 0": (_set(("neighbor",), {"skin": 0.0}), ["neighbor.skin = 0.0: must be in (0, 1e+06] [m]"]),
    # required keys and sections
    "no simulation": (_delete(("simulation",)), ["simulation: missing"]),
    "no duration": (_delete(("simulation", "duration")),
                    ["simulation.duration: missing", "a number in (0, 1e+06] [s]"]),
    "no domain": (_delete(("domain",)), ["domain: missing"]),
    "no density": (_delete(MAT + ("density",)), ["materials.alumina.density: missing",
                                                  "in [1, 100000] [kg/m^3]"]),
    "no output": (_delete(("output",)), ["output: missing"]),
    "no particles": (_delete(("particles",)), ["particles: missing", "[[particles]]"]),
    "no friction": (_delete(INT0 + ("friction",)), ["interactions[0].friction: missing", "in [0, 100]"]),
    "no wall material": (_delete(("walls", 0, "material")), ["walls[0].material: missing"]),
    # references and pairs
    "undefined material in interaction": (
        _set(INT0 + ("materials",), ["glass", "steel"]),
        ['interactions[0].materials = ["glass", "steel"]', '"steel" not defined',
         '"alumina", "glass"']),
    "undefined wall material": (_set(("walls", 0, "material"), "steel"),
                                ['walls[0].material = "steel"', "not defined", '"alumina"']),
    "undefined particle material": (_set(EXPL + ("material",), "steel"),
                                    ['particles[1].material = "steel"', "not defined"]),
    "interaction pair one name": (_set(INT0 + ("materials",), ["glass"]),
                                  ["interactions[0].materials", "two material names"]),
    "interaction twice": (_set(("interactions", 1, "materials"), ["alumina", "glass"]),
                          ["interactions[1].materials", "already given in interactions[0]"]),
    "missing particle-wall pair": (
        lambda d: d["interactions"].pop(0),
        ['interactions: no entry for the material pair ["alumina", "glass"]', "particle-wall",
         "walls[0]", "restitution in [0, 1]"]),
    "missing particle-particle pair": (
        lambda d: d["interactions"].pop(1),
        ['["alumina", "alumina"]', "particle-particle"]),
    # particles
    "particle outside domain": (_set(EXPL + ("positions",), [[0.1, 0.015, 0.5]]),
                                ["particles[1].positions[0] = [0.1, 0.015, 0.5]",
                                 "strictly inside the domain"]),
    "velocities length": (_set(EXPL + ("velocities",), [[0, 0, 0], [0, 0, 1]]),
                          ["particles[1].velocities", "has 2 entries", "one per position (1)"]),
    "angular velocities length": (
        _set(EXPL + ("angular_velocities",), [[0, 0, 0], [0, 0, 1]]),
        ["particles[1].angular_velocities", "has 2 entries"]),
    "count 0": (_set(GEN + ("count",), 0), ["particles[0].count = 0: must be in [1, 100000000]"]),
    "count negative": (_set(GEN + ("count",), -5), ["particles[0].count = -5: must be in [1, 100000000]"]),
    "arrangement missing": (_delete(GEN + ("arrangement",)),
                            ["particles[0].arrangement: missing", '"random", "lattice"']),
    "arrangement unknown": (_set(GEN + ("arrangement",), "hcp"),
                            ['particles[0].arrangement = "hcp"', '"random", "lattice"']),
    "region missing": (_delete(GEN + ("region",)), ["particles[0].region: missing"]),
    "region not a table": (_set(GEN + ("region",), [0, 1]), ["particles[0].region = [0, 1]",
                                                             "lo = [x, y, z]"]),
    "region outside domain": (_set(GEN + ("region",), {"lo": [0, 0, 0.1],
                                                       "hi": [0.3, 0.03, 0.5]}),
                              ["particles[0].region.hi = [0.3, 0.03, 0.5]",
                               "inside the domain"]),
    "region lo >= hi": (_set(GEN + ("region",), {"lo": [0.2, 0, 0.1], "hi": [0.1, 0.03, 0.4]}),
                        ["particles[0].region.hi", "must be > region.lo", "fails on x"]),
    "region thinner than a diameter": (
        _set(GEN + ("region",), {"lo": [0, 0, 0.1], "hi": [0.3, 0.005, 0.4]}),
        ["particles[0].region", "one diameter", "fails on y"]),
    "negative seed": (_set(GEN + ("seed",), -1), ["particles[0].seed = -1: must be in [0, 9223372036854775807]"]),
    "explicit and generated": (_set(EXPL + ("count",), 3),
                               ["particles[1]", "not both", "count"]),
    "neither explicit nor generated": (_delete(EXPL + ("positions",)),
                                       ["particles[1]", "needs either positions"]),
    # walls
    "zero plane normal": (_set(("walls", 0, "normal"), [0, 0, 0]),
                          ["walls[0].normal = [0, 0, 0]", "non-zero length"]),
    "zero edge": (_set(("walls", 1, "edge1"), [0.0, 0.0, 0.0]),
                  ["walls[1].edge1 = [0.0, 0.0, 0.0]", "non-zero length"]),
    "edges not perpendicular": (_set(("walls", 1, "edge2"), [0.0, 0.001, 0.05]),
                                ["walls[1].edge2 = [0.0, 0.001, 0.05]", "perpendicular",
                                 "1e-09"]),
    "wall kind": (_set(("walls", 0, "kind"), "sphere"),
                  ['walls[0].kind = "sphere"', '"plane", "rectangle"']),
    "wall kind missing": (_delete(("walls", 0, "kind")), ["walls[0].kind: missing"]),
    # contact enums and linear-spring keys
    "normal unknown": (_set(("contact", "normal"), "hooke"),
                       ['contact.normal = "hooke"', 'allowed: "hertz", "linear"']),
    "damping unknown": (_set(("contact", "damping"), "viscous"),
                        ['contact.damping = "viscous"', '"restitution", "paper", "none"']),
    "tangential unknown": (_set(("contact", "tangential"), "coulomb"),
                           ['contact.tangential = "coulomb"', '"mindlin", "none"']),
    "rolling damping without epsd": (_set(("contact", "rolling_damping"), 0.3),
                                     ["contact.rolling_damping = 0.3", 'only used with rolling = "epsd"']),
    "rolling damping out of range": (_set(("contact",), {"rolling": "epsd", "rolling_damping": 1.5}),
                                     ["contact.rolling_damping = 1.5", "in [0, 1]"]),
    "rolling unknown": (_set(("contact", "rolling"), "spin"),
                        ['contact.rolling = "spin"', "unknown value", '"none", "constant_torque", "epsd"']),
    "linear without stiffness": (_set(("contact", "normal"), "linear"),
                                 ["contact:", "exactly one of linear_stiffness",
                                  "collision_duration", "neither is given"]),
    "linear with both": (_set(("contact",), {"normal": "linear", "linear_stiffness": 1e5,
                                             "collision_duration": 1e-4}),
                         ["contact:", "exactly one", "both are given"]),
    "hertz with linear stiffness": (_set(("contact", "linear_stiffness"), 1e5),
                                    ["contact.linear_stiffness = 100000.0",
                                     'only allowed with normal = "linear"']),
    "hertz with collision duration": (_set(("contact", "collision_duration"), 1e-4),
                                      ["contact.collision_duration", 'normal = "linear"']),
    "negative linear stiffness": (_set(("contact",), {"normal": "linear",
                                                      "linear_stiffness": -1.0}),
                                  ["contact.linear_stiffness = -1.0: must be in [1e-06, 1e+15] [N/m]"]),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_scene_message(tmp_path, case):
    edit, expected = BAD[case]
    doc = base()
    edit(doc)
    msg = error_of(tmp_path, doc)
    for part in expected:
        assert part in msg, f"{case}: {part!r} not in {msg!r}"


def test_message_format_matches_the_design_example(tmp_path):
    doc = base()
    doc["materials"]["alumina"]["poisson_ratio"] = 0.7
    path = write(tmp_path, doc)
    with pytest.raises(SceneError) as info:
        load_scene(str(path))
    assert str(info.value) == f"{path}: materials.alumina.poisson_ratio = 0.7: must be in [0, 0.5)"


def test_embedded_scene_errors_name_the_embedded_source():
    text = embedded_scene_text("two-spheres").replace("restitution = 0.98", "restitution = 2.0")
    with pytest.raises(SceneError, match=r"^<embedded x>: interactions\[0\]\.restitution = 2\.0"):
        parse_scene(text, source="<embedded x>")


# --------------------------------------------------------------------------------------------
# [output] formats, extra_fields, checkpoint_interval
# --------------------------------------------------------------------------------------------

def test_output_format_defaults(tmp_path):
    s = load_scene(str(write(tmp_path, base())))
    assert s.output.formats == ("xdmf",)
    assert s.output.extra_fields == ()
    assert s.output.checkpoint_interval is None


def test_output_formats_extra_fields_and_checkpoint_interval(tmp_path):
    doc = base()
    doc["output"].update(formats=["vtu", "xdmf"], extra_fields=["rank", "f"],
                         checkpoint_interval=0.02)
    s = load_scene(str(write(tmp_path, doc)))
    assert s.output.formats == ("vtu", "xdmf")          # order kept
    assert s.output.extra_fields == ("rank", "f")
    assert s.output.checkpoint_interval == 0.02
    doc["output"].update(formats=["vtu"], extra_fields=[], checkpoint_interval=1)
    s = load_scene(str(write(tmp_path, doc)))
    assert s.output.formats == ("vtu",) and s.output.extra_fields == ()
    assert s.output.checkpoint_interval == 1.0


BAD_OUTPUT = {
    "formats not an array": ({"formats": "vtu"},
                             ['output.formats = "vtu": must be an array of distinct values from '
                              '"xdmf", "vtu"', "not a string"]),
    "formats empty": ({"formats": []}, ["output.formats = []: empty", "at least one"]),
    "format unknown": ({"formats": ["xdmf", "vtk"]},
                       ['output.formats[1] = "vtk": unknown value; allowed: "xdmf", "vtu"']),
    "format not a string": ({"formats": [1]}, ["output.formats[0] = 1", "not an integer"]),
    "format twice": ({"formats": ["vtu", "vtu"]}, ['output.formats = ["vtu", "vtu"]: lists '
                                                    '"vtu" twice']),
    "extra field unknown": ({"extra_fields": ["torque"]},
                            ['output.extra_fields[0] = "torque": unknown value; allowed: "f", '
                             '"rank"']),
    "extra field twice": ({"extra_fields": ["f", "f"]}, ['lists "f" twice']),
    "checkpoint interval 0": ({"checkpoint_interval": 0},
                              ["output.checkpoint_interval = 0: must be in (0, 1e+06] [s]"]),
    "checkpoint interval negative": ({"checkpoint_interval": -1.0},
                                     ["output.checkpoint_interval = -1.0: must be in (0, 1e+06]"]),
    "checkpoint interval string": ({"checkpoint_interval": "1s"},
                                   ['output.checkpoint_interval = "1s"', "a string"]),
}


@pytest.mark.parametrize("case", sorted(BAD_OUTPUT))
def test_bad_output_key_message(tmp_path, case):
    edit, expected = BAD_OUTPUT[case]
    doc = base()
    doc["output"].update(edit)
    msg = error_of(tmp_path, doc)
    for part in expected:
        assert part in msg, f"{case}: {part!r} not in {msg!r}"
