"""pdem.analysis.statistics (t quantiles, intervals, Welch, verdict, detectable difference) and
the settled-pile numbers of pdem.analysis.settled, against hand-computed values."""
import math

import numpy as np
import pytest

from pdem.analysis import settled, statistics as st
from pdem.scene import parse_scene


@pytest.mark.parametrize("df, t", [(1, 12.706), (2, 4.303), (4, 2.776), (9, 2.262), (29, 2.045),
                                   (math.inf, 1.960)])
def test_t_quantile_matches_the_tables(df, t):
    assert st.t_quantile(0.975, df) == pytest.approx(t, abs=5e-4)
    assert st.t_quantile(0.025, df) == pytest.approx(-t, abs=5e-4)


def test_t_quantile_inverts_the_distribution_function():
    # df = 1 is the Cauchy distribution: F(t) = 1/2 + atan(t) / pi
    for p in (0.6, 0.8, 0.9, 0.99):
        assert st.t_quantile(p, 1) == pytest.approx(math.tan(math.pi * (p - 0.5)), rel=1e-9)
    # df = 2: F(t) = 1/2 + t / (2 sqrt(2 + t^2)), so t = (2p - 1) sqrt(2 / (1 - (2p - 1)^2))
    for p in (0.7, 0.95):
        a = 2 * p - 1
        assert st.t_quantile(p, 2) == pytest.approx(a * math.sqrt(2 / (1 - a * a)), rel=1e-9)
    assert st.t_quantile(0.8, 7.5) == pytest.approx(-st.t_quantile(0.2, 7.5))
    assert st.t_cdf(st.t_quantile(0.9, 3.3), 3.3) == pytest.approx(0.9, abs=1e-12)


def test_incomplete_beta_closed_forms():
    for x in (0.0, 0.1, 0.5, 0.9, 1.0):
        assert st.betainc(1, 1, x) == pytest.approx(x, abs=1e-14)
        assert st.betainc(3, 1, x) == pytest.approx(x ** 3, abs=1e-14)
    assert st.betainc(4.5, 4.5, 0.5) == pytest.approx(0.5, abs=1e-14)
    # I_x(2, 3) = 6 x^2 - 8 x^3 + 3 x^4
    assert st.betainc(2, 3, 0.4) == pytest.approx(6 * 0.16 - 8 * 0.064 + 3 * 0.0256, abs=1e-14)
    with pytest.raises(ValueError):
        st.betainc(0, 1, 0.5)


def test_mean_ci_by_hand():
    ci = st.mean_ci([1.0, 2.0, 3.0, 4.0])
    sd = math.sqrt(5.0 / 3.0)                      # squares 2.25 + 0.25 + 0.25 + 2.25 over 3
    assert (ci.n, ci.mean, ci.sd) == (4, 2.5, pytest.approx(sd))
    assert ci.half == pytest.approx(3.182446 * sd / 2.0, rel=1e-6)   # t_{0.975,3} = 3.182446
    one = st.mean_ci([7.0, math.nan])              # a seed without a value is left out
    assert one.n == 1 and one.mean == 7.0 and math.isnan(one.half)
    assert st.mean_ci([]).n == 0 and math.isnan(st.mean_ci([]).mean)
    assert st.mean_ci([3.0, 3.0, 3.0]).half == 0.0


def test_welch_by_hand():
    d = st.welch([1.0, 2.0, 3.0], [2.0, 4.0, 6.0])
    # variances 1 and 4, n = 3: SE^2 = 1/3 + 4/3; df = (5/3)^2 / ((1/3)^2/2 + (4/3)^2/2) = 50/17
    assert d.diff == -2.0
    assert d.se == pytest.approx(math.sqrt(5.0 / 3.0))
    assert d.df == pytest.approx(50.0 / 17.0)
    assert d.half == pytest.approx(st.t_quantile(0.975, 50.0 / 17.0) * math.sqrt(5.0 / 3.0))
    # equal sizes and variances: df = 2 (n - 1), the pooled t-interval
    e = st.welch([1.0, 2.0, 3.0], [4.0, 5.0, 6.0])
    assert e.df == pytest.approx(4.0) and e.half == pytest.approx(2.776445 * math.sqrt(2 / 3), rel=1e-6)
    assert math.isnan(st.welch([1.0], [1.0, 2.0]).half)
    z = st.welch([1.0, 1.0], [2.0, 2.0])
    assert z.half == 0.0 and z.diff == -1.0


def test_verdict_at_its_edges():
    assert st.verdict(1.0, 1.0) == "indistinguishable at 95 %"     # 0 on the closed interval
    assert st.verdict(-1.0, 1.0) == "indistinguishable at 95 %"
    assert st.verdict(0.0, 0.0) == "indistinguishable at 95 %"
    assert st.verdict(math.nextafter(1.0, 2.0), 1.0) == "differs by +1.00 +- 1.00 deg"
    assert st.verdict(-2.5, 0.75) == "differs by -2.50 +- 0.75 deg"
    assert st.verdict(0.1, 0.0) == "differs by +0.10 +- 0.00 deg"
    assert st.verdict(0.3, math.nan) == ("no verdict: +0.30 deg apart, scatter not measured "
                                         "(needs 2 seeds or more)")
    assert st.verdict(math.nan, 1.0) == "not measured"


def test_detectable_difference():
    # normal limit: (1.959964 + 0.841621) SE
    assert st.detectable_difference(1.0, math.inf) == pytest.approx(2.801585, abs=1e-5)
    # 3 seeds against 3 seeds of sd 1: SE = sqrt(2/3), df = 4: (2.776445 + 0.940965) SE
    se = math.sqrt(2.0 / 3.0)
    assert st.detectable_difference(se, 4) == pytest.approx((2.776445 + 0.940965) * se, rel=1e-5)
    assert math.isnan(st.detectable_difference(math.nan, 4))


# ------------------------------------------------------------------------------------------
# settled-pile numbers
# ------------------------------------------------------------------------------------------

BOX = """
[simulation]
duration = 1.0
[domain]
lo = [-0.01, -0.01, -0.01]
hi = [0.13, 0.04, 0.1]
[materials.a]
density = 1000.0
youngs_modulus = 1e7
shear_modulus = 4e6
poisson_ratio = 0.25
[[interactions]]
materials = ["a", "a"]
restitution = 0.5
friction = 0.5
[[walls]]
kind = "plane"
point = [0.0, 0.0, 0.0]
normal = [0.0, 0.0, 1.0]
material = "a"
[[walls]]
kind = "plane"
point = [0.0, 0.0, 0.0]
normal = [1.0, 0.0, 0.0]
material = "a"
[[walls]]
kind = "plane"
point = [0.12, 0.0, 0.0]
normal = [-1.0, 0.0, 0.0]
material = "a"
[[walls]]
kind = "plane"
point = [0.0, 0.0, 0.0]
normal = [0.0, 1.0, 0.0]
material = "a"
[[walls]]
kind = "plane"
point = [0.0, 0.03, 0.0]
normal = [0.0, -1.0, 0.0]
material = "a"
[[particles]]
material = "a"
radius = 0.005
positions = [[0.05, 0.015, 0.05]]
[output]
interval = 1.0
"""


def lattice(nx, ny, nz, d):
    idx = np.stack(np.meshgrid(np.arange(nx), np.arange(ny), np.arange(nz), indexing="ij"),
                   axis=-1).reshape(-1, 3)
    return (idx + 0.5) * d


def test_packing_fraction_of_a_simple_cubic_lattice_is_pi_over_6():
    """12 x 3 x 4 spheres of d = 1 cm fill the box (0.12 x 0.03 m) to 4 cm: solid
    144 (pi/6) d^3 over 0.12 x 0.03 x 0.04 m^3 = pi / 6."""
    scene = parse_scene(BOX)
    d = 0.01
    pos = lattice(12, 3, 4, d)
    phi = settled.packing_fraction(pos, np.full(len(pos), d / 2), scene, (0.0, 0.12))
    assert phi == pytest.approx(math.pi / 6, rel=1e-12)
    # a step: the right half only 2 layers high (108 spheres). Columns of 2 d; each surface
    # point is the first of the column's highest spheres, at x = 0.005, 0.025, 0.045 (h = 4 d)
    # and 0.065, 0.085, 0.105 (h = 2 d): h = 4 d up to x = 0.045, linear to 2 d at 0.065, 2 d
    # to the wall: area = 0.045 * 0.04 + 0.02 * 0.03 + 0.055 * 0.02 = 0.0035 m^2
    keep = (pos[:, 0] < 0.06) | (pos[:, 2] < 0.02)
    assert keep.sum() == 108
    phi = settled.packing_fraction(pos[keep], np.full(keep.sum(), d / 2), scene, (0.0, 0.12))
    assert phi == pytest.approx(108 * math.pi / 6 * d ** 3 / (0.03 * 0.0035), rel=1e-12)
    assert math.isnan(settled.packing_fraction(pos, np.full(len(pos), d / 2), scene, (0.2, 0.3)))


def test_time_to_rest():
    t = np.arange(8) * 0.1
    ke = np.array([0.0, 5e-6, 2e-6, 5e-7, 3e-6, 8e-7, 4e-7, 1e-7])
    assert settled.time_to_rest(t, ke, 1e-6) == pytest.approx(0.5)    # after the last rebound
    assert settled.time_to_rest(t, ke, 1e-5) == 0.0                   # below all along
    assert math.isnan(settled.time_to_rest(t, ke, 1e-7))              # 1e-7 is not below 1e-7
    assert math.isnan(settled.time_to_rest([], [], 1e-6))


def test_pile_angles_picks_the_main_compartment():
    piles = {"compartments": {
        "left": {"name": "left of the baffle", "mean_angle_deg": 30.0, "left_angle_deg": 29.0,
                 "right_angle_deg": 31.0, "n_particles": 900},
        "right": {"name": "right of the baffle", "mean_angle_deg": 20.0, "left_angle_deg": None,
                  "right_angle_deg": 20.0, "n_particles": 100}}}
    a = settled.pile_angles(piles)
    assert a["main"] == "left" and a["angle_of_repose"] == 30.0 and a["note"] == ""
    assert math.isnan(a["compartments"]["right"]["left_angle"])
    piles["compartments"]["left"] = {"name": "left of the baffle", "error": "too few points"}
    a = settled.pile_angles(piles)
    assert a["main"] == "right" and a["angle_of_repose"] == 20.0
    assert math.isnan(settled.pile_angles({"error": "no frames"})["angle_of_repose"])
