"""The stability monitor's energy balance and the one-sided plane walls.

Energy: contacts only dissipate, so kinetic + gravitational energy may never rise above what was
present at the start plus what was supplied; the monitor's budget is the energy the particles
can release (kinetic plus m g times the height above the lowest level each can reach), so a
coarse step that creates a few per cent per impact stops the run, while a well-resolved run,
whose energy falls by 1 - e^2 per impact (closed form), is left alone.

Walls: a plane is a one-sided half-space, so a centre behind it would get an overlap larger
than its radius. Starts with particles, generated regions or inlets behind a plane are refused
(SceneError, exit 2) and a particle that goes through a plane during the run stops it
(InstabilityError, exit 3) with the particle, the wall and the likely cause.
"""
from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from pdem.scene import SceneError, parse_scene
from pdem.engine.driver import run_simulation
from pdem.engine.monitor import InstabilityError
from pdem.engine.simulation import Simulation

from scene_blocks import ALUMINA_GLASS, alumina_pairs, plane

R = 0.003          # m, sphere radius of every scene here
G = 9.81           # m/s^2
DENSITY = 4000.0   # kg/m^3 (alumina)
MASS = 4.0 / 3.0 * np.pi * R ** 3 * DENSITY

def shuttle_text(dt: float, speed: float = 3.0, gap: float = 0.002, height: float = 0.5,
                 restitution: float = 0.98) -> str:
    """One alumina sphere resting on a glass floor and shuttling along x between two glass
    walls ``gap`` apart from its surface, frictionless (reduction 10, the paper's sandpile
    materials). Its releasable energy is its kinetic energy; the domain is ``height`` tall."""
    L = R + gap
    return f"""
[simulation]
dt = {dt!r}
duration = 1.0
gravity = [0.0, 0.0, {-G!r}]
max_impact_speed = {speed!r}
[domain]
lo = [-0.02, -0.02, -0.01]
hi = [0.02, 0.02, {height!r}]
[contact]
normal = "hertz"
damping = "restitution"
tangential = "mindlin"
stiffness_reduction = 10
{ALUMINA_GLASS}
{alumina_pairs(restitution, 0.0)}
{plane((0, 0, 0), (0, 0, 1), "glass", "floor")}
{plane((-L, 0, 0), (1, 0, 0), "glass", "left")}
{plane((L, 0, 0), (-1, 0, 0), "glass", "right")}
[[particles]]
material = "alumina"
radius = {R!r}
positions = [[0.0, 0.0, {R!r}]]
velocities = [[{speed!r}, 0.0, 0.0]]
[stability]
max_dt_ratio = 100
[output]
interval = 1.0
diagnostics_every = 10
"""


def rayleigh():
    return Simulation(parse_scene(shuttle_text(1e-7))).timestep.rayleigh


def mechanical_energy(sim) -> float:
    """Kinetic + gravitational energy above the floor level (z = R) of the single sphere [J],
    from the state (no pdem energy code)."""
    v = sim.local["velocity"][0]
    w = sim.local["angular_velocity"][0]
    z = sim.local["position"][0, 2]
    return (0.5 * MASS * v @ v + 0.5 * 0.4 * MASS * R * R * w @ w + MASS * G * (z - R))


def test_coarse_step_energy_creation_is_stopped():
    """dt = 2.5 t_Rayleigh: the first wall impact comes back faster than it arrived (energy
    created). The monitor stops the run there, naming the energy; the state it stops on holds
    more than 5 % (energy_growth) above the start, of the sphere's releasable energy
    (1/2 m v^2, computed here by hand). The former budget (that plus m g times the domain
    height, 0.51 m) would have tolerated twice that rise."""
    # the start-up check refuses this step (its point): force it to test the monitor behind it
    sim = Simulation(parse_scene(shuttle_text(2.5 * rayleigh())), force=True)
    e0 = mechanical_energy(sim)
    releasable = 0.5 * MASS * 3.0 ** 2
    assert e0 == pytest.approx(releasable, rel=1e-12)
    with pytest.raises(InstabilityError) as err:
        run_simulation(sim, 3000, None, log=lambda *a: None, write_frames=False)
    msg = str(err.value)
    assert "kinetic + gravitational energy rose" in msg and "energy_growth = 0.05" in msg
    assert "t_Rayleigh" in msg
    rise = mechanical_energy(sim) - e0
    assert rise > 0.05 * releasable                           # energy truly created
    assert rise < 0.05 * (releasable + MASS * G * 0.51)       # invisible to the old budget
    assert sim.step < 200                                     # stopped at the first impacts


def test_well_resolved_dissipative_run_is_not_stopped():
    """dt = 0.2 t_Rayleigh, e = 0.98: every wall impact keeps e^2 of the kinetic energy
    (frictionless, head-on: v_n -> -e v_n, Johnson 1985 sec. 11.1 defines e so); after the run
    the speed is 3 e^k m/s for the k impacts made, and the monitor never saw a rise."""
    sim = Simulation(parse_scene(shuttle_text(0.2 * rayleigh())))
    run_simulation(sim, 6000, None, log=lambda *a: None, write_frames=False)
    vx = float(sim.local["velocity"][0, 0])
    # flight between impacts: 2 gap / v; count impacts from the position history instead of
    # trusting the run: the speed must be 3 * 0.98^k for an integer k >= 2
    k = np.log(abs(vx) / 3.0) / np.log(0.98)
    assert k > 1.5
    assert abs(k - round(k)) < 0.05, k          # restitution within 0.1 % per impact
    assert sim.monitor.energy_growth_max < 1e-9


def test_monitor_budget_counts_inserted_energy_and_lowest_level():
    """The budget at the reference is the releasable energy: with one sphere at height h above
    the floor and at rest, m g (h - R) [J] (lowest level = floor + radius), not m g times the
    domain height."""
    text = shuttle_text(1e-6).replace(f"positions = [[0.0, 0.0, {R!r}]]",
                                      "positions = [[0.0, 0.0, 0.05]]").replace(
        "velocities = [[3.0, 0.0, 0.0]]", "velocities = [[0.0, 0.0, 0.0]]")
    sim = Simulation(parse_scene(text))
    assert sim.lowest_level(R) == pytest.approx(R, abs=1e-15)
    sim.diagnostics()
    sim.check_energy()
    e0, budget = sim.monitor.energy_reference
    assert budget == pytest.approx(MASS * G * (0.05 - R), rel=1e-12)


def test_inserted_particles_raise_the_budget_by_their_releasable_energy():
    """An inlet pours 10 spheres at -1 m/s, 5-8 cm above the floor; while they fall freely
    (0.3 ms, no contact) velocity Verlet conserves 1/2 m v^2 + m g z exactly, so the budget must
    equal sum 1/2 m v^2 + m g (z - R) of the state (R: the floor level the centres can reach)
    and the energy may not have risen (the step that inserts a particle ends with its half
    kick, booked with it)."""
    inlet = ("[[inlets]]\nmaterial = \"alumina\"\nradius = 0.003\ncount = 10\nrate = 1e5\n"
             "velocity = [0.0, 0.0, -1.0]\n"
             "region = { lo = [-0.02, -0.02, 0.05], hi = [0.02, 0.02, 0.08] }\n")
    sim = Simulation(parse_scene(floor_scene("", inlet)))
    run_simulation(sim, 300, None, log=lambda *a: None, write_frames=False)
    n = sim.n_owned
    assert n == 10
    v = sim.local["velocity"][:n]
    z = sim.local["position"][:n, 2]
    m = sim.local["mass"][:n]
    expected = float(np.sum(0.5 * m * np.einsum("ij,ij->i", v, v) + m * G * (z - R)))
    assert sim.monitor.energy_reference[1] == pytest.approx(expected, rel=1e-9)
    assert abs(sim.monitor.energy_growth_max) < 1e-10


# ------------------------------------------------------------------------------------------
# one-sided planes: refused starts
# ------------------------------------------------------------------------------------------

def floor_scene(particles: str, extra: str = "") -> str:
    return f"""
[simulation]
dt = 1e-6
duration = 1.0
gravity = [0.0, 0.0, -9.81]
max_impact_speed = 1.0
[domain]
lo = [-0.05, -0.05, -0.05]
hi = [0.05, 0.05, 0.1]
{ALUMINA_GLASS}
{alumina_pairs(0.9, 0.1)}
{plane((0, 0, 0), (0, 0, 2), "glass", "floor")}
{particles}
{extra}
[output]
interval = 1.0
diagnostics_every = 10
"""


FLOOR = ("walls[0] ('floor'), a one-sided plane through [0, 0, 0] with normal [0, 0, 1] "
         "(particles belong on the side it points to)")


def test_explicit_particle_behind_a_plane_is_refused():
    text = floor_scene("[[particles]]\nmaterial = \"alumina\"\nradius = 0.003\n"
                       "positions = [[0.0, 0.0, 0.02], [0.01, 0.0, -0.02]]\n")
    with pytest.raises(SceneError) as err:
        Simulation(parse_scene(text, source="behind.toml"))
    msg = str(err.value)
    assert msg.startswith("behind.toml: particles[0]: particle 1 (centre [0.01, 0, -0.02]")
    assert "lies behind " + FLOOR in msg and "-0.02 m" in msg


@pytest.mark.parametrize("lo_z,hi_z,where", [(-0.03, -0.01, "lies behind"),
                                             (-0.00005, 0.02, "crosses")])
def test_generated_region_behind_or_across_a_plane_is_refused(lo_z, hi_z, where):
    """Also a lattice region crossing the floor by 0.05 mm, whose first layer (1.02 R above
    the region's bottom) would still clear the floor: the region itself is refused."""
    text = floor_scene(f"[[particles]]\nmaterial = \"alumina\"\nradius = 0.003\ncount = 4\n"
                       f"arrangement = \"lattice\"\n"
                       f"region = {{ lo = [-0.02, -0.02, {lo_z}], hi = [0.02, 0.02, {hi_z}] }}\n")
    with pytest.raises(SceneError) as err:
        Simulation(parse_scene(text, source="region.toml"))
    msg = str(err.value)
    assert msg.startswith("region.toml: particles[0].region = { lo = [-0.02, -0.02, "
                          f"{lo_z:.6g}], hi = [0.02, 0.02, {hi_z:.6g}] }} {where} {FLOOR}")
    assert f"{-lo_z:.6g} m behind the plane" in msg


def test_region_touching_a_plane_is_accepted():
    text = floor_scene("[[particles]]\nmaterial = \"alumina\"\nradius = 0.003\ncount = 4\n"
                       "arrangement = \"random\"\n"
                       "region = { lo = [-0.02, -0.02, 0.0], hi = [0.02, 0.02, 0.02] }\n")
    sim = Simulation(parse_scene(text))
    assert np.all(sim.local["position"][:sim.n_owned, 2] >= R)


def test_inlet_region_behind_a_plane_is_refused():
    """Before, such an inlet was accepted and never inserted a particle (every candidate
    behind the plane is rejected), silently."""
    inlet = ("[[inlets]]\nmaterial = \"alumina\"\nradius = 0.003\ncount = 10\nrate = 1000.0\n"
             "region = { lo = [-0.02, -0.02, -0.04], hi = [0.02, 0.02, -0.01] }\n")
    text = floor_scene("", inlet)
    with pytest.raises(SceneError) as err:
        Simulation(parse_scene(text, source="inlet.toml"))
    assert str(err.value).startswith("inlet.toml: inlets[0].region = { lo = [-0.02, -0.02, "
                                     "-0.04], hi = [0.02, 0.02, -0.01] } lies behind " + FLOOR)


# ------------------------------------------------------------------------------------------
# one-sided planes: tunnelling during the run
# ------------------------------------------------------------------------------------------

def fast_particle(vz: float, dt: float, z0: float = 0.004) -> str:
    """Speeds are bounded by the scene parser (1000 m/s), so a jump of several radii per step
    takes a coarse dt; the start-up check refuses that (force=True / --force runs it)."""
    return floor_scene("[[particles]]\nmaterial = \"alumina\"\nradius = 0.003\n"
                       f"positions = [[0.0, 0.0, {z0}]]\nvelocities = [[0.0, 0.0, {vz}]]\n"
                       ).replace("dt = 1e-6\n", f"dt = {dt!r}\n")


def test_particle_through_a_plane_stops_the_run():
    """-1000 m/s at dt = 5e-6 s: 5 mm = 1.7 radii per step; after the first step the centre,
    4 mm above the floor before, is 1 mm behind it. Before, only the generic overlap limit
    fired (overlap/R > 1, no particle or wall named)."""
    sim = Simulation(parse_scene(fast_particle(-1000.0, 5e-6)), force=True)
    with pytest.raises(InstabilityError) as err:
        run_simulation(sim, 20, None, log=lambda *a: None, write_frames=False)
    msg = str(err.value)
    assert "particle 0 (centre [0, 0, -0.001], radius 0.003 m) has gone through " + FLOOR in msg
    assert msg.startswith("step 1, t = 5e-06 s: particle 0")
    assert "its centre is 0.001 m (0.33 radii) behind the plane;" in msg
    assert "0.005 m = 1.67 radii per step at 1e+03 m/s" in msg
    assert "the step is too coarse for this velocity" in msg and "t_Rayleigh" in msg


def test_particle_through_a_plane_and_out_of_the_domain_stops_the_run():
    """-1000 m/s at dt = 6e-5 s: 6 cm per step, from 4 mm above the floor straight out of the domain's
    bottom (-0.05 m). Before, it was removed as having "left the domain" and the run went on."""
    sim = Simulation(parse_scene(fast_particle(-1000.0, 6e-5)), force=True)
    with pytest.raises(InstabilityError) as err:
        run_simulation(sim, 20, None, log=lambda *a: None, write_frames=False)
    msg = str(err.value)
    assert "particle 0 (centre [0, 0, -0.056], radius 0.003 m) has gone through " + FLOOR in msg
    assert "behind the plane; it then left the domain and was removed" in msg


def test_tunnelling_cli_exit_3(tmp_path):
    (tmp_path / "fast.toml").write_text(fast_particle(-1000.0, 5e-6))
    out = subprocess.run([sys.executable, "-m", "pdem", "run", "fast.toml", "--steps", "20",
                          "--no-frames", "--force", "--out", "o"], cwd=tmp_path,
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 3, (out.stdout, out.stderr)
    assert "has gone through walls[0] ('floor')" in out.stderr
    assert "Traceback" not in out.stderr


def test_inlet_behind_a_plane_cli_exit_2(tmp_path):
    inlet = ("[[inlets]]\nmaterial = \"alumina\"\nradius = 0.003\ncount = 10\nrate = 1000.0\n"
             "region = { lo = [-0.02, -0.02, -0.005], hi = [0.02, 0.02, 0.02] }\n")
    (tmp_path / "inlet.toml").write_text(floor_scene("", inlet))
    out = subprocess.run([sys.executable, "-m", "pdem", "run", "inlet.toml", "--steps", "1",
                          "--no-frames", "--out", "o"], cwd=tmp_path,
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 2, (out.stdout, out.stderr)
    assert "inlets[0].region" in out.stderr and "crosses walls[0] ('floor')" in out.stderr
    assert "Traceback" not in out.stderr


# ------------------------------------------------------------------------------------------
# rectangles (two-sided plates): no overlap above the radius, but a step can jump across
# ------------------------------------------------------------------------------------------

def plate_scene(vx: float, x0: float = -0.004, y0: float = 0.0, dt: str = "1e-6") -> str:
    """A sphere flying along x at a vertical plate x = 0, |y| <= 0.01, 0 <= z <= 0.02, in zero
    gravity."""
    return floor_scene(
        "[[particles]]\nmaterial = \"alumina\"\nradius = 0.003\n"
        f"positions = [[{x0}, {y0}, 0.01]]\nvelocities = [[{vx}, 0.0, 0.0]]\n").replace(
        "gravity = [0.0, 0.0, -9.81]", "gravity = [0.0, 0.0, 0.0]").replace(
        'name = "floor"\nkind = "plane"\npoint = [0.0, 0.0, 0.0]\nnormal = [0.0, 0.0, 2.0]\n',
        'name = "plate"\nkind = "rectangle"\ncorner = [0.0, -0.01, 0.0]\n'
        'edge1 = [0.0, 0.02, 0.0]\nedge2 = [0.0, 0.0, 0.02]\n').replace(
        "dt = 1e-6\n", f"dt = {dt}\n")


def test_jump_through_a_rectangle_stops_the_run():
    """1000 m/s at dt = 8e-6 s: 8 mm per step carries the centre from 4 mm before the plate to
    4 mm behind it, one radius clear of both faces, so no contact ever forms. Before, the run
    went on (the sphere had passed through the plate)."""
    sim = Simulation(parse_scene(plate_scene(1000.0, dt="8e-6")), force=True)
    with pytest.raises(InstabilityError) as err:
        run_simulation(sim, 20, None, log=lambda *a: None, write_frames=False)
    msg = str(err.value)
    assert msg.startswith("step 1, t = 8e-06 s: particle 0 (centre [0.004, 0, 0.01], radius "
                          "0.003 m) has gone through walls[0] ('plate'), a rectangle with corner "
                          "[0, -0.01, 0], edge1 [0, 0.02, 0], edge2 [0, 0, 0.02]: in one step its "
                          "centre crossed the plate from one face to the other;")
    assert "2.67 radii per step" in msg and "too coarse for this velocity" in msg


def test_flying_past_a_rectangle_edge_is_not_tunnelling():
    """The same jump 1 cm beside the plate's edge (|y| = 0.02 > 0.01) crosses its plane outside
    the plate: the run goes on and the sphere keeps its velocity."""
    sim = Simulation(parse_scene(plate_scene(1000.0, x0=-0.004, y0=0.02, dt="8e-6")), force=True)
    run_simulation(sim, 3, None, log=lambda *a: None, write_frames=False)
    assert sim.local["velocity"][0, 0] == 1000.0


def test_sphere_deflected_over_a_rectangle_edge_is_not_tunnelling():
    """A sphere at 5 m/s whose centre is 0.9 radii above the plate's top edge hits the edge
    (dt = 0.3 t_Rayleigh) and is thrown up and over it (contact normal 64 degrees above the
    horizontal: v -> (3.2, 3.7) m/s for e = 0.9): its centre crosses the plate plane above the
    plate, which is no crossing, and the run goes on. Every step is tested."""
    text = plate_scene(5.0, x0=-0.004).replace("positions = [[-0.004, 0.0, 0.01]]",
                                              "positions = [[-0.004, 0.0, 0.0227]]")
    assert "dt = 1e-6\n" in text
    # a skin below the 2.5 um step: every step rebuilds, so the crossing test sees every step
    text = text.replace("[output]", "[neighbor]\nskin = 1e-7\n[output]")
    sim = Simulation(parse_scene(text.replace("dt = 1e-6\n", "dt = 5e-7\n")))
    run_simulation(sim, 6000, None, log=lambda *a: None, write_frames=False)
    x, _, z = sim.local["position"][0]
    v = sim.local["velocity"][0]
    assert x > 0.004 and z > 0.0227            # past the plate, lifted by the edge contact
    assert v[0] > 2.0 and v[2] > 2.0
