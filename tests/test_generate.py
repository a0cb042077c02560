"""Initial particle placement (pdem.engine.generate): determinism, no overlaps, regions, lattice,
clear errors for dense blocks, overlapping particles and particles in walls."""
from __future__ import annotations

import os
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

import pdem.engine.generate as gen
from pdem.engine.generate import LATTICE_SPACING, build_particles, lattice_shape
from pdem.scene import SceneError, load_scene, parse_scene

HEADER = """
[simulation]
duration = 1.0
[domain]
lo = [0.0, 0.0, 0.0]
hi = [0.1, 0.1, 0.2]
[materials.a]
density = 2500.0
youngs_modulus = 1e8
poisson_ratio = 0.25
[materials.b]
density = 1000.0
youngs_modulus = 1e7
poisson_ratio = 0.3
[[interactions]]
materials = ["a", "a"]
restitution = 0.5
friction = 0.3
[[interactions]]
materials = ["a", "b"]
restitution = 0.5
friction = 0.3
[[interactions]]
materials = ["b", "b"]
restitution = 0.5
friction = 0.3
[output]
interval = 0.1
"""


def scene(blocks: str, walls: str = "", header: str = HEADER):
    return parse_scene(textwrap.dedent(header) + textwrap.dedent(walls)
                       + textwrap.dedent(blocks), source="gen.toml", name="gen")


def random_block(count, radius=0.004, lo=(0.0, 0.0, 0.0), hi=(0.1, 0.1, 0.1), seed=3,
                 material="a", arrangement="random", extra=""):
    return f"""
[[particles]]
material = "{material}"
radius = {radius!r}
count = {count}
arrangement = "{arrangement}"
region = {{ lo = {list(lo)}, hi = {list(hi)} }}
seed = {seed}
{extra}
"""


def explicit_block(positions, radius=0.004, material="a", extra=""):
    return f"""
[[particles]]
material = "{material}"
radius = {radius!r}
positions = {[list(p) for p in positions]}
{extra}
"""


def min_gap(pos, rad):
    """Smallest (distance - ri - rj) over all pairs, brute force."""
    d = np.sqrt(((pos[:, None, :] - pos[None, :, :]) ** 2).sum(-1))
    gap = d - (rad[:, None] + rad[None, :])
    np.fill_diagonal(gap, np.inf)
    return gap.min()


def test_arrays_shapes_dtypes_and_order():
    s = scene(explicit_block([(0.05, 0.05, 0.15), (0.02, 0.02, 0.15)], material="b",
                             extra="velocities = [[1.0, 2.0, 3.0], [0.0, 0.0, 0.0]]\n"
                                   "angular_velocities = [[0.0, 0.0, 9.0], [1.0, 0.0, 0.0]]")
              + random_block(40, extra="velocity = [0.0, 0.0, -2.0]"))
    p = build_particles(s)
    assert set(p) == {"position", "velocity", "angular_velocity", "radius", "material", "gid"}
    n = 42
    for key in ("position", "velocity", "angular_velocity"):
        assert p[key].shape == (n, 3) and p[key].dtype == np.float64
    assert p["radius"].shape == (n,) and p["radius"].dtype == np.float64
    assert p["material"].dtype == np.int32 and p["gid"].dtype == np.int64
    np.testing.assert_array_equal(p["gid"], np.arange(n))
    np.testing.assert_array_equal(p["material"], [1, 1] + [0] * 40)   # b is materials[1]
    np.testing.assert_array_equal(p["position"][:2], [[0.05, 0.05, 0.15], [0.02, 0.02, 0.15]])
    np.testing.assert_array_equal(p["velocity"][:2], [[1, 2, 3], [0, 0, 0]])
    np.testing.assert_array_equal(p["angular_velocity"][:2], [[0, 0, 9], [1, 0, 0]])
    np.testing.assert_array_equal(p["velocity"][2:], np.tile([0.0, 0.0, -2.0], (40, 1)))
    np.testing.assert_array_equal(p["angular_velocity"][2:], 0.0)
    np.testing.assert_array_equal(p["radius"], 0.004)


def test_random_is_deterministic_and_seed_dependent():
    a = build_particles(scene(random_block(300, seed=11)))
    b = build_particles(scene(random_block(300, seed=11)))
    c = build_particles(scene(random_block(300, seed=12)))
    for key in a:
        assert a[key].tobytes() == b[key].tobytes()
    assert not np.array_equal(a["position"], c["position"])


def test_random_first_candidates_follow_the_seeded_stream():
    # the first sphere is the generator's first candidate: lo + r + u * (extent - 2 r)
    s = scene(random_block(5, radius=0.004, seed=5))
    u = np.random.default_rng(5).random((1, 3))[0]
    expected = 0.004 + u * ((0.1 - 0.004) - (0.0 + 0.004))
    np.testing.assert_array_equal(build_particles(s)["position"][0], expected)


def test_random_no_overlaps_inside_region_dense():
    # a cube sized for a packing fraction of 0.25 (random addition near its limit in a small box)
    r = 0.004
    side = (300 * 4.0 / 3.0 * np.pi * r ** 3 / 0.25) ** (1.0 / 3.0)
    lo = (0.01, 0.02, 0.03)
    hi = tuple(x + side for x in lo)
    p = build_particles(scene(random_block(300, radius=r, lo=lo, hi=hi)))
    pos = p["position"]
    assert len(pos) == 300
    assert min_gap(pos, p["radius"]) >= 0.0
    assert np.all(pos - r >= np.array(lo)) and np.all(pos + r <= np.array(hi))


def test_later_blocks_avoid_earlier_particles_of_other_radii():
    blocks = (random_block(200, radius=0.006, seed=1, material="b")
              + random_block(400, radius=0.003, seed=2)
              + explicit_block([(0.05, 0.05, 0.15)], radius=0.01))
    p = build_particles(scene(blocks))
    assert len(p["position"]) == 601
    assert min_gap(p["position"], p["radius"]) >= 0.0
    np.testing.assert_array_equal(p["radius"][:200], 0.006)
    np.testing.assert_array_equal(p["radius"][200:600], 0.003)


def test_sandpile_placement_is_fast_and_overlap_free():
    # the sandpile's box with 4000 spheres placed at random (the embedded scene pours them
    # from an inlet instead): packing fraction 0.215
    import dataclasses
    from pdem.scene import ParticleBlock
    block = ParticleBlock(material="alumina", radius=0.003, count=4000, arrangement="random",
                          region_lo=(0.0, 0.0, 0.10), region_hi=(0.2, 0.03, 0.45), seed=1)
    s = dataclasses.replace(load_scene("sandpile"), particles=(block,), inlets=())
    build_particles(s)                       # compile / load the numba cache
    t0 = time.perf_counter()
    p = build_particles(s)
    elapsed = time.perf_counter() - t0
    assert elapsed < 1.0
    pos, rad = p["position"], p["radius"]
    assert pos.shape == (4000, 3)
    block = s.particles[0]
    assert np.all(pos - rad[:, None] >= np.array(block.region_lo))
    assert np.all(pos + rad[:, None] <= np.array(block.region_hi))
    # all pairs, in chunks
    for i in range(0, len(pos), 500):
        d2 = ((pos[i:i + 500, None, :] - pos[None, :, :]) ** 2).sum(-1)
        idx = np.arange(i, min(i + 500, len(pos)))
        d2[idx - i, idx] = np.inf
        assert d2.min() >= (2 * 0.003) ** 2


def test_lattice_positions_count_and_spacing():
    r = 0.004
    a = LATTICE_SPACING * 2 * r
    lo = (0.01, 0.0, 0.02)
    hi = (0.01 + 3.5 * a, 2.2 * a, 0.02 + 10 * a)
    s = scene(random_block(13, radius=r, lo=lo, hi=hi, arrangement="lattice"))
    assert lattice_shape(s.particles[0]) == (3, 2, 10)
    pos = build_particles(s)["position"]
    assert len(pos) == 13
    k = np.arange(13)
    idx = np.stack([k % 3, (k // 3) % 2, k // 6], axis=1)
    np.testing.assert_allclose(pos, np.array(lo) + (idx + 0.5) * a, rtol=0, atol=1e-15)
    assert np.isclose(pos[1, 0] - pos[0, 0], a) and np.isclose(pos[3, 1] - pos[0, 1], a)
    assert np.all(pos + r <= np.array(hi)) and min_gap(pos, np.full(13, r)) > 0


def test_lattice_too_many_says_how_many_fit():
    r = 0.004
    a = LATTICE_SPACING * 2 * r
    s = scene(random_block(7, radius=r, hi=(2.5 * a, 1.5 * a, 3.2 * a), arrangement="lattice"))
    with pytest.raises(SceneError) as info:
        build_particles(s)
    msg = str(info.value)
    assert msg.startswith("gen.toml: particles[0].count = 7")
    assert "holds only 6 spheres (2 x 1 x 3)" in msg and "larger region" in msg


def test_random_too_dense_is_refused_at_once():
    # block 1: 200 * 4/3 pi (4 mm)^3 / (3 cm)^3 = 1.986
    s = scene(random_block(40, radius=0.004)
              + random_block(200, radius=0.004, hi=(0.03, 0.03, 0.03)))
    with pytest.raises(SceneError) as info:
        build_particles(s)
    msg = str(info.value)
    assert "gen.toml: particles[1]" in msg
    assert "packing fraction of 1.986" in msg
    assert "larger region" in msg and "fewer particles" in msg and '"lattice"' in msg


def test_random_gives_up_after_bounded_tries(monkeypatch):
    # a full lattice leaves no room for a random block in the same region
    monkeypatch.setattr(gen, "MAX_TRIES", 500)
    r = 0.004
    a = LATTICE_SPACING * 2 * r
    hi = (4 * a, 4 * a, 4 * a)
    s = scene(random_block(64, radius=r, hi=hi, arrangement="lattice")
              + random_block(10, radius=r, hi=hi, seed=1))
    with pytest.raises(SceneError) as info:
        build_particles(s)
    msg = str(info.value)
    assert "gen.toml: particles[1]: cannot place 10 random spheres" in msg
    assert "sphere 0 of the block found no free place in 500 tries" in msg
    assert "packing fraction" in msg and '"lattice"' in msg


def test_explicit_overlap_names_both_particles():
    s = scene(random_block(4, radius=0.004, lo=(0, 0, 0), hi=(0.1, 0.1, 0.05))
              + explicit_block([(0.05, 0.05, 0.15), (0.05, 0.05, 0.157)]))
    with pytest.raises(SceneError) as info:
        build_particles(s)
    msg = str(info.value)
    assert msg.startswith("gen.toml: particles[1]: particles 4 (particles[1]")
    assert "and 5 (particles[1]" in msg and "overlap by 0.001 m" in msg


def test_explicit_overlapping_generated_particle():
    r = 0.004
    a = LATTICE_SPACING * 2 * r
    # lattice sphere 0 at 0.5 a (radius 4 mm); explicit sphere (2 mm) 5 mm away: overlap 1 mm
    s = scene(random_block(1, radius=r, arrangement="lattice")
              + explicit_block([(0.5 * a + 0.005, 0.5 * a, 0.5 * a)], radius=0.002))
    with pytest.raises(SceneError) as info:
        build_particles(s)
    msg = str(info.value)
    assert msg.startswith("gen.toml: particles[1]: particles 0 (particles[0]")
    assert "and 1 (particles[1]" in msg and "overlap by 0.001 m" in msg


def test_particle_in_plane_wall():
    walls = """
[[walls]]
kind = "plane"
point = [0.0, 0.0, 0.0]
normal = [0.0, 0.0, 1.0]
material = "b"
[[walls]]
kind = "plane"
point = [0.0, 0.0, 0.1]
normal = [0.0, 0.0, 1.0]
material = "b"
name = "shelf"
"""
    s = scene(explicit_block([(0.05, 0.05, 0.15), (0.05, 0.05, 0.103)]), walls=walls)
    with pytest.raises(SceneError) as info:
        build_particles(s)
    msg = str(info.value)
    assert "gen.toml: particles[0]: particle 1" in msg and "walls[1] ('shelf')" in msg
    assert "0.003 m < radius" in msg
    # below the plane (negative signed distance): behind a one-sided plane, said so
    s = scene(explicit_block([(0.05, 0.05, 0.05)]), walls=walls)
    with pytest.raises(SceneError, match=r"particle 0 .*lies behind walls\[1\] \('shelf'\), a "
                                         r"one-sided plane through \[0, 0, 0.1\].*-0\.05 m"):
        build_particles(s)
    # touching exactly is allowed (binary-exact numbers: 0.1 + 2^-7, radius 2^-7)
    s = scene(explicit_block([(0.05, 0.05, 0.1 + 2.0 ** -7)], radius=2.0 ** -7), walls=walls)
    assert build_particles(s)["position"].shape == (1, 3)


def test_particle_in_rectangle_wall():
    walls = """
[[walls]]
kind = "rectangle"
corner = [0.05, 0.0, 0.0]
edge1 = [0.0, 0.1, 0.0]
edge2 = [0.0, 0.0, 0.05]
material = "b"
"""
    # 3 mm from the face, 5 mm above the top edge (distance to the edge = sqrt(3^2+5^2) mm)
    ok = scene(explicit_block([(0.053, 0.05, 0.055)], radius=0.0055), walls=walls)
    build_particles(ok)
    for centre, dist in (((0.053, 0.05, 0.02), "0.003 m"),        # in front of the face
                         ((0.052, 0.05, 0.053), "0.00360555 m")):  # near the top edge
        s = scene(explicit_block([centre], radius=0.004), walls=walls)
        with pytest.raises(SceneError) as info:
            build_particles(s)
        msg = str(info.value)
        assert "particle 0" in msg and "walls[0], a rectangle" in msg and dist in msg


def test_embedded_scenes_build():
    for name in ("two-spheres", "sphere-on-plane"):
        p = build_particles(load_scene(name))
        assert len(p["gid"]) >= 1
    two = build_particles(load_scene("two-spheres"))
    np.testing.assert_array_equal(two["velocity"][:, 0], [1.0, -1.0])


def test_pure_python_matches_jit(tmp_path):
    """NUMBA_DISABLE_JIT=1 places the same spheres bit for bit."""
    code = textwrap.dedent("""
        import sys, numpy as np
        from pdem.scene import load_scene
        from pdem.engine.generate import build_particles
        s = load_scene("sandpile")
        np.save(sys.argv[1], build_particles(s)["position"])
    """)
    out = tmp_path / "nojit.npy"
    root = Path(__file__).resolve().parents[1]
    env = dict(os.environ, NUMBA_DISABLE_JIT="1",
               PYTHONPATH=str(root) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    subprocess.run([sys.executable, "-c", code, str(out)], check=True, env=env, cwd=root,
                   timeout=120)
    jit = build_particles(load_scene("sandpile"))["position"]
    assert np.load(out).tobytes() == jit.tobytes()
