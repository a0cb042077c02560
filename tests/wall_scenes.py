"""Small scene texts for the cylinder and moving-wall tests (tests/test_cylinder_walls.py,
tests/test_moving_walls.py): soft steel spheres (E / 1000) so that a step of 2e-5 s resolves
the contacts and the tests run in seconds."""

E_STEEL = 200e9
NU_STEEL = 0.3
DENSITY = 7800.0
REDUCTION = 1000.0


def scene_text(walls: str, particles: str, *, restitution=0.5, friction=0.5, rolling="none",
               rolling_friction=0.0, gravity=(0.0, 0.0, -9.81), lo=(-0.03, -0.01, 0.0),
               hi=(0.03, 0.03, 0.1), dt=2e-5, tangential="mindlin", interval=0.1,
               duration=1.0):
    """A scene of steel spheres and steel walls: ``walls`` and ``particles`` are the TOML of
    their [[walls]] and [[particles]] tables."""
    return f"""
[simulation]
dt = {dt}
duration = {duration}
gravity = [{gravity[0]}, {gravity[1]}, {gravity[2]}]
max_impact_speed = 1.0

[output]
interval = {interval}

[domain]
lo = [{lo[0]}, {lo[1]}, {lo[2]}]
hi = [{hi[0]}, {hi[1]}, {hi[2]}]

[contact]
normal = "hertz"
damping = "restitution"
tangential = "{tangential}"
rolling = "{rolling}"
stiffness_reduction = {REDUCTION}

[materials.steel]
density = {DENSITY}
youngs_modulus = {E_STEEL}
poisson_ratio = {NU_STEEL}

[[interactions]]
materials = ["steel", "steel"]
restitution = {restitution}
friction = {friction}
rolling_friction = {rolling_friction}

{walls}

{particles}
"""


def e_star_wall() -> float:
    """E* [Pa] of a steel sphere on a steel wall, reduced: 1 / (2 (1 - nu^2) / E) (Johnson
    1985, Contact Mechanics, eq. 4.22)."""
    return E_STEEL / REDUCTION / (2.0 * (1.0 - NU_STEEL ** 2))


def sphere_block(radius, position, velocity=(0.0, 0.0, 0.0)) -> str:
    """A [[particles]] table of one steel sphere of ``radius`` [m] at ``position`` [m] moving at
    ``velocity`` [m/s]."""
    p = ", ".join(str(c) for c in position)
    v = ", ".join(str(c) for c in velocity)
    return f"""[[particles]]
material = "steel"
radius = {radius}
positions = [[{p}]]
velocities = [[{v}]]
"""
