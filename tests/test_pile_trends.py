"""Physical trends of short poured piles (issue 5): Zhou et al. 2001, Phys. Rev. E 64:021301.

Zhou, Xu, Yu & Zulli (2001) show by DEM and experiment that the angle of repose of monosized
spheres poured into a quasi-2-D container rises with the sliding friction coefficient and with
the rolling friction coefficient, and falls as the container gets thicker (the side walls hold
the pile up). A pile without any friction cannot hold a slope and spreads into a flat bed.

Each configuration below is poured once (module-level cache) and every test compares cached
results. All configurations share the inlet seed, so a difference between two of them comes
from the changed parameter, not from a different pour.

Set-up (soft spheres so that the automatic time step is large, dt = 4.3e-5 s): spheres of
radius 2.5 mm (d = 5 mm), E = 1e7 Pa, nu = 0.3, rho = 2500 kg/m^3, restitution 0.4, poured in
0.25 s from a 4 d wide inlet 7-13 d above the floor at the middle of a glass box 40 d long and
``thickness`` diameters thick; simulated for 1.2 s (the pile is at rest by then, checked below).
The walls have their own material (glass-like, equally soft) and the same friction and rolling
friction as the grains. The number of spheres is 100 per diameter of thickness (400 in the
4 d box used by every configuration). Rolling resistance: EPSD model (Ai et al. 2011),
``rolling_friction`` dimensionless.

The angle is measured with ``pdem.analysis.pile.angle_of_repose`` with a column width of one diameter:
these piles are only 6-8 diameters high, and the default two-diameter columns leave a flank
with two or three points (one flank then goes missing or wrong).

Not covered: the container-thickness trend (narrower box -> steeper pile). With 3 d / 300
spheres vs 8 d / 800 spheres (mu_s = 0.5, mu_r = 0.1) the measured angles were 29.1 vs 29.1
(seed 3), 30.7 vs 23.2 (seed 5) and 28.4 vs 24.0 degrees (seed 7): the right sign on average but
not robust for a single pour of this size, so it is not asserted here.

Run ``python tests/test_pile_trends.py [seed]`` to print the measured numbers.
"""
import sys
import time
from functools import lru_cache

import numpy as np
import pytest

from pdem.analysis.pile import angle_of_repose
from pdem.scene import parse_scene
from pdem.engine.simulation import Simulation

from scene_blocks import box_walls

R = 0.0025
D = 2 * R
LENGTH = 40 * D
SEED = 3
DURATION = 1.2

# name -> (sliding friction, rolling friction, box thickness [diameters])
CONFIGS = {
    "base": (0.5, 0.1, 4),
    "low_sliding": (0.1, 0.1, 4),
    "no_rolling": (0.5, 0.0, 4),
    "frictionless": (0.0, 0.0, 4),
}


def scene_text(mu, mu_r, thickness_d, seed=SEED, duration=DURATION):
    L = LENGTH
    T = thickness_d * D
    n = 100 * thickness_d
    return f"""
[simulation]
dt = "auto"
dt_fraction = 0.2
duration = {duration}
max_impact_speed = 1.5
[stability]
max_overlap_ratio = 0.2     # soft spheres: a 1.2 m/s impact overlaps about 8 % of the radius
[domain]
lo = [-0.01, -0.01, -0.01]
hi = [{L + 0.01}, {T + 0.01}, 0.2]
[contact]
normal = "hertz"
damping = "restitution"
tangential = "mindlin"
rolling = "epsd"
[materials.grain]
density = 2500.0
youngs_modulus = 1e7
poisson_ratio = 0.3
[materials.glass]
density = 2500.0
youngs_modulus = 1e7
poisson_ratio = 0.25
[[interactions]]
materials = ["grain", "grain"]
restitution = 0.4
friction = {mu}
rolling_friction = {mu_r}
[[interactions]]
materials = ["grain", "glass"]
restitution = 0.4
friction = {mu}
rolling_friction = {mu_r}
{box_walls(L, T, "glass")}[[inlets]]
material = "grain"
radius = {R}
count = {n}
rate = {n / 0.25}
region = {{ lo = [{L / 2 - 2 * D}, 0.0, 0.035], hi = [{L / 2 + 2 * D}, {T}, 0.065] }}
velocity = [0.0, 0.0, -0.2]
seed = {seed}
[output]
interval = 1.0
"""


@lru_cache(maxsize=None)
def pour(name, seed=SEED):
    """Simulate configuration ``name`` once; return a dict of what the tests need."""
    mu, mu_r, thickness_d = CONFIGS[name]
    t0 = time.perf_counter()
    scene = parse_scene(scene_text(mu, mu_r, thickness_d, seed=seed))
    sim = Simulation(scene)
    for _ in range(int(round(scene.simulation.duration / sim.dt))):
        sim.advance()
    n = sim.n_owned
    pos = sim.local["position"][:n].copy()
    rad = sim.local["radius"][:n].copy()
    speed = np.linalg.norm(sim.local["velocity"][:n], axis=1)
    try:
        m = angle_of_repose(pos, rad, 0, 2, bounds=(0.0, LENGTH), column_width=D)
        angle, left, right = m.mean_angle_deg, m.left_angle_deg, m.right_angle_deg
    except ValueError:
        angle = left = right = None
    return {"n": n, "n_requested": 100 * thickness_d, "angle": angle, "left": left,
            "right": right, "height": float((pos[:, 2] + rad).max()),
            "median_speed": float(np.median(speed)), "seconds": time.perf_counter() - t0}


def angle(name):
    a = pour(name)["angle"]
    assert a is not None, f"{name}: no pile to measure ({pour(name)})"
    return a


# Margin. Measured mean angles (seed 3 / seed 5): base 27.3 / 26.7, low_sliding 12.1 / 12.9,
# no_rolling 15.6 / 15.8, frictionless 7.3 / 7.6 degrees. A configuration moves by at most
# 1.6 degrees between seeds (its two flanks differ by up to 2.3), while the asserted gaps are
# 11-15 degrees; 5 degrees is well above the noise and well below the measured gaps.
MARGIN_DEG = 5.0


@pytest.mark.parametrize("name", list(CONFIGS))
def test_pour_is_complete_and_settled(name):
    """Every sphere was inserted and none left the box, and the pile is at rest (median speed
    below 1 mm/s), so that the angles below are angles of repose (Zhou et al. 2001 measure
    the settled pile)."""
    r = pour(name)
    assert r["n"] == r["n_requested"]
    assert r["median_speed"] < 1e-3, r


def test_angle_rises_with_sliding_friction():
    """Zhou et al. 2001 (Phys. Rev. E 64:021301): the angle of repose rises with the sliding
    friction coefficient; here mu_s = 0.1 vs 0.5 at mu_r = 0.1, 4 d thick box."""
    assert angle("base") > angle("low_sliding") + MARGIN_DEG


def test_angle_rises_with_rolling_friction():
    """Zhou et al. 2001 (Phys. Rev. E 64:021301): the angle of repose rises with the rolling
    friction coefficient; here mu_r = 0 vs 0.1 at mu_s = 0.5, 4 d thick box."""
    assert angle("base") > angle("no_rolling") + MARGIN_DEG


def test_frictionless_pile_spreads_flat():
    """Zhou et al. 2001 (Phys. Rev. E 64:021301): without friction there is no angle of repose;
    the frictionless pour spreads into a bed that is much lower and flatter than the frictional
    pile of the same spheres in the same box."""
    flat, pile = pour("frictionless"), pour("base")
    # 400 spheres spread over the 40 d x 4 d floor at packing 0.6 are 2.2 d deep on average;
    # measured top 3.6-3.7 d (frictional pile 7.3-7.8 d, seeds 3 and 5)
    assert flat["height"] < 0.6 * pile["height"], (flat, pile)
    assert flat["height"] < 4.5 * D, flat
    if flat["angle"] is not None:   # a flat bed's "flanks" are layering noise
        assert flat["angle"] < 10.0, flat     # measured 7.3-7.6 degrees
        assert flat["angle"] < pile["angle"] - 15.0, (flat, pile)


if __name__ == "__main__":
    seed = int(sys.argv[1]) if len(sys.argv) > 1 else SEED
    total = 0.0
    for name, (mu, mu_r, th) in CONFIGS.items():
        r = pour(name, seed)
        total += r["seconds"]
        a = lambda v: "  -  " if v is None else f"{v:5.1f}"
        print(f"seed {seed} {name:13s} mu={mu} mu_r={mu_r} thick={th}d n={r['n']}: angle "
              f"{a(r['angle'])} (left {a(r['left'])}, right {a(r['right'])}), height "
              f"{r['height'] / D:.1f} d, median speed {r['median_speed']:.2g} m/s, "
              f"{r['seconds']:.1f} s", flush=True)
    print(f"total {total:.1f} s")
