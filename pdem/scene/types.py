"""The scene's data: :class:`SceneError`, the frozen dataclasses a parsed scene is made of,
the names of the models and options each key allows, and the bounds every number is checked
against (format reference: the :mod:`pdem.scene` docstring).

These dataclasses are the contract between the parser and the simulation: keep their field
names and meanings.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional, Tuple

Vec3 = Tuple[float, float, float]


class SceneError(ValueError):
    """A scene file that cannot be run. ``str(err)`` is the complete user-facing message."""


@dataclass(frozen=True)
class SimulationSettings:
    dt: Optional[float]          # None means "auto"
    dt_fraction: float           # of the smallest time-step limit, used when dt is None
    duration: float              # simulated seconds
    gravity: Vec3
    max_impact_speed: float      # m/s, for the Hertz-duration and geometric limits


@dataclass(frozen=True)
class Domain:
    lo: Vec3
    hi: Vec3
    periodic: Tuple[bool, bool, bool] = (False, False, False)   # axes that wrap (x, y, z)


@dataclass(frozen=True)
class ContactSettings:
    normal: str                  # "hertz" | "linear" | "walton_braun"
    damping: str                 # "restitution" | "paper" | "none" (walton_braun: "none" only)
    tangential: str              # "mindlin" | "none"
    rolling: str                 # "none" | "constant_torque" | "epsd"
    stiffness_reduction: float   # E and G of every material divided by this (>= 1)
    linear_stiffness: Optional[float] = None     # N/m, "linear"; "walton_braun": loading K1
    collision_duration: Optional[float] = None   # s, normal = "linear" only (alternative)
    rolling_damping: float = 0.3                 # epsd dashpot damping ratio [-]


@dataclass(frozen=True)
class Material:
    name: str
    density: float               # kg/m^3
    youngs_modulus: float        # Pa (as given, before stiffness_reduction)
    shear_modulus: float         # Pa (given, or E / (2 (1 + nu)))
    poisson_ratio: float


@dataclass(frozen=True)
class Interaction:
    materials: Tuple[str, str]   # sorted pair of material names
    restitution: float           # [0, 1]
    friction: float              # >= 0, Coulomb sliding friction
    rolling_friction: float = 0.0


@dataclass(frozen=True)
class WallTranslation:
    """``motion = { velocity, start, stop }`` of a wall: it moves at ``velocity`` [m/s] from
    ``start`` to ``stop`` [s] (None: for ever), and rests before and after."""
    velocity: Vec3
    start: float = 0.0
    stop: Optional[float] = None


@dataclass(frozen=True)
class WallRotation:
    """``rotation = { omega, point, start, stop }`` of a wall: it turns at the angular velocity
    ``omega`` [rad/s] about the axis along omega through ``point`` [m] (carried along by the
    wall's translation) from ``start`` to ``stop`` [s] (None: for ever)."""
    omega: Vec3
    point: Vec3
    start: float = 0.0
    stop: Optional[float] = None


@dataclass(frozen=True)
class Wall:
    kind: str                    # "plane" | "rectangle" | "cylinder" | "mesh"
    material: str
    point: Vec3 = (0.0, 0.0, 0.0)    # plane: a point on it
    normal: Vec3 = (0.0, 0.0, 1.0)   # plane: unit normal pointing to the particle side
    corner: Vec3 = (0.0, 0.0, 0.0)   # rectangle: one corner
    edge1: Vec3 = (0.0, 0.0, 0.0)    # rectangle: first edge vector from corner [m]
    edge2: Vec3 = (0.0, 0.0, 0.0)    # rectangle: second edge vector, perpendicular to edge1
    name: str = ""
    end1: Vec3 = (0.0, 0.0, 0.0)     # cylinder: centre of one end circle [m]
    end2: Vec3 = (0.0, 0.0, 0.0)     # cylinder: centre of the other end circle [m]
    radius: float = 0.0              # cylinder: radius [m]
    side: str = "inner"              # cylinder: "inner" | "outer" | "both"
    motion: Optional[WallTranslation] = None
    rotation: Optional[WallRotation] = None
    remove_at: Optional[float] = None    # [s]: the wall is gone from this time on (a gate)
    file: str = ""                   # mesh: the mesh file as written (relative: to the scene file)
    scale: float = 1.0               # mesh: factor applied to the file's coordinates
    rotate: Vec3 = (0.0, 0.0, 0.0)   # mesh: angles [deg] about x, then y, then z (after scale)
    translate: Vec3 = (0.0, 0.0, 0.0)    # mesh: shift [m] applied last

    @property
    def moves(self) -> bool:
        """Whether the wall has a prescribed motion, rotation or removal time."""
        return self.motion is not None or self.rotation is not None or self.remove_at is not None


@dataclass(frozen=True)
class ParticleFile:
    """Where a ``[[particles]] file = ...`` block reads its particles (pdem.engine.packings)."""
    path: str                        # as written; a relative path is relative to the scene file
    format: str                      # one of PACKING_FORMATS
    types: Tuple[Tuple[int, str], ...] = ()   # file type -> material name, sorted by type
    step: Optional[int] = None       # "pdem": the frame of this step
    time: Optional[float] = None     # "pdem": the frame nearest this time [s]


@dataclass(frozen=True)
class RadiusDistribution:
    """``radius = { distribution = ... }`` of a generated block or an inlet; sampled and
    summarised by :mod:`pdem.core.sizes`."""
    distribution: str                # one of RADIUS_DISTRIBUTIONS
    min: float                       # m: smallest radius (discrete: the smallest of radii)
    max: float                       # m: largest radius (discrete: the largest of radii)
    median: float = 0.0              # lognormal: median of r before truncation [m]
    sigma: float = 0.0               # lognormal: standard deviation of ln r [-]
    mean: float = 0.0                # normal: mean of r before truncation [m]
    std: float = 0.0                 # normal: standard deviation of r before truncation [m]
    radii: Tuple[float, ...] = ()    # discrete [m], as given
    number_fractions: Tuple[float, ...] = ()  # discrete: normalised (or from mass_fractions)
    mass_fractions: Tuple[float, ...] = ()    # discrete: normalised (or from number_fractions)
    given: str = ""                  # discrete: "number_fractions" | "mass_fractions"


class _Sized:
    """The radius range of a block or an inlet: one radius, or a distribution's support."""

    @property
    def radius_range(self) -> Tuple[float, float]:
        """(smallest, largest) radius [m] the block or inlet can create."""
        d = self.radius_distribution
        return (d.min, d.max) if d is not None else (self.radius, self.radius)


@dataclass(frozen=True)
class ParticleBlock(_Sized):
    material: str                    # "" for a file block with a types map
    radius: float                    # 0.0 for a file block whose file gives the radii, and for
                                     # a radius_distribution
    # explicit particles
    positions: Optional[Tuple[Vec3, ...]] = None
    velocities: Optional[Tuple[Vec3, ...]] = None
    angular_velocities: Optional[Tuple[Vec3, ...]] = None
    # generated block
    count: int = 0
    arrangement: str = ""            # "random" | "lattice"
    region_lo: Optional[Vec3] = None
    region_hi: Optional[Vec3] = None
    seed: int = 0
    velocity: Vec3 = (0.0, 0.0, 0.0)  # initial velocity of every generated particle
    # particles read from a file (pdem.io.packing)
    file: Optional[ParticleFile] = None
    overlaps: str = "error"          # "allow": explicit / file particles may start in contact
    radius_distribution: Optional[RadiusDistribution] = None   # generated blocks only
    fixed: bool = False              # never integrated (at rest for ever), but in contact


@dataclass(frozen=True)
class Inlet(_Sized):
    """A pour inlet: ``count`` spheres enter ``region`` at ``rate`` per second (pdem.engine.insertion)."""
    material: str = ""
    radius: float = 0.0                          # m (0.0 with a radius_distribution)
    count: int = 0                               # particles to insert in total (>= 1)
    rate: float = 0.0                            # particles per second (> 0)
    region_lo: Vec3 = (0.0, 0.0, 0.0)            # insertion box, inside the domain
    region_hi: Vec3 = (0.0, 0.0, 0.0)
    velocity: Vec3 = (0.0, 0.0, 0.0)             # initial velocity of every inserted particle
    seed: int = 0                                # numpy default_rng seed (>= 0)
    start: float = 0.0                           # s, when insertion begins (>= 0)
    interval: Optional[float] = None             # s between batches; None: derived
    radius_distribution: Optional[RadiusDistribution] = None


@dataclass(frozen=True)
class OutputSettings:
    interval: float              # simulated seconds between particle frames (> 0)
    diagnostics_every: int       # steps between diagnostics rows (>= 1)
    progress_every: float = 2.0  # wall seconds between progress lines
    formats: Tuple[str, ...] = ("xdmf",)          # frame formats, subset of OUTPUT_FORMATS
    extra_fields: Tuple[str, ...] = ()            # optional frame arrays, subset of EXTRA_FIELDS
    checkpoint_interval: Optional[float] = None   # simulated seconds between checkpoints
    contacts: bool = False       # write a contact frame (contacts.pvd) with every particle frame


@dataclass(frozen=True)
class NeighborSettings:
    skin: Optional[float] = None     # m; None: 0.3 x largest radius


@dataclass(frozen=True)
class DecompositionSettings:
    axis: str = "auto"               # "auto" | "x" | "y" | "z" (slabs along it)
    imbalance_threshold: float = 1.1
    grid: Optional[Tuple[int, int, int]] = None  # bricks along x, y, z; None: chosen


@dataclass(frozen=True)
class StabilitySettings:
    max_overlap_ratio: float = 0.05  # overlap / smaller radius that stops the run (exit 3)
    energy_growth: float = 0.05      # allowed rise of kinetic + gravitational energy, as a
                                     # fraction of the releasable energy (exit 3)
    max_dt_ratio: float = 3.0        # dt / t_Rayleigh above which a Simulation refuses to start
    max_restitution_error: float = 0.1  # start-up impact check (pdem.engine.startcheck) limit
                                     # without --force (exit 2)
    max_energy_gain: float = 1e-3    # kinetic energy an impact of the start-up check may gain,
                                     # as a fraction of what it brought (exit 2)


@dataclass(frozen=True)
class Scene:
    name: str
    source: str                      # file path or "<embedded NAME>"
    simulation: SimulationSettings
    domain: Domain
    contact: ContactSettings
    materials: Tuple[Material, ...]
    interactions: Tuple[Interaction, ...]
    walls: Tuple[Wall, ...]
    particles: Tuple[ParticleBlock, ...]
    output: OutputSettings
    neighbor: NeighborSettings = field(default_factory=NeighborSettings)
    decomposition: DecompositionSettings = field(default_factory=DecompositionSettings)
    stability: StabilitySettings = field(default_factory=StabilitySettings)
    description: str = ""            # one line: the scene file's leading "# ..." comment
    inlets: Tuple[Inlet, ...] = ()   # pour insertion ([[inlets]]), pdem.engine.insertion
    overrides: Tuple[str, ...] = ()  # the --set KEY=VALUE items applied to the source's text


NORMAL_MODELS = ("hertz", "linear", "walton_braun")
DAMPING_MODELS = ("restitution", "paper", "none")
TANGENTIAL_MODELS = ("mindlin", "none")
ROLLING_MODELS = ("none", "constant_torque", "epsd")
WALL_KINDS = ("plane", "rectangle", "cylinder", "mesh")
CYLINDER_SIDES = ("inner", "outer", "both")
ARRANGEMENTS = ("random", "lattice")
RADIUS_DISTRIBUTIONS = ("lognormal", "normal", "uniform", "discrete")
PACKING_FORMATS = ("lammps-data", "csv", "pdem")
OVERLAP_POLICIES = ("error", "allow")
DECOMPOSITION_AXES = ("auto", "x", "y", "z")
OUTPUT_FORMATS = ("xdmf", "vtu")
EXTRA_FIELDS = ("f", "rank")

# Upper (and some lower) bounds on every number, far outside any granular scene but inside the
# range where pdem's arithmetic stays finite: squares and cubes of lengths, moduli and masses,
# step counts (duration / dt) and their conversion to integers. A scene outside them is refused
# with the key, the value and the range instead of failing later in a division or a conversion.
MAX_LENGTH = 1e6          # m: coordinates, vector components, radii, skin
MAX_SPEED = 1e3           # m/s: velocities, max_impact_speed
MAX_SPIN = 1e6            # rad/s: angular velocities
MAX_GRAVITY = 1e4         # m/s^2 per component (1000 g)
MAX_TIME = 1e6            # s: duration, intervals, start times
MAX_WALL_TIME = 1e9       # wall s between progress lines (1e9: none, as scripts/bench uses)
MIN_RADIUS = 1e-7         # m: 0.1 um
MIN_MODULUS, MAX_MODULUS = 1e3, 1e13        # Pa: soft gels to 10x diamond
MIN_DENSITY, MAX_DENSITY = 1.0, 1e5          # kg/m^3
MAX_STIFFNESS_REDUCTION = 1e6
MAX_COUNT = 10 ** 8       # particles per block or inlet
MAX_RANKS = 10 ** 6       # bricks along one axis of [decomposition] grid
MAX_SEED = 2 ** 63 - 1    # stored as int64
MAX_LOG_SIGMA = 10.0      # sigma of ln r: a factor e^10 ~ 22000 per standard deviation
FRACTION_SUM_TOL = 1e-9   # discrete fractions must sum to 1 within it (then divided by the sum)
MAX_COEFFICIENT = 100.0   # friction, rolling friction, stability tolerances
MAX_ENERGY_GROWTH = 1e12  # pdem.app.sweep measures unstable impacts with the monitor relaxed to it
# smallest restitution of normal = "walton_braun": its unloading stiffness K1 / e^2 is then 1e6 K1,
# and the time step it needs 1e-3 of the loading spring's
MIN_WALTON_BRAUN_RESTITUTION = 1e-3
MIN_DT_FRACTION = 1e-3     # below it a contact takes thousands of steps (see pdem.engine.startcheck)
