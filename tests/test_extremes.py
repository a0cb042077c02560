"""pdem at the extremes: time step, restitution, friction, stiffness, size ratio, particle count,
the start-up check of the time step that must refuse a step it cannot resolve, and the stability
monitor that must stop a run instead of letting it write garbage.

"Garbage" here means: a damped binary impact whose restitution is more than 20 % (relative) off
the requested one, or that leaves more kinetic energy than it started with (a passive contact
cannot create energy). For every setting pdem must either refuse the step when the simulation
is built (pdem.engine.startcheck.TimeStepError: every contact pair's impact measured at that step,
limits [stability] max_restitution_error = 10 % and max_energy_gain = 0.1 %; it names the pair
and a step that passes) or be accurate by that measure. With the check overridden
(``force=True`` / ``--force``) the stability monitor must still stop what blows up. Run with
``-s`` to see the dt tables.
"""
from __future__ import annotations

import csv
import dataclasses
import math
import subprocess
import sys

import numpy as np
import pytest

from pdem.engine import startcheck as ic
from pdem.engine import impacts
from pdem.core.damping import damping_ratio_for_restitution, restitution_of_damping
from pdem.engine.startcheck import TimeStepError
from pdem.scene import SceneError, embedded_scene_text, load_scene, parse_scene
from pdem.engine.driver import run_simulation
from pdem.engine.monitor import InstabilityError
from pdem.engine.simulation import Simulation
from pdem.model import rayleigh_time

from scene_blocks import interaction, material, plane

GARBAGE_RESTITUTION = 0.20      # relative restitution error that counts as garbage
CHECK_LIMIT = 0.10              # [stability] max_restitution_error, default
SANDPILE = load_scene("sandpile")
SETUP = impacts.benchmark_setup(SANDPILE)     # alumina, R = 3 mm, glass wall, e = 0.98, 3 m/s
ALUMINA_PP = "particle-particle alumina (R = 0.003 m) - alumina (R = 0.003 m)"
ALUMINA_PW = "particle-wall alumina (R = 0.003 m) on glass wall"


def pdem(*args, cwd, timeout=180):
    return subprocess.run([sys.executable, "-m", "pdem", *map(str, args)], cwd=cwd,
                          capture_output=True, text=True, timeout=timeout)


def read_csv(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def impact_text(setup, reduction, frac, kind="pp", phase=0.5, e=None, friction=None, angle=0.0,
                diagnostics_every=10, dt=None):
    t_r = rayleigh_time(SANDPILE, reduction) if setup is SETUP else setup["t_r"](reduction)
    dt = frac * t_r if dt is None else dt
    text = impacts.impact_scene_text(setup, reduction, dt, kind, phase=phase, restitution=e,
                                friction=friction, angle_deg=angle)
    return dt, text.replace("diagnostics_every = 1\n", f"diagnostics_every = {diagnostics_every}\n")


def start_up(setup, reduction, frac, kind="pp", e=None, dt=None):
    """The TimeStepError with which pdem refuses this impact's step, or None if it accepts it."""
    _, text = impact_text(setup, reduction, frac, kind, e=e, dt=dt)
    try:
        Simulation(parse_scene(text, source="extreme.toml"))
    except TimeStepError as exc:
        return exc
    return None


def collide(setup, reduction, frac, kind="pp", phase=0.5, e=None, friction=None, angle=0.0,
            diagnostics_every=10, budget=3.0, force=False, dt=None):
    """One impact through the production loop (run_simulation, its energy monitor every
    ``diagnostics_every`` steps). Returns dict(refused, stopped, reason, e, energy_ratio, beta,
    sim); ``force`` overrides the start-up check of the step."""
    dt, text = impact_text(setup, reduction, frac, kind, phase, e, friction, angle,
                           diagnostics_every, dt)
    out = {"refused": False, "stopped": False, "reason": "", "dt": dt}
    try:
        sim = Simulation(parse_scene(text, source="extreme.toml"), force=force)
    except TimeStepError as exc:
        out.update(refused=True, reason=str(exc))
        return out
    out["sim"] = sim
    v0 = sim.local["velocity"][:sim.n_owned].copy()
    w0 = sim.local["angular_velocity"][:sim.n_owned].copy()
    ke0 = impacts.kinetic_energy(sim)
    n = int(budget * sim.timestep.hertz / dt) + 12
    try:
        run_simulation(sim, n, None, log=lambda *a: None, write_frames=False)
    except InstabilityError as exc:
        out.update(stopped=True, reason=str(exc))
        return out
    assert sim.last_overlap_ratio == 0.0, "contact not finished: raise the step budget"
    order = np.argsort(sim.local["gid"][:sim.n_owned])
    v = sim.local["velocity"][:sim.n_owned][order]
    w = sim.local["angular_velocity"][:sim.n_owned][order]
    R = float(sim.local["radius"][0])
    if kind == "pp":
        out["e"] = -(v[0, 0] - v[1, 0]) / (v0[0, 0] - v0[1, 0])
    else:
        out["e"] = v[0, 2] / -v0[0, 2]
        u0, u1 = v0[0, 0] - R * w0[0, 1], v[0, 0] - R * w[0, 1]
        out["beta"] = -u1 / u0 if u0 else math.nan
        out["v"], out["w"] = v[0], w[0]
    out["energy_ratio"] = impacts.kinetic_energy(sim) / ke0
    return out


def verdict(res, e_req):
    """'refused', 'stopped', 'ok' or 'GARBAGE' (see the module docstring)."""
    if res["refused"]:
        return "refused"
    if res["stopped"]:
        return "stopped"
    err = abs(res["e"] - e_req) / e_req
    if err > GARBAGE_RESTITUTION or res["energy_ratio"] > 1.0:
        return "GARBAGE"
    return "ok"


# ------------------------------------------------------------------------------------------
# time step from 0.01 to 3 t_Rayleigh: two-sphere and sphere-wall impacts
# ------------------------------------------------------------------------------------------

DT_FRACTIONS = (0.01, 0.05, 0.2, 0.5, 1.0, 2.0, 3.0)
PHASES = (0.1, 0.5, 0.9)     # none of them is one of the start-up check's (ic.CHECK_PHASES)


@pytest.fixture(scope="module")
def dt_scan():
    """{(e, kind, frac): {"refusal": TimeStepError or None, "runs": [forced result per phase]}}
    at the paper's reduction 10, 3 m/s. The forced runs show what the step does when the
    start-up check is overridden (the stability monitor still on)."""
    table = {}
    for e in (0.98, 0.5):
        for kind in ("pp", "pw"):
            for frac in DT_FRACTIONS:
                table[(e, kind, frac)] = {
                    "refusal": start_up(SETUP, 10.0, frac, kind, e=e),
                    "runs": [collide(SETUP, 10.0, frac, kind, ph, e=e, force=True)
                             for ph in PHASES]}
    print("\nreduction 10, 3 m/s: restitution error per phase with the check overridden "
          "(stopped = InstabilityError, +E = energy created); start-up check")
    for (e, kind, frac), entry in table.items():
        cells = []
        for r in entry["runs"]:
            cells.append("stopped" if r["stopped"] else
                         f"{abs(r['e'] - e) / e:7.2%}{'+E' if r['energy_ratio'] > 1 else '  '}")
        ex = entry["refusal"]
        print(f"  e = {e:4} {kind} dt = {frac:5} t_R: " + "  ".join(cells) + "  "
              + ("accepted" if ex is None else f"REFUSED, suggests {ex.suggested_dt:.3g} s"))
    return table


def test_small_steps_are_accurate(dt_scan):
    """Up to 0.05 t_R the restitution is within 0.5 %, at 0.2 t_R (EDEM's advice) within 2 %
    (e = 0.5 head-on: 1.7 % at the worst phase), at every phase; nothing is stopped and the
    start-up check accepts every such step."""
    for (e, kind, frac), entry in dt_scan.items():
        if frac <= 0.2:
            assert entry["refusal"] is None, (e, kind, frac, str(entry["refusal"]))
            for r in entry["runs"]:
                assert not r["stopped"], r["reason"]
                limit = 0.005 if frac <= 0.05 else 0.02
                assert abs(r["e"] - e) / e < limit, (e, kind, frac, r["e"])
                assert r["energy_ratio"] < 1.0


def test_accuracy_degrades_with_dt(dt_scan):
    """The error grows with the step: at 1 t_R it is measurably larger than at 0.05 t_R."""
    def worst(e, kind, frac):
        return max(abs(r["e"] - e) / e for r in dt_scan[(e, kind, frac)]["runs"]
                   if not r["stopped"])
    for e in (0.98, 0.5):
        assert worst(e, "pp", 1.0) > 3 * worst(e, "pp", 0.05)


def test_detector_fires_at_3_rayleigh(dt_scan):
    """At 3 t_R the elastic-ish head-on impact (e = 0.98) is refused at start-up, and with the
    check overridden the stability monitor stops it at every phase."""
    assert dt_scan[(0.98, "pp", 3.0)]["refusal"] is not None
    for r in dt_scan[(0.98, "pp", 3.0)]["runs"]:
        assert r["stopped"]
        assert "energy" in r["reason"] or "overlap" in r["reason"] or "non-finite" in r["reason"]
        assert "t_Rayleigh" in r["reason"]          # the advice names the limits


def test_no_setting_returns_garbage_silently(dt_scan):
    """Every setting whose impact, with the check overridden, comes back as garbage at any of
    the test's phases (which the check does not sample) is refused at start-up; among them the
    wall impacts at 2 t_R or more that come back with e > 1 (energy created, e = 0.98)."""
    bad = [(e, kind, frac, PHASES[i], round(float(r["e"]), 4))
           for (e, kind, frac), entry in dt_scan.items() if entry["refusal"] is None
           for i, r in enumerate(entry["runs"]) if verdict(r, e) == "GARBAGE"]
    assert not bad, bad
    created = [(kind, frac) for (e, kind, frac), entry in dt_scan.items() if e == 0.98
               for r in entry["runs"] if not r["stopped"] and r["energy_ratio"] > 1.0]
    assert ("pw", 2.0) in created                  # the case the check must see
    for kind, frac in created:
        ex = dt_scan[(0.98, kind, frac)]["refusal"]
        assert ex is not None, (kind, frac)
        assert "of its kinetic energy created" in str(ex)


def test_accepted_steps_are_accurate(dt_scan):
    """Where the check accepts a step, the impact is within the check's 10 % at every phase of
    the test and creates no energy; nothing accepted is stopped."""
    for (e, kind, frac), entry in dt_scan.items():
        if entry["refusal"] is None:
            for r in entry["runs"]:
                assert not r["stopped"], (e, kind, frac, r["reason"])
                assert abs(r["e"] - e) / e <= CHECK_LIMIT, (e, kind, frac, r["e"])
                assert r["energy_ratio"] <= 1.0, (e, kind, frac, r["energy_ratio"])


@pytest.mark.parametrize("e,kind,frac,label,needle", [
    # e = 0.5 head-on at 2 t_R: 60-70 % off (e = 0.8) with no alarm before the check existed
    (0.5, "pp", 2.0, ALUMINA_PP, "error"),
    # e = 0.1 head-on at 0.5 t_R: zeta = 1.39, the explicit dashpot over-damps by a third
    (0.1, "pp", 0.5, ALUMINA_PP, "error"),
    # e = 0.98 on the glass wall at 2 t_R: e > 1 at some phases, energy created
    (0.98, "pw", 2.0, ALUMINA_PW, "of its kinetic energy created"),
])
def test_mis_resolved_step_is_refused_with_a_step_that_works(e, kind, frac, label, needle):
    """Refused at start-up, naming the pair, its error and the largest step that passes; that
    step passes the check and gives the restitution within the check's limit, with no energy
    created, at phases the check does not sample."""
    ex = start_up(SETUP, 10.0, frac, kind, e=e)
    assert ex is not None
    dt = frac * rayleigh_time(SANDPILE, 10.0)
    msg = str(ex)
    assert f"dt = {dt:.3g} s mis-resolves a 3 m/s impact" in msg
    assert label + ": e = " in msg and needle in msg
    assert [r["pair"] for r in ex.rows] == [label]
    assert not ex.rows[0]["passed"]
    good = ex.suggested_dt
    assert good is not None and good < dt
    assert f"largest step within tolerance {good:.3g} s" in msg       # the only failing pair
    assert f"Use dt <= {good:.3g} s" in msg and "--force" in msg
    assert float(f"{good:.3g}") == good                   # the printed step is the one checked
    assert start_up(SETUP, 10.0, None, kind, e=e, dt=good) is None
    for ph in PHASES:
        r = collide(SETUP, 10.0, None, kind, ph, e=e, dt=good)
        assert not r["refused"] and not r["stopped"], r["reason"]
        assert abs(r["e"] - e) / e <= CHECK_LIMIT, (ph, r["e"])
        assert r["energy_ratio"] <= 1.0, (ph, r["energy_ratio"])


MIXED_SCENE = ("""
[simulation]
dt = {dt!r}
duration = 1.0
max_impact_speed = 3.0
[domain]
lo = [-0.01, -0.01, -0.01]
hi = [0.11, 0.04, 0.2]
[contact]
stiffness_reduction = 10
"""
               + material("alumina") + material("alumina2", "alumina")
               + material("glass") + material("rubber", "glass")
               + "".join(interaction(a, b, e, 0.3) for a, b, e in (
                   ("alumina", "alumina", 0.98), ("alumina", "alumina2", 0.98),
                   ("alumina2", "alumina2", 0.1), ("alumina", "glass", 0.98),
                   ("alumina2", "glass", 0.98), ("alumina", "rubber", 0.1),
                   ("alumina2", "rubber", 0.98)))
               + plane((0, 0, 0), (0, 0, 1), "glass") + plane((0, 0, 0), (1, 0, 0), "rubber")
               + """[[particles]]
material = "alumina"
radius = 0.003
count = 4
arrangement = "lattice"
region = {{ lo = [0.0, 0.0, 0.0], hi = [0.1, 0.03, 0.01] }}
[[inlets]]
material = "alumina2"
radius = 0.003
count = 10
rate = 100.0
region = {{ lo = [0.0, 0.0, 0.1], hi = [0.1, 0.03, 0.15] }}
[output]
interval = 1.0
""")


def test_every_contact_pair_is_checked():
    """Only the first block's pairs used to be checked. Here the failing pairs are an inlet's
    material with itself and the first block's material on the second wall material (e = 0.1
    at 0.5 t_R, over-damped by a third); the five other pairs (e = 0.98) pass. Each is named,
    with the largest step that passes; force=True builds the simulation and keeps the rows."""
    dt = 0.5 * rayleigh_time(SANDPILE, 10.0)
    scene = parse_scene(MIXED_SCENE.format(dt=dt), source="mixed.toml")
    with pytest.raises(TimeStepError) as err:
        Simulation(scene)
    failing = {"particle-particle alumina2 (R = 0.003 m) - alumina2 (R = 0.003 m)",
               "particle-wall alumina (R = 0.003 m) on rubber wall"}
    assert {r["pair"] for r in err.value.rows} == failing
    msg = str(err.value)
    assert "2 of 7 contact pair(s)" in msg
    for label in failing:
        assert label + ": e = " in msg
    assert msg.count("largest step within tolerance") == 2
    assert isinstance(err.value, SceneError)              # the CLI's exit 2
    sim = Simulation(scene, force=True)
    assert len(sim.impact_rows) == 7
    assert {r["pair"] for r in sim.impact_rows if not r["passed"]} == failing
    good = err.value.suggested_dt
    assert all(r["passed"] for r in Simulation(scene, dt=good).impact_rows)


def test_impact_check_is_cached(monkeypatch):
    """Each distinct pair is measured once per process: a second simulation of the same scene
    at the same step runs no micro-impact."""
    calls = []
    real = impacts.run_impact
    monkeypatch.setattr(ic, "_CACHE", {})
    monkeypatch.setattr(impacts, "run_impact", lambda *a, **k: calls.append(1) or real(*a, **k))
    Simulation(load_scene("sandpile"))
    assert len(calls) == 2 * len(ic.CHECK_PHASES)           # alumina-alumina, alumina-glass
    Simulation(load_scene("sandpile"))
    assert len(calls) == 2 * len(ic.CHECK_PHASES)


# ------------------------------------------------------------------------------------------
# time step on a dense bed
# ------------------------------------------------------------------------------------------

BED_ACCEPTED = (0.05, 0.2, 0.5)      # 0.05 t_R is the reference
BED_REFUSED = (1.0, 2.0, 3.0)


@pytest.fixture(scope="module")
def bed_scan(tmp_path_factory):
    """tests/scenes/dense_box.toml (424 soft spheres thrown into a box), first 0.01 s; a step
    refused at start-up is recorded as its TimeStepError."""
    import pathlib
    scene = load_scene(str(pathlib.Path(__file__).parent / "scenes" / "dense_box.toml"))
    t_r = Simulation(scene).timestep.rayleigh
    T = 0.01
    out = {}
    for frac in BED_ACCEPTED + BED_REFUSED:
        dt = frac * t_r
        try:
            sim = Simulation(scene, dt=dt)
        except TimeStepError as exc:
            out[frac] = {"refused": exc, "dt": dt}
            continue
        s = run_simulation(sim, int(round(T / dt)), None, log=lambda *a: None,
                           write_frames=False)
        f = sim.gather_frame()
        out[frac] = {"refused": None, "com": f["position"].mean(axis=0),
                     "ke": s.last_diagnostics["total_kinetic_energy"],
                     "overlap": s.last_diagnostics["max_overlap_ratio"]}
    print("\ndense bed (dense_box.toml, 0.01 s):")
    for frac, r in out.items():
        print(f"  dt = {frac} t_R: " + (f"refused: {str(r['refused'])[:120]}" if r["refused"]
              else f"COM {np.round(r['com'], 6)}, KE {r['ke']:.6g} J, overlap {r['overlap']:.3g}"))
    return out


def test_dense_bed_accurate_or_refused(bed_scan):
    """Up to 0.5 t_R the bed runs and its centre of mass agrees with the 0.05 t_R run within
    20 um (0.008 radius; measured 7 um at 0.5 t_R) and its kinetic energy within 0.05 %
    (measured 0.009 %). From 1 t_R the start-up check refuses the step (at 1 t_R the
    soft-soft impact at 2 m/s comes back 11 % off) and names a step that it accepts."""
    ref = bed_scan[0.05]
    assert ref["refused"] is None
    for frac in BED_ACCEPTED[1:]:
        r = bed_scan[frac]
        assert r["refused"] is None, (frac, str(r["refused"]))
        assert np.max(np.abs(r["com"] - ref["com"])) < 2e-5, frac
        assert abs(r["ke"] - ref["ke"]) < 5e-4 * ref["ke"], frac
        assert r["overlap"] < 0.02
    for frac in BED_REFUSED:
        ex = bed_scan[frac]["refused"]
        assert ex is not None, frac
        assert "particle-particle soft (R = 0.0025 m) - soft (R = 0.0025 m): e = " in str(ex)
        assert ex.suggested_dt is not None and ex.suggested_dt < bed_scan[frac]["dt"]


# ------------------------------------------------------------------------------------------
# restitution from 0.01 to 1
# ------------------------------------------------------------------------------------------

@pytest.mark.parametrize("e", [0.01, 0.1, 0.5, 0.9, 1.0])
def test_restitution_range(e):
    """Head-on at 0.01 t_R (reduction 10): the measured e within 2 % (0.001 absolute at 0.01)."""
    r = collide(SETUP, 10.0, 0.01, "pp", 0.5, e=e, diagnostics_every=50,
                budget=3.0 if e > 0.05 else 12.0)    # over-damped contacts creep apart
    assert not r["stopped"], r["reason"]
    assert abs(r["e"] - e) <= max(0.02 * e, 1e-3), r["e"]
    assert r["energy_ratio"] <= 1.0 + 1e-6


def test_restitution_below_the_inversion_floor_is_a_clear_error():
    """e = 0 passes the parser's [0, 1] range, but the clipped damping law cannot be inverted
    below MIN_RESTITUTION (over-damped contacts creep apart): a SceneError names the pair."""
    text = embedded_scene_text("two-spheres").replace("restitution = 0.98", "restitution = 0.0")
    with pytest.raises(SceneError, match=r"restitution = 0.0: restitution 0.0 is below 0.001"):
        Simulation(parse_scene(text, source="s.toml"))
    z = damping_ratio_for_restitution(0.001, "hertz")
    assert restitution_of_damping(z, "hertz") == pytest.approx(0.001, rel=1e-3)


def test_unreachable_restitution_is_a_clear_error():
    try:
        z = damping_ratio_for_restitution(1e-4, "hertz")
    except ValueError:
        return                                              # a clear error: fine
    assert abs(restitution_of_damping(z, "hertz") - 1e-4) < 5e-6   # or exact


def test_restitution_outside_range_is_a_scene_error():
    text = embedded_scene_text("two-spheres").replace("restitution = 0.98", "restitution = 1.5")
    with pytest.raises(SceneError, match=r"restitution = 1.5: must be in \[0, 1\]"):
        parse_scene(text, source="s.toml")


# ------------------------------------------------------------------------------------------
# friction 0 and 10
# ------------------------------------------------------------------------------------------

def test_frictionless_oblique_impact():
    r = collide(SETUP, 10.0, 0.05, "pw", 0.5, friction=0.0, angle=45.0)
    assert not r["stopped"]
    v_t = 3.0 * math.sin(math.radians(45.0))
    assert r["v"][0] == pytest.approx(v_t, rel=1e-9)       # no tangential impulse
    assert np.allclose(r["w"], 0.0, atol=1e-9)
    assert r["e"] == pytest.approx(0.98, rel=0.01)


@pytest.mark.parametrize("angle", [20.0, 60.0])
def test_high_friction_oblique_impact(angle):
    """mu = 10: no gross sliding; the contact point's tangential restitution is in [-1, 1],
    no energy is created and the normal rebound keeps its restitution."""
    r = collide(SETUP, 10.0, 0.05, "pw", 0.5, friction=10.0, angle=angle)
    assert not r["stopped"]
    assert -1.0 <= r["beta"] <= 1.0
    assert r["energy_ratio"] < 1.0
    assert r["e"] == pytest.approx(0.98, rel=0.02)
    assert r["w"][1] > 0          # friction spins the sphere forward


# ------------------------------------------------------------------------------------------
# Young's modulus from 1e5 to 1e12 Pa
# ------------------------------------------------------------------------------------------

def _setup_with_modulus(E, speed=1.0):
    m = SETUP["material"]
    mat = dataclasses.replace(m, youngs_modulus=E, shear_modulus=E / (2 * (1 + m.poisson_ratio)))
    wall = SETUP["wall_material"]
    wall = dataclasses.replace(wall, youngs_modulus=E, shear_modulus=E / (2 * (1 + wall.poisson_ratio)))
    s = dict(SETUP, material=mat, wall_material=wall, speed=speed)

    def t_r(reduction):
        from pdem.core.timestep import rayleigh_time
        return rayleigh_time(s["radius"], mat.shear_modulus / reduction, mat.density,
                             mat.poisson_ratio)
    s["t_r"] = t_r
    return s


@pytest.mark.parametrize("E", [1e5, 1e7, 1e9, 1e11, 1e12])
def test_youngs_modulus_range(E):
    """At 0.1 t_R and 1 m/s: accurate restitution while the Hertz overlap stays below the 5 %
    limit; where theory puts the overlap above it, the overlap detector stops the run."""
    s = _setup_with_modulus(E)
    m = s["material"]
    R = s["radius"]
    mass = 4 / 3 * math.pi * R ** 3 * m.density
    e_star = E / (2 * (1 - m.poisson_ratio ** 2))
    delta = (15 * (mass / 2) * 1.0 / (16 * e_star * math.sqrt(R / 2))) ** 0.4
    r = collide(s, 1.0, 0.1, "pp", 0.5)
    if delta / R > 0.06:
        assert r["stopped"] and "max_overlap_ratio" in r["reason"], (delta / R, r)
    elif delta / R < 0.04:
        assert not r["stopped"], r["reason"]
        assert r["e"] == pytest.approx(0.98, rel=0.01)


# ------------------------------------------------------------------------------------------
# radius ratio 10:1, one particle, no particles, initial overlap, removal
# ------------------------------------------------------------------------------------------

def _two_sizes_text(dt):
    return f"""
[simulation]
dt = {dt!r}
duration = 1.0
gravity = [0.0, 0.0, 0.0]
max_impact_speed = 1.0
[domain]
lo = [-0.02, -0.02, -0.02]
hi = [0.02, 0.02, 0.02]
[materials.alumina]
density = 4000.0
youngs_modulus = 38e9
shear_modulus = 15.4e9
poisson_ratio = 0.23
[[interactions]]
materials = ["alumina", "alumina"]
restitution = 0.9
friction = 0.092
[[particles]]
material = "alumina"
radius = 0.003
positions = [[-0.00301, 0.0, 0.0]]
velocities = [[0.1, 0.0, 0.0]]
[[particles]]
material = "alumina"
radius = 0.0003
positions = [[0.00031, 0.0, 0.0]]
velocities = [[-0.9, 0.0, 0.0]]
[output]
interval = 1.0
diagnostics_every = 10
"""


def test_radius_ratio_10():
    sim0 = Simulation(parse_scene(_two_sizes_text(1e-9)))
    dt = 0.1 * sim0.timestep.rayleigh            # the small sphere's Rayleigh time governs
    sim = Simulation(parse_scene(_two_sizes_text(dt)))
    m = sim.local["mass"][:2][np.argsort(sim.local["gid"][:2])]
    v0 = sim.local["velocity"][:2][np.argsort(sim.local["gid"][:2])].copy()
    gap = 0.00031 - 0.0003 - (-0.00301 + 0.003)           # 2e-5 m, closing at 1 m/s
    run_simulation(sim, int((gap / 1.0 + 4 * sim.timestep.hertz) / dt) + 20, None,
                   log=lambda *a: None, write_frames=False)
    order = np.argsort(sim.local["gid"][:2])
    v = sim.local["velocity"][:2][order]
    assert sim.last_overlap_ratio == 0.0
    e = -(v[0, 0] - v[1, 0]) / (v0[0, 0] - v0[1, 0])
    assert e == pytest.approx(0.9, rel=0.01)
    assert (m @ v)[0] == pytest.approx((m @ v0)[0], rel=1e-9, abs=1e-15)


def test_one_particle_bounces_on_the_floor():
    """A single sphere (no particle-particle interaction needed) falls and bounces."""
    text = embedded_scene_text("sphere-on-plane")
    scene = parse_scene(text)
    sim = Simulation(scene)
    assert sim.next_id >= 1
    s = run_simulation(sim, 2000, None, log=lambda *a: None, write_frames=False)
    assert s.particles == sim.next_id
    assert np.all(np.isfinite(sim.local["position"][:sim.n_owned]))


def test_no_particles_is_a_scene_error():
    text = embedded_scene_text("two-spheres")
    text = text[:text.index("[[particles]]")] + "[output]\ninterval = 1e-5\n"
    with pytest.raises(SceneError, match=r"particles: missing; add at least one \[\[particles\]\]"):
        parse_scene(text, source="empty.toml")


def test_initial_overlap_is_a_scene_error():
    text = embedded_scene_text("two-spheres").replace(
        "[[-0.00305, 0.0, 0.0], [0.00305, 0.0, 0.0]]", "[[-0.0025, 0.0, 0.0], [0.0025, 0.0, 0.0]]")
    with pytest.raises(SceneError, match="overlap by 0.001 m; initial particles must not overlap"):
        Simulation(parse_scene(text, source="overlap.toml"))


def test_particles_leaving_are_removed_and_reported(tmp_path):
    """Two spheres fly out of the open box (one per side); the run goes on with none left."""
    text = embedded_scene_text("two-spheres").replace(
        "velocities = [[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]]",
        "velocities = [[-100.0, 0.0, 0.0], [0.0, 0.0, 100.0]]").replace(
        'dt = "auto"', "dt = 1e-6")
    (tmp_path / "leave.toml").write_text(text)
    out = pdem("run", "leave.toml", "--steps", 400, "--no-frames", "--out", "o", cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    rows = read_csv(tmp_path / "o" / "diagnostics.csv")
    assert int(rows[0]["removed"]) == 0
    assert int(rows[-1]["removed"]) == 2
    assert int(rows[-1]["particles"]) == 0
    assert "2 particle(s) left the domain and were removed: ids 0, 1" in out.stdout


# ------------------------------------------------------------------------------------------
# each detector fires
# ------------------------------------------------------------------------------------------

def test_nan_is_caught_by_the_energy_monitor():
    """A NaN velocity is stopped at the next diagnostics row (non-finite kinetic energy)."""
    sim = Simulation(load_scene("two-spheres"))
    sim.local["velocity"][0, 0] = np.nan
    with pytest.raises(InstabilityError, match="non-finite kinetic energy"):
        run_simulation(sim, 30, None, log=lambda *a: None, write_frames=False)


def test_nan_detector_fires_in_the_step():
    sim = Simulation(load_scene("two-spheres"))
    sim.local["velocity"][0, 0] = np.nan
    with pytest.raises(InstabilityError, match="non-finite particle positions"):
        for _ in range(5):
            sim.advance()


def test_overlap_detector():
    text = embedded_scene_text("two-spheres").replace(
        "[output]", "[stability]\nmax_overlap_ratio = 1e-4\n\n[output]", 1)
    sim = Simulation(parse_scene(text))
    with pytest.raises(InstabilityError, match="max_overlap_ratio = 0.0001"):
        run_simulation(sim, 400, None, log=lambda *a: None, write_frames=False)


def test_energy_detector():
    """6 t_R: refused at start-up (above max_dt_ratio); forced, the energy monitor stops it."""
    assert collide(SETUP, 1.0, 6.0, "pp", 0.5)["refused"]
    r = collide(SETUP, 1.0, 6.0, "pp", 0.5, force=True)
    assert r["stopped"] and "energy rose" in r["reason"] and "energy_growth" in r["reason"]


def test_unstable_cli_exit_3_with_advice(tmp_path):
    out = pdem("run", "two-spheres", "--dt", 1e-5, "--force", "--no-frames", "--out", "o",
               cwd=tmp_path)
    assert out.returncode == 3, (out.stdout, out.stderr)
    assert "unstable: step" in out.stderr and "t_Rayleigh" in out.stderr
    assert "Traceback" not in out.stderr


# ------------------------------------------------------------------------------------------
# [stability] max_dt_ratio and --force
# ------------------------------------------------------------------------------------------

def test_max_dt_ratio_default_and_value():
    assert load_scene("two-spheres").stability.max_dt_ratio == 3.0
    text = embedded_scene_text("two-spheres").replace(
        "[output]", "[stability]\nmax_dt_ratio = 10\nmax_restitution_error = 100\n\n[output]", 1)
    assert parse_scene(text).stability.max_dt_ratio == 10.0


def test_max_energy_gain_default_and_invalid():
    assert load_scene("two-spheres").stability.max_energy_gain == 1e-3
    text = embedded_scene_text("two-spheres").replace(
        "[output]", "[stability]\nmax_energy_gain = 0\n\n[output]", 1)
    with pytest.raises(SceneError, match=r"s.toml: stability.max_energy_gain = 0: must be in \(0, 1e\+12\]"):
        parse_scene(text, source="s.toml")


@pytest.mark.parametrize("value,needle", [
    ("0", "stability.max_dt_ratio = 0: must be in (0, 100]"),
    ("-1.5", "stability.max_dt_ratio = -1.5: must be in (0, 100]"),
    ('"big"', 'stability.max_dt_ratio = "big": must be a number in (0, 100], not a string'),
])
def test_max_dt_ratio_invalid(value, needle):
    text = embedded_scene_text("two-spheres").replace(
        "[output]", f"[stability]\nmax_dt_ratio = {value}\n\n[output]", 1)
    with pytest.raises(SceneError) as err:
        parse_scene(text, source="s.toml")
    assert str(err.value).startswith("s.toml: ") and needle in str(err.value)


def test_dt_above_ceiling_needs_force(tmp_path):
    # two-spheres: t_Rayleigh = 1.66e-6 s, so 1e-5 s is 6.04 t_R
    out = pdem("run", "two-spheres", "--dt", 1e-5, "--steps", 1, "--out", "o", cwd=tmp_path)
    assert out.returncode == 2, (out.stdout, out.stderr)
    assert "6.04 x the Rayleigh time" in out.stderr
    assert "stability.max_dt_ratio = 3" in out.stderr and "--force" in out.stderr
    assert "Traceback" not in out.stderr
    # forced: the step runs; in one step of 1e-5 s the spheres, 0.1 mm apart and closing at
    # 2 m/s, come 0.02 mm closer and do not touch, so nothing can go unstable: exit 0
    forced = pdem("run", "two-spheres", "--dt", 1e-5, "--steps", 1, "--force", "--no-frames",
                  "--out", "o", cwd=tmp_path)
    assert forced.returncode == 0, forced.stderr
    assert "above stability.max_dt_ratio = 3: running because of --force" in forced.stdout
    assert "over the limits: running because of --force" in forced.stdout
    below = pdem("run", "two-spheres", "--dt", 4e-6, "--steps", 1, "--no-frames", "--out", "o",
                 cwd=tmp_path)                       # 2.4 t_R: under the ceiling, but ...
    # ... the start-up impact check measures what this step does to a 2 m/s impact and refuses
    assert below.returncode == 2, below.stderr
    assert "mis-resolves a 2 m/s impact" in below.stderr and "--force" in below.stderr
    ok = pdem("run", "two-spheres", "--dt", 1e-6, "--steps", 1, "--no-frames", "--out", "o",
              cwd=tmp_path)                          # 0.6 t_R: accepted
    assert ok.returncode == 0, ok.stderr
    assert "impact check at 2 m/s" in ok.stdout


def test_scene_can_raise_the_ceiling(tmp_path):
    """The scene's own limits replace the defaults: with the ceiling and the restitution limit
    raised, the energy created by the 6 t_R impact (e = 19.6 at 2 m/s) still refuses the step;
    with max_energy_gain raised too it runs (one step, the spheres do not touch: exit 0)."""
    raised = "[stability]\nmax_dt_ratio = 10\nmax_restitution_error = 100\n"
    text = embedded_scene_text("two-spheres").replace("[output]", raised + "\n[output]", 1)
    (tmp_path / "c.toml").write_text(text)
    out = pdem("run", "c.toml", "--dt", 1e-5, "--steps", 1, "--no-frames", "--out", "o",
               cwd=tmp_path)
    assert out.returncode == 2, out.stderr
    assert "of its kinetic energy created" in out.stderr
    assert "stability.max_energy_gain = 0.001" in out.stderr
    text = embedded_scene_text("two-spheres").replace(
        "[output]", raised + "max_energy_gain = 1e6\n\n[output]", 1)
    (tmp_path / "c.toml").write_text(text)
    out = pdem("run", "c.toml", "--dt", 1e-5, "--steps", 1, "--no-frames", "--out", "o",
               cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    assert "impact check at 2 m/s: " + ALUMINA_PP + ": e = 19.55" in out.stdout
