"""Normal contact physics against closed-form results.

* Elastic Hertz impacts (Johnson 1985, Contact Mechanics, sec. 11.1): for approach speed v,
  effective mass M*, radius R* and modulus E*,
      delta_max = (15 M* v^2 / (16 E* sqrt(R*)))^(2/5),
      F_max     = 4/3 E* sqrt(R*) delta_max^(3/2),
      t_c       = 2 I delta_max / v,   I = int_0^1 dx / sqrt(1 - x^(5/2))
                = (2/5) Gamma(2/5) Gamma(1/2) / Gamma(9/10) = 1.4716   (t_c = 2.9432 delta_max / v).
* The clipped linear dashpot (Schwager & Poeschel 2007, Phys. Rev. E 75:051304): restitution in
  closed form; with the Antypov & Elliott (2011, EPL 94:50004) mapping it also gives the clipped
  Hertz law with damping ratio sqrt(5)/2 times the linear one.
* Free fall under velocity Verlet is exact (quadratic trajectory).
* Static Hertz equilibrium of a sphere on a plane: delta = (m g / (4/3 E* sqrt(R)))^(2/3).
* Verlet pair list against an independent O(N^2) search.

Every expected value below is computed in this file from the closed forms, never taken from
pdem. Run with ``-s`` to see the tables printed by some tests.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from pdem.core.damping import (damping_ratio, damping_ratio_for_restitution,
                                  linear_damping_ratio, restitution_of_damping)
from pdem.core.neighbor import brute_force_pairs, build_pair_list
from pdem.scene import parse_scene
from pdem.engine.simulation import Simulation

# ------------------------------------------------------------------------------------------
# materials and closed forms
# ------------------------------------------------------------------------------------------

MATERIALS = {
    # Di Renzo & Di Maio 2004 (paper's Table 1)
    "alumina": {"density": 4000.0, "E": 380e9, "nu": 0.23},
    "glass": {"density": 2500.0, "E": 70e9, "nu": 0.25},
    # a common structural steel
    "steel": {"density": 7800.0, "E": 210e9, "nu": 0.30},
}

HERTZ_I = 0.4 * math.gamma(0.4) * math.sqrt(math.pi) / math.gamma(0.9)   # 1.4716...


def sphere_mass(mat, R):
    return 4.0 / 3.0 * math.pi * R ** 3 * MATERIALS[mat]["density"]


def e_star(a, b):
    ma, mb = MATERIALS[a], MATERIALS[b]
    return 1.0 / ((1 - ma["nu"] ** 2) / ma["E"] + (1 - mb["nu"] ** 2) / mb["E"])


def hertz_impact(M, R, E, v):
    """(delta_max, F_max, t_c) of an elastic Hertz impact at approach speed v (Johnson 1985)."""
    d = (15.0 * M * v * v / (16.0 * E * math.sqrt(R))) ** 0.4
    F = 4.0 / 3.0 * E * math.sqrt(R) * d ** 1.5
    return d, F, 2.0 * HERTZ_I * d / v


def sp_restitution(zeta):
    """Schwager & Poeschel (2007): restitution of the linear spring-dashpot whose force is
    clipped at zero, damping ratio zeta = beta / omega0 (all three regimes)."""
    if zeta == 0.0:
        return 1.0
    if zeta < 1.0:
        w = math.sqrt(1.0 - zeta * zeta)
        if zeta < 1.0 / math.sqrt(2.0):
            theta = math.pi - math.atan(2.0 * zeta * w / (w * w - zeta * zeta))
        elif zeta == 1.0 / math.sqrt(2.0):
            theta = 0.5 * math.pi
        else:
            theta = math.atan(2.0 * zeta * w / (zeta * zeta - w * w))
        return math.exp(-zeta / w * theta)
    if zeta == 1.0:
        return math.exp(-2.0)
    W = math.sqrt(zeta * zeta - 1.0)
    return math.exp(-zeta / W * math.log((zeta + W) / (zeta - W)))


def sp_inverse(e):
    """zeta of the clipped linear dashpot with restitution e (bisection on the closed form)."""
    lo, hi = 0.0, 50.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if sp_restitution(mid) > e:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def unclipped_linear_restitution(zeta):
    return math.exp(-math.pi * zeta / math.sqrt(1.0 - zeta * zeta))


# ------------------------------------------------------------------------------------------
# scene text
# ------------------------------------------------------------------------------------------

def _vec(v):
    return "[" + ", ".join(repr(float(x)) for x in v) + "]"


def scene_text(particles, interactions, walls=(), *, normal="hertz", damping="none",
               tangential="none", gravity=(0.0, 0.0, 0.0), extra_contact="", v_max=1.0,
               half_width=0.1, extra=""):
    """TOML for a small scene. particles: list of (material, radius, position, velocity);
    interactions: list of (mat_a, mat_b, restitution, friction); walls: list of
    (material, point, normal) planes."""
    used = sorted({p[0] for p in particles} | {w[0] for w in walls})
    lines = ["[simulation]", "duration = 1.0", f"gravity = {_vec(gravity)}",
             f"max_impact_speed = {v_max!r}", "", "[domain]",
             f"lo = {_vec([-half_width] * 3)}", f"hi = {_vec([half_width] * 3)}", "",
             "[contact]", f'normal = "{normal}"', f'damping = "{damping}"',
             f'tangential = "{tangential}"', extra_contact, ""]
    for name in used:
        m = MATERIALS[name]
        lines += [f"[materials.{name}]", f"density = {m['density']!r}",
                  f"youngs_modulus = {m['E']!r}", f"poisson_ratio = {m['nu']!r}", ""]
    for a, b, e, mu in interactions:
        lines += ["[[interactions]]", f'materials = ["{a}", "{b}"]', f"restitution = {e!r}",
                  f"friction = {mu!r}", ""]
    for mat, point, nrm in walls:
        lines += ["[[walls]]", 'kind = "plane"', f"point = {_vec(point)}",
                  f"normal = {_vec(nrm)}", f'material = "{mat}"', ""]
    for mat, R, pos, vel in particles:
        lines += ["[[particles]]", f'material = "{mat}"', f"radius = {R!r}",
                  f"positions = [{_vec(pos)}]", f"velocities = [{_vec(vel)}]", ""]
    lines += ["[output]", "interval = 1.0", extra]
    return "\n".join(lines)


def make_sim(text, dt):
    # the impacts are measured here, mis-resolved ones included: no start-up refusal
    return Simulation(parse_scene(text, source="test.toml", name="t"), dt=dt, check_impacts=False)


def row_of(sim, gid):
    return int(np.nonzero(sim.local["gid"][:sim.n_owned] == gid)[0][0])


# ------------------------------------------------------------------------------------------
# binary impacts: pair (two spheres closing along x) and wall (sphere falling onto z = 0)
# ------------------------------------------------------------------------------------------

class Impact:
    """Set up and run one normal impact; records overlap, force and times every step."""

    def __init__(self, geometry, mat_a, R_a, v, *, mat_b=None, R_b=None, e=1.0,
                 damping="none", normal="hertz", extra_contact="", steps_per_contact=400,
                 t_contact=None):
        self.geometry = geometry
        self.v = v
        self.R_a = R_a
        m_a = sphere_mass(mat_a, R_a)
        if geometry == "pair":
            mat_b = mat_b or mat_a
            R_b = R_b or R_a
            m_b = sphere_mass(mat_b, R_b)
            self.M = m_a * m_b / (m_a + m_b)
            self.Rs = R_a * R_b / (R_a + R_b)
            self.E = e_star(mat_a, mat_b)
            self.R_b = R_b
            self.masses = (m_a, m_b)
            # centre-of-mass frame: closing speed v, surfaces exactly touching at t = 0
            va, vb = v * m_b / (m_a + m_b), -v * m_a / (m_a + m_b)
            parts = [(mat_a, R_a, (-R_a, 0.0, 0.0), (va, 0.0, 0.0)),
                     (mat_b, R_b, (R_b, 0.0, 0.0), (vb, 0.0, 0.0))]
            walls = ()
        else:
            mat_b = mat_b or "glass"
            self.M, self.Rs, self.E = m_a, R_a, e_star(mat_a, mat_b)
            self.masses = (m_a,)
            parts = [(mat_a, R_a, (0.0, 0.0, R_a), (0.0, 0.0, -v))]
            walls = [(mat_b, (0.0, 0.0, 0.0), (0.0, 0.0, 1.0))]
        inter = [(mat_a, mat_b, e, 0.1)]
        if t_contact is None:
            t_contact = hertz_impact(self.M, self.Rs, self.E, v)[2]
        self.dt = t_contact / steps_per_contact
        text = scene_text(parts, inter, walls, normal=normal, damping=damping,
                          extra_contact=extra_contact, v_max=max(v, 0.01))
        self.sim = make_sim(text, self.dt)

    def overlap_and_closing_speed(self):
        sim = self.sim
        pos, vel = sim.local["position"], sim.local["velocity"]
        if self.geometry == "pair":
            a, b = row_of(sim, 0), row_of(sim, 1)
            d = pos[b] - pos[a]
            dist = float(np.linalg.norm(d))
            closing = -float(np.dot(vel[b] - vel[a], d / dist))
            return self.R_a + self.R_b - dist, closing
        return self.R_a - float(pos[0, 2]), -float(vel[0, 2])

    def kinetic_energy(self):
        vel = self.sim.local["velocity"][:self.sim.n_owned]
        mass = self.sim.local["mass"][:self.sim.n_owned]
        return 0.5 * float(np.sum(mass * np.sum(vel * vel, axis=1)))

    def run(self, max_steps=200000):
        """Advance until the bodies separate and move apart; returns the restitution (closing
        speed after / before, sign reversed) and records max overlap, max force, duration."""
        sim = self.sim
        self.ke0 = self.kinetic_energy()
        times, overlaps = [0.0], [self.overlap_and_closing_speed()[0]]
        fmax = 0.0
        for _ in range(max_steps):
            sim.advance()
            ov, closing = self.overlap_and_closing_speed()
            times.append(sim.time)
            overlaps.append(ov)
            fmax = max(fmax, float(np.linalg.norm(sim.owned_only["force"][row_of(sim, 0)])))
            if ov < 0.0 and closing < 0.0:
                break
        else:
            raise AssertionError("no separation")
        t, o = np.array(times), np.array(overlaps)
        # contact duration: zero crossings of the overlap, linearly interpolated
        inside = np.nonzero(o > 0.0)[0]
        k0, k1 = inside[0], inside[-1]
        if k0 == 0:
            t_start = 0.0
        else:
            t_start = t[k0 - 1] + (t[k0] - t[k0 - 1]) * (-o[k0 - 1]) / (o[k0] - o[k0 - 1])
        t_end = t[k1] + (t[k1 + 1] - t[k1]) * o[k1] / (o[k1] - o[k1 + 1])
        self.duration = t_end - t_start
        self.max_overlap = float(o.max())
        self.max_force = fmax
        self.ke1 = self.kinetic_energy()
        self.steps = len(t) - 1
        return -self.overlap_and_closing_speed()[1] / self.v


ELASTIC_CASES = [
    ("pair", "alumina", 0.003, None, None),
    ("pair", "steel", 0.002, None, None),
    ("pair", "alumina", 0.003, "glass", 0.0015),     # unequal sizes and materials
    ("wall", "alumina", 0.003, "glass", None),
    ("wall", "steel", 0.002, "steel", None),
]


@pytest.mark.parametrize("v", [0.1, 1.0, 3.0])
@pytest.mark.parametrize("geometry,mat_a,R_a,mat_b,R_b", ELASTIC_CASES)
def test_elastic_hertz_impact_matches_johnson(geometry, mat_a, R_a, mat_b, R_b, v):
    imp = Impact(geometry, mat_a, R_a, v, mat_b=mat_b, R_b=R_b, steps_per_contact=400)
    e = imp.run()
    d, F, tc = hertz_impact(imp.M, imp.Rs, imp.E, v)
    assert imp.max_overlap == pytest.approx(d, rel=1e-2)
    assert imp.max_force == pytest.approx(F, rel=1e-2)
    assert imp.duration == pytest.approx(tc, rel=1e-2)
    # the textbook 2.868 (M*^2/(R* E*^2 v))^(1/5) form is the same number
    t_h = 2.9432 * (15.0 / 16.0) ** 0.4 * (imp.M ** 2 / (imp.Rs * imp.E ** 2 * v)) ** 0.2
    assert imp.duration == pytest.approx(t_h, rel=1e-2)
    # elastic: kinetic energy and rebound speed are restored
    assert abs(imp.ke1 / imp.ke0 - 1.0) < 1e-4
    assert e == pytest.approx(1.0, abs=1e-4)
    # momentum is conserved in the pair impact
    if geometry == "pair":
        sim = imp.sim
        p = sum(sim.local["mass"][i] * sim.local["velocity"][i] for i in range(sim.n_owned))
        assert np.all(np.abs(p) < 1e-10 * imp.masses[0] * v)


def test_pdem_hertz_time_limit_is_the_measured_duration():
    """The time-step report's Hertz limit equals the duration of the elastic impact at
    max_impact_speed (measured here) within 1 %."""
    imp = Impact("pair", "alumina", 0.003, 2.0, steps_per_contact=400)
    imp.run()
    assert imp.sim.timestep.hertz == pytest.approx(imp.duration, rel=1e-2)


# ------------------------------------------------------------------------------------------
# restitution damping: the measured restitution equals the requested one
# ------------------------------------------------------------------------------------------

RESTITUTIONS = [0.05, 0.1, 0.3, 0.5, 0.7, 0.9, 0.98, 1.0]
# linear_stiffness / collision_duration variants; speeds low enough for small overlaps
NORMAL_VARIANTS = {
    "hertz": ("hertz", ""),
    "linear-k": ("linear", "linear_stiffness = 1e6"),
    "linear-tc": ("linear", "collision_duration = 2e-5"),
}


def _elastic_time(variant, geometry):
    """Elastic contact duration of the variant (for choosing dt), or None for Hertz."""
    m = sphere_mass("alumina", 0.003)
    M = m / 2 if geometry == "pair" else m
    if variant == "linear-k":
        return math.pi * math.sqrt(M / 1e6)
    if variant == "linear-tc":
        return 2e-5
    return None


@pytest.mark.parametrize("e", RESTITUTIONS)
@pytest.mark.parametrize("geometry", ["pair", "wall"])
@pytest.mark.parametrize("variant", list(NORMAL_VARIANTS))
def test_restitution_damping_is_exact(variant, geometry, e):
    normal, extra = NORMAL_VARIANTS[variant]
    measured = []
    for v in (0.3, 2.0):
        imp = Impact(geometry, "alumina", 0.003, v, e=e, damping="restitution", normal=normal,
                     extra_contact=extra, steps_per_contact=1000,
                     t_contact=_elastic_time(variant, geometry))
        measured.append(imp.run())
    for m in measured:
        assert m == pytest.approx(e, rel=5e-3)
    # independent of impact speed (both normal laws are scale invariant)
    assert measured[0] == pytest.approx(measured[1], rel=1e-3)


# How fine a step the 0.5 % needs. The restitution error falls as 1 / (steps per contact) (the
# damping force sees the half-step velocity of velocity Verlet, a first-order error), is the same
# between two particles and against a wall at equal steps per contact (the collision is
# dimensionless), and depends on where the contact starts within a step. Measured worst case
# over four start phases (0, 1/4, 1/2, 3/4 of a step), in %, at steps per elastic contact N:
#
#     N       e = 0.05  0.1    0.3    0.5    0.7    0.9    0.98
#     10      126       34     10.5   4.2    1.4    0.96   0.29
#     20      26        16     4.8    2.0    0.75   0.29   0.09
#     50      9.5       5.8    1.8    0.70   0.26   0.08   0.02
#     100     4.6       2.8    0.85   0.33   0.11   0.03   0.01
#     200     2.2       1.3    0.41   0.16   0.05   0.01   0.00
#     400     1.1       0.64   0.20   0.07   0.02   0.00   0.00
#
# so 0.5 % holds for every e >= 0.05 from about 900 steps, for e >= 0.3 from 200, for e >= 0.7
# from 50 and for e >= 0.9 from 20 (the tiers tested below).
RESOLUTION_TIERS = [(1000, [0.05, 0.1]), (200, [0.3, 0.5]), (50, [0.7]), (20, [0.9, 0.98])]


def _phased_restitution(geometry, e, steps, phase, *, mat="alumina", mat_b=None, v=1.0,
                        t_contact=None):
    """Restitution of a binary impact whose contact starts ``phase`` of a step late."""
    imp = Impact(geometry, mat, 0.003, v, e=e, damping="restitution", mat_b=mat_b,
                 steps_per_contact=steps, t_contact=t_contact)
    pos = imp.sim.local["position"]
    if geometry == "pair":
        pos[row_of(imp.sim, 1), 0] += phase * v * imp.dt
    else:
        pos[0, 2] += phase * v * imp.dt
    return imp.run(), imp


@pytest.mark.parametrize("steps,es", RESOLUTION_TIERS)
@pytest.mark.parametrize("geometry", ["pair", "wall"])
def test_restitution_within_half_percent_from_the_stated_resolution(geometry, steps, es):
    for e in es:
        for phase in (0.0, 0.25, 0.5, 0.75):
            got, _ = _phased_restitution(geometry, e, steps, phase)
            assert got == pytest.approx(e, rel=5e-3), (e, phase, got)


# At the sandpile's own step (pdem/scene/embedded/sandpile.toml: dt = 5e-6 s, E / 10): 4.5 steps per
# elastic contact for a 3 m/s particle-particle impact, 8.1 against the glass wall (the wall's
# M* = m and its softer glass lengthen the contact). Worst relative error over the four start
# phases at 3 m/s, measured (%), and the bound asserted:
#     e           0.1      0.3     0.5     0.7    0.9    0.98
#     pair      +1195     27      14      8.1    1.6    1.0
#     wall        43      13      4.6     2.7    1.2    0.29
SANDPILE_DT_BOUNDS = {  # e: (pair, wall) bound on |e_measured / e - 1|
    0.1: (13.0, 0.45), 0.3: (0.28, 0.14), 0.5: (0.15, 0.05), 0.7: (0.09, 0.03),
    0.9: (0.02, 0.013), 0.98: (0.012, 0.0035)}


@pytest.mark.parametrize("e", sorted(SANDPILE_DT_BOUNDS))
@pytest.mark.parametrize("geometry", ["pair", "wall"])
def test_restitution_at_the_sandpile_time_step(geometry, e):
    """Binary alumina impacts (on glass for the wall) with the sandpile scene's materials,
    stiffness reduction and dt, at its max_impact_speed: the accuracy the README states for
    the default step (steps per contact from Johnson's elastic duration)."""
    from pdem.core.materials import scaled_materials
    from pdem.scene import load_scene
    sand = load_scene("sandpile")
    dt = sand.simulation.dt
    v = sand.simulation.max_impact_speed
    mats = {m.name: m for m in scaled_materials(sand)}
    for name, key in (("alumina", "alumina_sand"), ("glass", "glass_sand")):
        m = mats[name]
        MATERIALS[key] = {"density": m.density, "E": m.youngs_modulus, "nu": m.poisson_ratio}
    errors = []
    for phase in (0.0, 0.25, 0.5, 0.75):
        got, imp = _phased_restitution(geometry, e, 1, phase, mat="alumina_sand",
                                       mat_b="glass_sand" if geometry == "wall" else None,
                                       v=v, t_contact=dt)
        errors.append(got / e - 1.0)
    assert imp.dt == dt
    steps = hertz_impact(imp.M, imp.Rs, imp.E, v)[2] / dt
    assert steps == pytest.approx(4.46 if geometry == "pair" else 8.14, rel=1e-2)
    bound = SANDPILE_DT_BOUNDS[e][0 if geometry == "pair" else 1]
    worst = max(abs(x) for x in errors)
    assert worst <= bound, errors
    # and the 0.5 % of the fine step does not hold here, except against the wall at e = 0.98
    assert worst > 5e-3 or (geometry == "wall" and e == 0.98)


# ------------------------------------------------------------------------------------------
# the clipped dashpot in closed form (Schwager & Poeschel 2007)
# ------------------------------------------------------------------------------------------

ZETAS = [0.01, 0.05, 0.1, 0.3, 0.5, 0.7, 0.72, 0.9, 0.99, 1.2, 2.0, 3.0]


@pytest.mark.parametrize("zeta", ZETAS)
def test_linear_clipped_restitution_matches_schwager_poeschel(zeta):
    e = restitution_of_damping(zeta, "linear")
    assert e == pytest.approx(sp_restitution(zeta), rel=3e-4)
    if zeta < 1.0:
        # clipping ends the contact early: the unclipped oscillator loses more
        assert unclipped_linear_restitution(zeta) < e


@pytest.mark.parametrize("zeta", [0.5, 2.0])
def test_linear_clipped_restitution_documented_accuracy(zeta):
    assert restitution_of_damping(zeta, "linear") == pytest.approx(sp_restitution(zeta), rel=1e-6)


@pytest.mark.parametrize("zeta", ZETAS)
def test_hertz_clipped_restitution_via_antypov_elliott_mapping(zeta):
    """Hertz with c = 2 zeta sqrt(Kn M*) is alpha = 2 zeta in Antypov & Elliott's form, which
    maps onto the linear oscillator of damping ratio alpha / sqrt(5)."""
    e = restitution_of_damping(zeta, "hertz")
    assert e == pytest.approx(sp_restitution(2.0 * zeta / math.sqrt(5.0)), rel=2e-5)


@pytest.mark.parametrize("e", [0.05, 0.1, 0.3, 0.5, 0.7, 0.9, 0.98])
def test_exact_damping_ratios_invert_the_closed_form(e):
    z_lin = sp_inverse(e)
    assert damping_ratio_for_restitution(e, "linear") == pytest.approx(z_lin, rel=3e-4)
    assert damping_ratio_for_restitution(e, "hertz") == pytest.approx(
        math.sqrt(5.0) / 2.0 * z_lin, rel=1e-4)
    assert damping_ratio("restitution", "hertz", e) == damping_ratio_for_restitution(e, "hertz")
    # the paper's (unclipped linear) zeta is smaller than the exact clipped one
    assert linear_damping_ratio(e) < z_lin


@pytest.mark.parametrize("e", [0.05, 0.3, 0.7, 0.98])
def test_linear_damping_ratio_is_tsuji_formula(e):
    le = math.log(e)
    z = linear_damping_ratio(e)
    assert z == pytest.approx(-le / math.sqrt(math.pi ** 2 + le * le), rel=1e-14)
    # and it gives e for the unclipped oscillator
    assert unclipped_linear_restitution(z) == pytest.approx(e, rel=1e-12)


# ------------------------------------------------------------------------------------------
# "paper" damping: too little damping for Hertz (Antypov & Elliott factor 2/sqrt(5))
# ------------------------------------------------------------------------------------------

PAPER_ES = [0.1, 0.3, 0.5, 0.7, 0.9, 0.98]


def test_paper_damping_measured_restitution():
    """DEM two-sphere impacts with damping = "paper" (zeta = -ln e / sqrt(pi^2 + ln^2 e)).

    The measured restitution equals the closed form of the clipped law: for linear springs
    e_SP(zeta), for Hertz e_SP(2 zeta / sqrt(5)) (Antypov & Elliott 2011: the paper's coefficient
    2 zeta sqrt(Kn M*) is 2/sqrt(5) of the exact unclipped sqrt(5) zeta sqrt(Kn M*)), within
    0.5 %. For Hertz it is well above the requested value, most at low e. Measured at 1000
    steps per elastic contact (run with -s for the table):

        e requested   hertz measured   (closed form)   linear measured   (closed form)
        0.10          ~0.283           0.2828          ~0.253            0.2527
        0.30          ~0.431           0.4312          ~0.397            0.3971
        0.50          ~0.582           0.5823          ~0.550            0.5503
        0.70          ~0.742           0.7422          ~0.718            0.7182
        0.90          ~0.912           0.9117          ~0.902            0.9020
        0.98          ~0.982           0.9822          ~0.980            0.9801
    """
    rows = []
    for e in PAPER_ES:
        z = linear_damping_ratio(e)
        hz = Impact("pair", "alumina", 0.003, 1.0, e=e, damping="paper", normal="hertz",
                    steps_per_contact=1000).run()
        ln = Impact("pair", "alumina", 0.003, 1.0, e=e, damping="paper", normal="linear",
                    extra_contact="linear_stiffness = 1e6", steps_per_contact=1000,
                    t_contact=_elastic_time("linear-k", "pair")).run()
        e_h, e_l = sp_restitution(2.0 * z / math.sqrt(5.0)), sp_restitution(z)
        rows.append((e, hz, e_h, ln, e_l))
        assert hz == pytest.approx(e_h, rel=5e-3)
        assert ln == pytest.approx(e_l, rel=5e-3)
        assert hz == pytest.approx(restitution_of_damping(z, "hertz"), rel=5e-3)
        assert ln == pytest.approx(restitution_of_damping(z, "linear"), rel=5e-3)
        if e < 1.0:
            assert hz > e * 1.001
            assert hz > ln          # Hertz under-damped beyond the clipping effect
    print("\n  e_req   hertz_meas  hertz_SP(2z/sqrt5)  linear_meas  linear_SP(z)")
    for r in rows:
        print("  %5.2f   %9.4f   %9.4f           %9.4f    %9.4f" % r)
    # the excess is largest at low e
    excess = [r[1] / r[0] for r in rows]
    assert all(a > b for a, b in zip(excess, excess[1:]))


def test_paper_coefficient_is_two_over_sqrt5_of_the_exact_unclipped_one():
    """With the exact unclipped Hertz coefficient alpha = sqrt(5) zeta (LIGGGHTS/EDEM form),
    the paper's law would have needed the damping ratio sqrt(5)/2 zeta; a DEM impact with
    that ratio (given through damping = "paper" with a correspondingly smaller e') has the
    clipped restitution of the *linear* oscillator of ratio zeta, e_SP(zeta)."""
    e = 0.5
    z = linear_damping_ratio(e)
    z_needed = math.sqrt(5.0) / 2.0 * z
    # e' whose paper-zeta is z_needed: -ln e' / sqrt(pi^2 + ln^2 e') = z_needed
    e_prime = math.exp(-math.pi * z_needed / math.sqrt(1.0 - z_needed ** 2))
    assert linear_damping_ratio(e_prime) == pytest.approx(z_needed, rel=1e-12)
    hz = Impact("pair", "alumina", 0.003, 1.0, e=e_prime, damping="paper",
                steps_per_contact=1000).run()
    assert hz == pytest.approx(sp_restitution(z), rel=5e-3)


# ------------------------------------------------------------------------------------------
# free fall, static equilibrium
# ------------------------------------------------------------------------------------------

def _free_fall(skin):
    g = (0.3, -0.2, -9.81)
    x0, v0 = (0.01, -0.02, 0.3), (0.05, 0.1, 0.4)
    text = scene_text([("alumina", 0.003, x0, v0)], [], gravity=g, half_width=1.0,
                      extra=f"[neighbor]\nskin = {skin!r}\n")
    dt = 1e-4
    sim = make_sim(text, dt)
    for _ in range(1000):
        sim.advance()
    t = 1000 * dt
    assert sim.time == pytest.approx(t, rel=1e-15)
    m = sphere_mass("alumina", 0.003)
    assert np.allclose(sim.owned_only["force"][0], m * np.array(g), rtol=1e-14)
    exact = np.array(x0) + np.array(v0) * t + 0.5 * np.array(g) * t * t
    v_exact = np.array(v0) + np.array(g) * t
    return sim, exact, v_exact


def test_free_fall_is_exact_without_rebuilds():
    """Velocity Verlet integrates a constant force exactly (skin large: no list rebuild)."""
    sim, exact, v_exact = _free_fall(skin=1.0)
    assert sim.rebuilds == 0
    assert np.all(np.abs(sim.local["position"][0] - exact) <= 1e-12 * np.linalg.norm(exact))
    assert np.all(np.abs(sim.local["velocity"][0] - v_exact) <= 1e-12 * np.linalg.norm(v_exact))


def test_free_fall_is_exact_across_neighbour_rebuilds():
    """The default skin (0.3 R): the falling sphere triggers about 60 list rebuilds; the
    trajectory must still be x0 + v0 t + g t^2 / 2."""
    sim, exact, v_exact = _free_fall(skin=0.0009)
    assert sim.rebuilds > 10
    assert np.all(np.abs(sim.local["velocity"][0] - v_exact) <= 1e-12 * np.linalg.norm(v_exact))
    assert np.all(np.abs(sim.local["position"][0] - exact) <= 1e-12 * np.linalg.norm(exact))


@pytest.mark.parametrize("mat,wall", [("alumina", "glass"), ("steel", "steel")])
def test_sphere_on_plane_settles_to_hertz_equilibrium(mat, wall):
    R, g = 0.003, 9.81
    text = scene_text([(mat, R, (0.0, 0.0, R), (0.0, 0.0, 0.0))], [(mat, wall, 0.3, 0.1)],
                      [(wall, (0.0, 0.0, 0.0), (0.0, 0.0, 1.0))], damping="restitution",
                      gravity=(0.0, 0.0, -g))
    m = sphere_mass(mat, R)
    E = e_star(mat, wall)
    delta = (m * g / (4.0 / 3.0 * E * math.sqrt(R))) ** (2.0 / 3.0)
    # oscillation about the equilibrium: omega^2 = (3/2) m g / (delta m)
    period = 2 * math.pi / math.sqrt(1.5 * g / delta)
    sim = make_sim(text, period / 100)
    for _ in range(3000):
        sim.advance()
    overlap = R - sim.local["position"][0, 2]
    assert overlap == pytest.approx(delta, rel=1e-2)
    assert abs(sim.owned_only["force"][0, 2]) < 1e-2 * m * g
    assert sim.last_wall_contacts == 1


def test_sphere_on_plane_linear_spring_equilibrium():
    R, g, k = 0.003, 9.81, 1e5
    text = scene_text([("alumina", R, (0.0, 0.0, R), (0.0, 0.0, 0.0))],
                      [("alumina", "glass", 0.3, 0.1)],
                      [("glass", (0.0, 0.0, 0.0), (0.0, 0.0, 1.0))], damping="restitution",
                      normal="linear", extra_contact=f"linear_stiffness = {k!r}",
                      gravity=(0.0, 0.0, -g))
    m = sphere_mass("alumina", R)
    period = 2 * math.pi * math.sqrt(m / k)
    sim = make_sim(text, period / 100)
    for _ in range(3000):
        sim.advance()
    assert R - sim.local["position"][0, 2] == pytest.approx(m * g / k, rel=1e-2)


# ------------------------------------------------------------------------------------------
# neighbour search
# ------------------------------------------------------------------------------------------

def _reference_pairs(pos, radius, skin):
    d = np.linalg.norm(pos[:, None, :] - pos[None, :, :], axis=2)
    reach = radius[:, None] + radius[None, :] + skin
    i, j = np.nonzero(np.triu(d < reach, k=1))
    return set(zip(i.tolist(), j.tolist()))


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("skin_factor", [0.0, 0.1, 0.5, 2.0])
@pytest.mark.parametrize("distribution", ["uniform", "bimodal-10to1", "mono"])
def test_pair_list_equals_brute_force(seed, skin_factor, distribution):
    rng = np.random.default_rng(seed)
    n = 300
    r_max = 1e-3
    if distribution == "uniform":
        radius = rng.uniform(0.1 * r_max, r_max, n)
    elif distribution == "bimodal-10to1":
        radius = np.where(rng.random(n) < 0.3, r_max, 0.1 * r_max)
    else:
        radius = np.full(n, r_max)
    pos = rng.uniform(0.0, 0.012, (n, 3))
    skin = max(skin_factor * r_max, 1e-9)
    gid = rng.permutation(10 * n)[:n].astype(np.int64)      # arbitrary, unsorted ids
    lo, hi = build_pair_list(pos, radius, gid, n, skin)
    got = [(int(a), int(b)) for a, b in zip(lo, hi)]
    assert len(got) == len(set(got))                         # each pair once
    assert all(gid[a] < gid[b] for a, b in got)              # lo = lower id
    assert {tuple(sorted(p)) for p in got} == _reference_pairs(pos, radius, skin)
    assert len({frozenset(p) for p in got}) == len(got)
    assert brute_force_pairs(pos, radius, skin) == _reference_pairs(pos, radius, skin)


def test_pair_list_with_ghost_rows():
    """Pairs between two ghost rows are not listed; every other candidate pair is."""
    rng = np.random.default_rng(7)
    n, n_owned = 200, 120
    radius = rng.uniform(1e-4, 1e-3, n)
    pos = rng.uniform(0.0, 0.01, (n, 3))
    gid = rng.permutation(n).astype(np.int64)
    skin = 3e-4
    lo, hi = build_pair_list(pos, radius, gid, n_owned, skin)
    got = {tuple(sorted((int(a), int(b)))) for a, b in zip(lo, hi)}
    assert len(got) == len(lo)
    expected = {p for p in _reference_pairs(pos, radius, skin) if min(p) < n_owned}
    assert got == expected
    assert all(gid[a] < gid[b] for a, b in zip(lo, hi))


def test_pair_list_sparse_set_in_a_large_box():
    """Two tight clusters 1 m apart: the grid of 2 R + skin cells would have ~1e8 cells, so it is
    coarsened; the list must still be exactly the brute-force one (including ghost rows)."""
    rng = np.random.default_rng(11)
    n = 60
    radius = np.full(n, 1e-3)
    pos = rng.uniform(0.0, 0.006, (n, 3))
    pos[n // 2:] += 1.0
    gid = rng.permutation(n).astype(np.int64)
    for n_owned in (n, n // 3):
        lo, hi = build_pair_list(pos, radius, gid, n_owned, 2e-4)
        got = {tuple(sorted((int(a), int(b)))) for a, b in zip(lo, hi)}
        assert len(got) == len(lo) and len(got) > 30
        assert got == {p for p in _reference_pairs(pos, radius, 2e-4) if min(p) < n_owned}
