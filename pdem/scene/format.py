"""Scene description: TOML file -> frozen, validated :class:`Scene`.

Every input error is raised here as :class:`SceneError`, naming the file, the key and what is
allowed, so that the rest of pdem can trust what it is given.

THE DATACLASSES BELOW ARE THE CONTRACT BETWEEN THE PARSER AND THE SIMULATION: keep their field
names and meanings. (Parser implementation: see ``load_scene``.)

Public functions
----------------
``load_scene(source) -> Scene``
    ``source`` is a path to a TOML file or the name of an embedded scene (``pdem/scene/embedded/NAME.toml``).
    An existing file wins over an embedded scene of the same name.
``parse_scene(text, source="<string>", name="scene") -> Scene``
    The same from TOML text (``source`` is what error messages name).
``list_embedded_scenes() -> list[tuple[str, str]]``
    ``(name, description)`` of every embedded scene, sorted by name.
``embedded_scene_text(name) -> str``
    The TOML text of an embedded scene.

Scene file format (units SI)
----------------------------
A scene's one-line description is its first line if that is a ``# ...`` comment (the ``#`` and
surrounding blanks stripped); it is stored in ``Scene.description``.

Sections and keys ("required" = no default; every other key may be left out):

``[simulation]`` (required)
    ``dt``                a positive number [s] or ``"auto"`` (default ``"auto"`` -> ``None``)
    ``dt_fraction``       in (0, 1], fraction of the smallest time-step limit used when dt is
                          auto (default 0.2, EDEM's advice for dense packings)
    ``duration``          > 0 [s], required
    ``gravity``           3-vector [m/s^2] (default ``[0, 0, -9.81]``)
    ``max_impact_speed``  > 0 [m/s] (default 3.0)
``[domain]`` (required): ``lo``, ``hi``, 3-vectors [m], lo < hi on every axis. An open box:
    particles that leave it are removed and counted.
``[contact]`` (optional as a whole)
    ``normal``      ``"hertz"`` | ``"linear"`` (default ``"hertz"``)
    ``damping``     ``"restitution"`` | ``"paper"`` | ``"none"`` (default ``"restitution"``)
    ``tangential``  ``"mindlin"`` | ``"none"`` (default ``"mindlin"``)
    ``rolling``     ``"none"`` (default) | ``"constant_torque"`` (Zhou et al. 1999, model A) |
                    ``"epsd"`` (elastic-plastic spring-dashpot, Ai et al. 2011); the per-pair
                    coefficient is ``[[interactions]] rolling_friction`` (dimensionless:
                    the limiting torque is rolling_friction x R* x Fn)
    ``rolling_damping`` in [0, 1]: viscous damping ratio of the epsd rolling dashpot (default
                    0.3, Ai et al. 2011); only with ``rolling = "epsd"``
    ``stiffness_reduction``  >= 1: E and G of every material are divided by it (default 1)
    ``linear_stiffness`` > 0 [N/m] or ``collision_duration`` > 0 [s]: with ``normal = "linear"``
                    exactly one of the two is required; with ``"hertz"`` neither is allowed.
``[materials.NAME]`` (at least one): ``density`` > 0 [kg/m^3], ``youngs_modulus`` > 0 [Pa],
    ``poisson_ratio`` in [0, 0.5), all required; ``shear_modulus`` > 0 [Pa] (default
    E / (2 (1 + poisson_ratio))). Declaration order gives the material index.
``[[interactions]]``: ``materials`` = two material names (stored sorted), ``restitution`` in
    [0, 1], ``friction`` >= 0, both required; ``rolling_friction`` >= 0 (default 0). Every pair
    that can touch needs exactly one entry: each pair of particle materials present (including a
    material with itself, unless the scene holds a single particle of it) and each (particle
    material, wall material) pair. Entries for pairs that cannot touch are allowed; a pair listed
    twice is an error.
``[[walls]]`` (optional): ``kind`` = ``"plane"`` | ``"rectangle"``, ``material`` (required),
    ``name`` (default "").
    plane: ``point`` (required), ``normal`` (required, non-zero, stored normalised, pointing to
    the particle side). rectangle (a finite two-sided plate): ``corner``, ``edge1``, ``edge2``
    (required; edges non-zero and perpendicular to within 1e-9 relative).
``[[particles]]`` (at least one block, or none when the scene has an ``[[inlets]]`` entry),
    ``material`` and ``radius`` > 0 [m] required, then either
    explicit: ``positions`` = list of 3-vectors (centres strictly inside the domain), optional
    ``velocities`` / ``angular_velocities`` [m/s, rad/s] of the same length (default zero); or
    generated: ``count`` >= 1, ``arrangement`` = ``"random"`` | ``"lattice"``, ``region`` =
    ``{ lo = [...], hi = [...] }`` inside the domain with lo < hi, ``seed`` >= 0 (default 0),
    ``velocity`` 3-vector for every particle of the block (default zero). Placement: see
    :mod:`pdem.engine.generate`.
``[[inlets]]`` (optional): pour insertion (see :mod:`pdem.engine.insertion`). ``material``, ``radius`` >
    0 [m], ``count`` >= 1 (particles to insert in total), ``rate`` > 0 [particles/s] and
    ``region = { lo = [...], hi = [...] }`` (inside the domain, lo < hi, at least one diameter
    on every axis) required; ``velocity`` 3-vector [m/s] (default zero), ``seed`` >= 0 (default
    0), ``start`` >= 0 [s] (default 0), ``interval`` > 0 [s] between insertion batches (default
    ``None``: the time the rate needs to fill half the region's capacity, see
    :func:`pdem.engine.insertion.default_interval`). Inlet materials count as particle materials for
    the [[interactions]] rule below.
``[output]`` (required): ``interval`` > 0 [s] required; ``diagnostics_every`` >= 1 [steps]
    (default 100); ``progress_every`` > 0 [wall s] (default 2.0); ``formats`` = non-empty array
    of distinct ``"xdmf"`` (XDMF 3 + HDF5: particles.xmf / particles.h5) and ``"vtu"`` (one VTU
    per frame + particles.pvd) (default ``["xdmf"]``); ``extra_fields`` = array of distinct
    ``"f"`` (force [N]) and ``"rank"`` (owning MPI rank) written with every frame besides id,
    type, radius, mass, v, omega (default ``[]``); ``checkpoint_interval`` > 0 [s] of simulated
    time between checkpoints (default: none; a checkpoint is still written at the end of every
    run and when the run is interrupted).
``[neighbor]`` (optional): ``skin`` > 0 [m] (default ``None``: 0.3 x largest radius).
``[decomposition]`` (optional): ``axis`` = ``"auto"`` | ``"x"`` | ``"y"`` | ``"z"`` (default
    auto); ``imbalance_threshold`` > 1 (default 1.1).
``[stability]`` (optional): ``max_overlap_ratio`` in (0, 1) (default 0.05); ``energy_growth`` > 0
(default 0.05): the run stops when kinetic plus gravitational energy rises above its initial value
by this fraction of the releasable energy (kinetic energy plus m |g| times the height above the
lowest level each particle can reach, at the start plus what inlets supply; see
``Simulation.check_energy``), since contacts only dissipate.
``max_restitution_error`` > 0 (default 0.1): every simulation (``pdem run``, library, sweep)
first simulates, with the run's dt, one head-on impact at max_impact_speed of every pair that
can touch (each pair of particle kinds, each particle kind on each wall material;
pdem.engine.startcheck) and refuses the step (SceneError, exit 2, unless ``--force`` /
``Simulation(..., force=True)``) when a measured restitution is off by more than this fraction
of the contact model's, naming the pair and the largest step that passes.
``max_energy_gain`` > 0 (default 0.001): the same check refuses a step at which such an impact
leaves with more kinetic energy than it brought, by more than this fraction of it (a passive
contact only dissipates).
``max_dt_ratio`` > 0 (default 3.0): the same check first refuses a time step above this many
Rayleigh times (unless ``--force``).

Errors are ``SceneError`` with messages of the form
``FILE: KEY.PATH = VALUE: what is allowed``, e.g.
``scene.toml: materials.alumina.poisson_ratio = 0.7: must be in [0, 0.5)``. Array-of-table
entries are named zero-based in declaration order (``particles[1]`` is the second block).
Numbers may be TOML integers or floats (not booleans, not nan/inf); integer keys (``count``,
``seed``, ``diagnostics_every``) must be TOML integers. Every number is also bounded above (and
where needed below) by the ``MAX_*`` / ``MIN_*`` constants below (lengths 1e6 m, speeds 1e3 m/s,
times 1e6 s, moduli [1e3, 1e13] Pa, densities [1, 1e5] kg/m^3, radii >= 1e-7 m, stiffness
reduction <= 1e6, dt <= 1 s, dt_fraction >= 1e-3, counts <= 1e8, ...), the range in which
pdem's arithmetic stays finite; the message states the range.
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, Optional, Tuple

try:  # Python >= 3.11
    import tomllib
except ModuleNotFoundError:  # pragma: no cover - Python 3.10
    import tomli as tomllib  # type: ignore[no-redef]

Vec3 = Tuple[float, float, float]


__all__ = [
    "SceneError",
    "SimulationSettings",
    "Domain",
    "ContactSettings",
    "Material",
    "Interaction",
    "Wall",
    "ParticleBlock",
    "Inlet",
    "OutputSettings",
    "NeighborSettings",
    "DecompositionSettings",
    "StabilitySettings",
    "Scene",
    "parse_scene",
    "list_embedded_scenes",
    "embedded_scene_text",
    "load_scene",
    "OUTPUT_FORMATS",
    "EXTRA_FIELDS",
    "NORMAL_MODELS",
    "DAMPING_MODELS",
    "TANGENTIAL_MODELS",
    "ROLLING_MODELS",
    "WALL_KINDS",
    "ARRANGEMENTS",
    "DECOMPOSITION_AXES",
    "MAX_LENGTH",
    "MAX_SPEED",
    "MAX_SPIN",
    "MAX_GRAVITY",
    "MAX_TIME",
    "MAX_WALL_TIME",
    "MIN_RADIUS",
    "MAX_STIFFNESS_REDUCTION",
    "MAX_COUNT",
    "MAX_SEED",
    "MAX_COEFFICIENT",
    "MAX_ENERGY_GROWTH",
    "MIN_DT_FRACTION",
]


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


@dataclass(frozen=True)
class ContactSettings:
    normal: str                  # "hertz" | "linear"
    damping: str                 # "restitution" | "paper" | "none"
    tangential: str              # "mindlin" | "none"
    rolling: str                 # "none" | "constant_torque" | "epsd"
    stiffness_reduction: float   # E and G of every material divided by this (>= 1)
    linear_stiffness: Optional[float] = None     # N/m, normal = "linear" only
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
class Wall:
    kind: str                    # "plane" | "rectangle"
    material: str
    point: Vec3 = (0.0, 0.0, 0.0)    # plane: a point on it
    normal: Vec3 = (0.0, 0.0, 1.0)   # plane: unit normal pointing to the particle side
    corner: Vec3 = (0.0, 0.0, 0.0)   # rectangle: one corner
    edge1: Vec3 = (0.0, 0.0, 0.0)    # rectangle: first edge vector from corner [m]
    edge2: Vec3 = (0.0, 0.0, 0.0)    # rectangle: second edge vector, perpendicular to edge1
    name: str = ""


@dataclass(frozen=True)
class ParticleBlock:
    material: str
    radius: float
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


@dataclass(frozen=True)
class Inlet:
    """A pour inlet: ``count`` spheres enter ``region`` at ``rate`` per second (pdem.engine.insertion)."""
    material: str = ""
    radius: float = 0.0                          # m
    count: int = 0                               # particles to insert in total (>= 1)
    rate: float = 0.0                            # particles per second (> 0)
    region_lo: Vec3 = (0.0, 0.0, 0.0)            # insertion box, inside the domain
    region_hi: Vec3 = (0.0, 0.0, 0.0)
    velocity: Vec3 = (0.0, 0.0, 0.0)             # initial velocity of every inserted particle
    seed: int = 0                                # numpy default_rng seed (>= 0)
    start: float = 0.0                           # s, when insertion begins (>= 0)
    interval: Optional[float] = None             # s between batches; None: derived


@dataclass(frozen=True)
class OutputSettings:
    interval: float              # simulated seconds between particle frames (> 0)
    diagnostics_every: int       # steps between diagnostics rows (>= 1)
    progress_every: float = 2.0  # wall seconds between progress lines
    formats: Tuple[str, ...] = ("xdmf",)          # frame formats, subset of OUTPUT_FORMATS
    extra_fields: Tuple[str, ...] = ()            # optional frame arrays, subset of EXTRA_FIELDS
    checkpoint_interval: Optional[float] = None   # simulated seconds between checkpoints


@dataclass(frozen=True)
class NeighborSettings:
    skin: Optional[float] = None     # m; None: 0.3 x largest radius


@dataclass(frozen=True)
class DecompositionSettings:
    axis: str = "auto"               # "auto" | "x" | "y" | "z"
    imbalance_threshold: float = 1.1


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


# --------------------------------------------------------------------------------------------
# Parser
# --------------------------------------------------------------------------------------------

_REQUIRED = object()   # sentinel: key has no default

_TOP_KEYS = ("simulation", "domain", "contact", "materials", "interactions", "walls",
             "particles", "output", "neighbor", "decomposition", "stability", "inlets")
_SIMULATION_KEYS = ("dt", "dt_fraction", "duration", "gravity", "max_impact_speed")
_DOMAIN_KEYS = ("lo", "hi")
_CONTACT_KEYS = ("normal", "damping", "tangential", "rolling", "stiffness_reduction",
                 "linear_stiffness", "collision_duration", "rolling_damping")
_MATERIAL_KEYS = ("density", "youngs_modulus", "shear_modulus", "poisson_ratio")
_INTERACTION_KEYS = ("materials", "restitution", "friction", "rolling_friction")
_PLANE_KEYS = ("kind", "point", "normal", "material", "name")
_RECTANGLE_KEYS = ("kind", "corner", "edge1", "edge2", "material", "name")
_EXPLICIT_KEYS = ("material", "radius", "positions", "velocities", "angular_velocities")
_GENERATED_KEYS = ("material", "radius", "count", "arrangement", "region", "seed", "velocity")
_REGION_KEYS = ("lo", "hi")
_INLET_KEYS = ("material", "radius", "count", "rate", "region", "velocity", "seed", "start",
               "interval")
_OUTPUT_KEYS = ("interval", "diagnostics_every", "progress_every", "formats", "extra_fields",
                "checkpoint_interval")
OUTPUT_FORMATS = ("xdmf", "vtu")
EXTRA_FIELDS = ("f", "rank")
_NEIGHBOR_KEYS = ("skin",)
_DECOMPOSITION_KEYS = ("axis", "imbalance_threshold")
_STABILITY_KEYS = ("max_overlap_ratio", "energy_growth", "max_dt_ratio",
                   "max_restitution_error", "max_energy_gain")

NORMAL_MODELS = ("hertz", "linear")
DAMPING_MODELS = ("restitution", "paper", "none")
TANGENTIAL_MODELS = ("mindlin", "none")
ROLLING_MODELS = ("none", "constant_torque", "epsd")
WALL_KINDS = ("plane", "rectangle")
ARRANGEMENTS = ("random", "lattice")
DECOMPOSITION_AXES = ("auto", "x", "y", "z")

_PERPENDICULAR_TOL = 1e-9


def _fmt(value: Any) -> str:
    """TOML-like rendering of a value for error messages."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_fmt(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{ " + ", ".join(f"{k} = {_fmt(v)}" for k, v in value.items()) + " }"
    return repr(value)


def _type_name(value: Any) -> str:
    if isinstance(value, bool):
        return "a boolean"
    if isinstance(value, int):
        return "an integer"
    if isinstance(value, float):
        return "a float"
    if isinstance(value, str):
        return "a string"
    if isinstance(value, list):
        return "an array"
    if isinstance(value, dict):
        return "a table"
    return type(value).__name__


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


# Range checks: (predicate, text appended after "must be").
def _gt(bound: float):
    return (lambda v: v > bound), f"> {bound:g}"


def _ge(bound: float):
    return (lambda v: v >= bound), f">= {bound:g}"


def _interval(lo: float, hi: float, lo_closed: bool, hi_closed: bool):
    def ok(v):
        return (v >= lo if lo_closed else v > lo) and (v <= hi if hi_closed else v < hi)
    text = f"in {'[' if lo_closed else '('}{lo:g}, {hi:g}{']' if hi_closed else ')'}"
    return ok, text


_POSITIVE = _gt(0.0)
_NON_NEGATIVE = _ge(0.0)

# Upper (and some lower) bounds on every number, far outside any granular scene but inside the
# range where pdem's arithmetic stays finite: squares and cubes of lengths, moduli and masses,
# step counts (duration / dt) and their conversion to integers. A scene outside them is refused
# with the key, the value and the range instead of failing later in a division or a conversion.
MAX_LENGTH = 1e6          # m: coordinates, vector components, radii, skin
MAX_SPEED = 1e3           # m/s: velocities, max_impact_speed
MAX_SPIN = 1e6            # rad/s: angular velocities
MAX_GRAVITY = 1e4         # m/s^2 per component (1000 g)
MAX_TIME = 1e6            # s: duration, intervals, start times
MAX_WALL_TIME = 1e9       # wall s between progress lines (1e9: none, as scripts/bench.py uses)
MIN_RADIUS = 1e-7         # m: 0.1 um
MIN_MODULUS, MAX_MODULUS = 1e3, 1e13        # Pa: soft gels to 10x diamond
MIN_DENSITY, MAX_DENSITY = 1.0, 1e5          # kg/m^3
MAX_STIFFNESS_REDUCTION = 1e6
MAX_COUNT = 10 ** 8       # particles per block or inlet
MAX_SEED = 2 ** 63 - 1    # stored as int64
MAX_COEFFICIENT = 100.0   # friction, rolling friction, stability tolerances
MAX_ENERGY_GROWTH = 1e12  # pdem.app.sweep measures unstable impacts with the monitor relaxed to it


MIN_DT_FRACTION = 1e-3     # below it a contact takes thousands of steps (see pdem.engine.startcheck)
_SEED = ((lambda v: 0 <= v <= MAX_SEED), f"in [0, {MAX_SEED}]")


def _up_to(hi: float):
    return _interval(0.0, hi, False, True)


def _count(hi: int):
    return (lambda v: 1 <= v <= hi), f"in [1, {hi}]"


class _Reader:
    """Typed, range-checked access to the parsed TOML, raising SceneError with key paths."""

    def __init__(self, file: str):
        self.file = file

    # -- errors ---------------------------------------------------------------------------
    def fail(self, path: str, message: str, value: Any = _REQUIRED) -> "SceneError":
        if value is _REQUIRED:
            return SceneError(f"{self.file}: {path}: {message}")
        return SceneError(f"{self.file}: {path} = {_fmt(value)}: {message}")

    # -- structure ------------------------------------------------------------------------
    def check_keys(self, table: dict, path: str, allowed: Tuple[str, ...], what: str = "") -> None:
        for key in table:
            if key not in allowed:
                where = f"{path}.{key}" if path else key
                section = f"in {what or '[' + path + ']'}" if path or what else "at the top level"
                raise SceneError(f"{self.file}: {where}: unknown key; allowed keys {section}: "
                                 + ", ".join(allowed))

    def table(self, parent: dict, key: str, path: str, required: bool) -> dict:
        if key not in parent:
            if required:
                raise self.fail(path, f"missing; required: a [{path}] table")
            return {}
        value = parent[key]
        if not isinstance(value, dict):
            raise self.fail(path, f"must be a table ([{path}]), not {_type_name(value)}", value)
        return value

    def table_array(self, parent: dict, key: str, required: bool) -> list:
        if key not in parent:
            if required:
                raise self.fail(key, f"missing; add at least one [[{key}]] table")
            return []
        value = parent[key]
        if not isinstance(value, list) or not all(isinstance(v, dict) for v in value):
            raise self.fail(key, f"must be an array of tables ([[{key}]]), not {_type_name(value)}",
                            value)
        if required and not value:
            raise self.fail(key, f"empty; add at least one [[{key}]] table")
        return value

    def _get(self, table: dict, key: str, path: str, default: Any, expects: str) -> Any:
        if key in table:
            return table[key]
        if default is _REQUIRED:
            raise self.fail(path, f"missing; required: {expects}")
        return default

    # -- scalars --------------------------------------------------------------------------
    def number(self, table: dict, key: str, path: str, default: Any = _REQUIRED,
               check=None, unit: str = "") -> Any:
        expects = "a number" + (f" {check[1]}" if check else "") + (f" [{unit}]" if unit else "")
        value = self._get(table, key, path, default, expects)
        if value is default and key not in table:
            return default
        if not _is_number(value):
            raise self.fail(path, f"must be {expects}, not {_type_name(value)}", value)
        try:
            value = float(value)
        except OverflowError:  # an integer beyond the float range
            value = math.inf
        if not math.isfinite(value):
            raise self.fail(path, "must be a finite number"
                            + (f" {check[1]}" if check else ""), table[key])
        if check is not None and not check[0](value):
            raise self.fail(path, f"must be {check[1]}" + (f" [{unit}]" if unit else ""),
                            table[key])
        return value

    def integer(self, table: dict, key: str, path: str, default: Any = _REQUIRED,
                check=None) -> Any:
        expects = "an integer" + (f" {check[1]}" if check else "")
        value = self._get(table, key, path, default, expects)
        if value is default and key not in table:
            return default
        if not isinstance(value, int) or isinstance(value, bool):
            raise self.fail(path, f"must be {expects}, not {_type_name(value)}", value)
        if check is not None and not check[0](value):
            raise self.fail(path, f"must be {check[1]}", value)
        return int(value)

    def string(self, table: dict, key: str, path: str, default: Any = _REQUIRED) -> Any:
        value = self._get(table, key, path, default, "a string")
        if value is default and key not in table:
            return default
        if not isinstance(value, str):
            raise self.fail(path, f"must be a string, not {_type_name(value)}", value)
        return value

    def choice(self, table: dict, key: str, path: str, allowed: Tuple[str, ...],
               default: Any = _REQUIRED) -> str:
        options = ", ".join(_fmt(a) for a in allowed)
        value = self._get(table, key, path, default, f"one of {options}")
        if not isinstance(value, str):
            raise self.fail(path, f"must be one of {options}, not {_type_name(value)}", value)
        if value not in allowed:
            raise self.fail(path, f"unknown value; allowed: {options}", value)
        return value

    # -- vectors --------------------------------------------------------------------------
    def _as_vec3(self, value: Any, path: str, shown: Any, limit: float = MAX_LENGTH,
                 unit: str = "m") -> Vec3:
        if (not isinstance(value, list) or len(value) != 3
                or not all(_is_number(v) for v in value)):
            if isinstance(value, list) and all(_is_number(v) for v in value):
                why = f"must be 3 numbers [x, y, z], got {len(value)}"
            else:
                why = "must be an array of 3 numbers [x, y, z]"
            raise self.fail(path, why, shown)
        try:
            vec = tuple(float(v) for v in value)
        except OverflowError:  # an integer beyond the float range
            vec = (math.inf,)
        if not all(math.isfinite(v) and abs(v) <= limit for v in vec):
            raise self.fail(path, f"must hold finite numbers in [-{limit:g}, {limit:g}] [{unit}]",
                            shown)
        return vec  # type: ignore[return-value]

    def vec3(self, table: dict, key: str, path: str, default: Any = _REQUIRED,
             limit: float = MAX_LENGTH, unit: str = "m") -> Any:
        value = self._get(table, key, path, default, "an array of 3 numbers [x, y, z]")
        if value is default and key not in table:
            return default
        return self._as_vec3(value, path, value, limit, unit)

    def vec3_list(self, table: dict, key: str, path: str, default: Any = _REQUIRED,
                  limit: float = MAX_LENGTH, unit: str = "m") -> Any:
        expects = "a non-empty array of 3-vectors [[x, y, z], ...]"
        value = self._get(table, key, path, default, expects)
        if value is default and key not in table:
            return default
        if not isinstance(value, list) or not value:
            raise self.fail(path, f"must be {expects}", value)
        return tuple(self._as_vec3(v, f"{path}[{i}]", v, limit, unit) for i, v in enumerate(value))


def _norm(v: Vec3) -> float:
    return math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])


def _dot(a: Vec3, b: Vec3) -> float:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _parse_simulation(r: _Reader, doc: dict) -> SimulationSettings:
    t = r.table(doc, "simulation", "simulation", required=True)
    r.check_keys(t, "simulation", _SIMULATION_KEYS)
    dt_raw = t.get("dt", "auto")
    if isinstance(dt_raw, str):
        if dt_raw != "auto":
            raise r.fail("simulation.dt", 'must be a number in (0, 1] [s] or "auto"', dt_raw)
        dt = None
    else:
        if not _is_number(dt_raw):
            raise r.fail("simulation.dt",
                         f'must be a number in (0, 1] [s] or "auto", not {_type_name(dt_raw)}', dt_raw)
        dt = r.number(t, "dt", "simulation.dt", check=_up_to(1.0), unit="s")
    return SimulationSettings(
        dt=dt,
        dt_fraction=r.number(t, "dt_fraction", "simulation.dt_fraction", 0.2,
                             _interval(MIN_DT_FRACTION, 1.0, True, True)),
        duration=r.number(t, "duration", "simulation.duration", check=_up_to(MAX_TIME), unit="s"),
        gravity=r.vec3(t, "gravity", "simulation.gravity", (0.0, 0.0, -9.81), MAX_GRAVITY,
                       "m/s^2"),
        max_impact_speed=r.number(t, "max_impact_speed", "simulation.max_impact_speed", 3.0,
                                  _interval(1e-3, MAX_SPEED, True, True), unit="m/s"),
    )


def _parse_domain(r: _Reader, doc: dict) -> Domain:
    t = r.table(doc, "domain", "domain", required=True)
    r.check_keys(t, "domain", _DOMAIN_KEYS)
    lo = r.vec3(t, "lo", "domain.lo")
    hi = r.vec3(t, "hi", "domain.hi")
    bad = [ax for ax, a, b in zip("xyz", lo, hi) if not a < b]
    if bad:
        raise r.fail("domain.hi", f"must be > domain.lo = {_fmt(list(lo))} on every axis "
                                  f"(fails on {', '.join(bad)})", list(hi))
    return Domain(lo=lo, hi=hi)


def _parse_contact(r: _Reader, doc: dict) -> ContactSettings:
    t = r.table(doc, "contact", "contact", required=False)
    r.check_keys(t, "contact", _CONTACT_KEYS)
    normal = r.choice(t, "normal", "contact.normal", NORMAL_MODELS, "hertz")
    damping = r.choice(t, "damping", "contact.damping", DAMPING_MODELS, "restitution")
    tangential = r.choice(t, "tangential", "contact.tangential", TANGENTIAL_MODELS, "mindlin")
    rolling = r.choice(t, "rolling", "contact.rolling", ROLLING_MODELS, "none")
    reduction = r.number(t, "stiffness_reduction", "contact.stiffness_reduction", 1.0,
                         _interval(1.0, MAX_STIFFNESS_REDUCTION, True, True))
    k = r.number(t, "linear_stiffness", "contact.linear_stiffness", None,
                 _interval(1e-6, 1e15, True, True), "N/m")
    tc = r.number(t, "collision_duration", "contact.collision_duration", None,
                  _interval(1e-12, 1.0, True, True), "s")
    if normal == "linear":
        if (k is None) == (tc is None):
            given = "both are given" if k is not None else "neither is given"
            raise r.fail("contact", 'normal = "linear" needs exactly one of linear_stiffness '
                                    f"(> 0 [N/m]) or collision_duration (> 0 [s]); {given}")
    else:
        for key in ("linear_stiffness", "collision_duration"):
            if key in t:
                raise r.fail(f"contact.{key}",
                             f'only allowed with normal = "linear" (normal is {_fmt(normal)})',
                             t[key])
    eta = r.number(t, "rolling_damping", "contact.rolling_damping", 0.3,
                   _interval(0.0, 1.0, True, True))
    if "rolling_damping" in t and rolling != "epsd":
        raise r.fail("contact.rolling_damping",
                     f'only used with rolling = "epsd" (rolling is {_fmt(rolling)})', t["rolling_damping"])
    return ContactSettings(normal=normal, damping=damping, tangential=tangential,
                           rolling=rolling, stiffness_reduction=reduction,
                           linear_stiffness=k, collision_duration=tc, rolling_damping=eta)


def _parse_materials(r: _Reader, doc: dict) -> Tuple[Material, ...]:
    t = r.table(doc, "materials", "materials", required=True)
    if not t:
        raise r.fail("materials", "empty; define at least one [materials.NAME] table")
    out = []
    for name, m in t.items():
        path = f"materials.{name}"
        if not isinstance(m, dict):
            raise r.fail(path, f"must be a table [materials.{name}] with keys "
                               + ", ".join(_MATERIAL_KEYS), m)
        r.check_keys(m, path, _MATERIAL_KEYS)
        rho = r.number(m, "density", f"{path}.density",
                       check=_interval(MIN_DENSITY, MAX_DENSITY, True, True), unit="kg/m^3")
        e = r.number(m, "youngs_modulus", f"{path}.youngs_modulus",
                     check=_interval(MIN_MODULUS, MAX_MODULUS, True, True), unit="Pa")
        nu = r.number(m, "poisson_ratio", f"{path}.poisson_ratio",
                      check=_interval(0.0, 0.5, True, False))
        g = r.number(m, "shear_modulus", f"{path}.shear_modulus", None,
                     _interval(MIN_MODULUS, MAX_MODULUS, True, True), "Pa")
        if g is None:
            g = e / (2.0 * (1.0 + nu))
        out.append(Material(name=name, density=rho, youngs_modulus=e, shear_modulus=g,
                            poisson_ratio=nu))
    return tuple(out)


def _material_ref(r: _Reader, table: dict, path: str, names: Tuple[str, ...]) -> str:
    name = r.string(table, "material", path)
    if name not in names:
        raise r.fail(path, "material not defined; defined materials: "
                     + ", ".join(_fmt(n) for n in names), name)
    return name


def _parse_interactions(r: _Reader, doc: dict, names: Tuple[str, ...]) -> Tuple[Interaction, ...]:
    entries = r.table_array(doc, "interactions", required=False)
    out = []
    seen: dict = {}
    for i, t in enumerate(entries):
        path = f"interactions[{i}]"
        r.check_keys(t, path, _INTERACTION_KEYS, what="[[interactions]]")
        pair = r._get(t, "materials", f"{path}.materials", _REQUIRED,
                      'two material names, e.g. ["alumina", "glass"]')
        if (not isinstance(pair, list) or len(pair) != 2
                or not all(isinstance(p, str) for p in pair)):
            raise r.fail(f"{path}.materials",
                         'must be an array of two material names, e.g. ["alumina", "glass"]',
                         pair)
        for p in pair:
            if p not in names:
                raise r.fail(f"{path}.materials", f"material {_fmt(p)} not defined; defined "
                             "materials: " + ", ".join(_fmt(n) for n in names), pair)
        key = tuple(sorted(pair))
        if key in seen:
            raise r.fail(f"{path}.materials", f"pair already given in interactions[{seen[key]}]; "
                                              "each material pair may appear only once", pair)
        seen[key] = i
        out.append(Interaction(
            materials=key,  # type: ignore[arg-type]
            restitution=r.number(t, "restitution", f"{path}.restitution",
                                 check=_interval(0.0, 1.0, True, True)),
            friction=r.number(t, "friction", f"{path}.friction",
                              check=_interval(0.0, MAX_COEFFICIENT, True, True)),
            rolling_friction=r.number(t, "rolling_friction", f"{path}.rolling_friction", 0.0,
                                      _interval(0.0, MAX_COEFFICIENT, True, True)),
        ))
    return tuple(out)


def _parse_walls(r: _Reader, doc: dict, names: Tuple[str, ...]) -> Tuple[Wall, ...]:
    entries = r.table_array(doc, "walls", required=False)
    out = []
    for i, t in enumerate(entries):
        path = f"walls[{i}]"
        kind = r.choice(t, "kind", f"{path}.kind", WALL_KINDS)
        r.check_keys(t, path, _PLANE_KEYS if kind == "plane" else _RECTANGLE_KEYS,
                     what=f'a [[walls]] table of kind = "{kind}"')
        material = _material_ref(r, t, f"{path}.material", names)
        name = r.string(t, "name", f"{path}.name", "")
        if kind == "plane":
            point = r.vec3(t, "point", f"{path}.point")
            normal = r.vec3(t, "normal", f"{path}.normal")
            length = _norm(normal)
            if not length > 0.0:
                raise r.fail(f"{path}.normal", "must have non-zero length", t["normal"])
            unit = tuple(c / length for c in normal)
            out.append(Wall(kind=kind, material=material, point=point, normal=unit,  # type: ignore
                            name=name))
        else:
            corner = r.vec3(t, "corner", f"{path}.corner")
            e1 = r.vec3(t, "edge1", f"{path}.edge1")
            e2 = r.vec3(t, "edge2", f"{path}.edge2")
            for key, e in (("edge1", e1), ("edge2", e2)):
                if not _norm(e) > 0.0:
                    raise r.fail(f"{path}.{key}", "must have non-zero length", t[key])
            cos = abs(_dot(e1, e2)) / (_norm(e1) * _norm(e2))
            if cos > _PERPENDICULAR_TOL:
                raise r.fail(f"{path}.edge2", f"must be perpendicular to edge1 = "
                             f"{_fmt(t['edge1'])} (|cos angle| = {cos:.3g} > "
                             f"{_PERPENDICULAR_TOL:g})", t["edge2"])
            out.append(Wall(kind=kind, material=material, corner=corner, edge1=e1, edge2=e2,
                            name=name))
    return tuple(out)


def _inside(p: Vec3, domain: Domain) -> bool:
    return all(lo < x < hi for x, lo, hi in zip(p, domain.lo, domain.hi))


def _parse_particles(r: _Reader, doc: dict, names: Tuple[str, ...],
                     domain: Domain, required: bool = True) -> Tuple[ParticleBlock, ...]:
    entries = r.table_array(doc, "particles", required=required)
    dom = f"domain lo = {_fmt(list(domain.lo))}, hi = {_fmt(list(domain.hi))}"
    out = []
    for i, t in enumerate(entries):
        path = f"particles[{i}]"
        explicit = "positions" in t
        generated = any(k in t for k in ("count", "arrangement", "region"))
        if explicit and generated:
            extra = [k for k in ("count", "arrangement", "region") if k in t]
            raise r.fail(path, "a block is either explicit (positions = [...]) or generated "
                               f"(count, arrangement, region), not both; it has positions and "
                               + ", ".join(extra))
        if not explicit and not generated:
            raise r.fail(path, "needs either positions = [[x, y, z], ...] (explicit particles) "
                               "or count, arrangement and region (a generated block)")
        if explicit:
            r.check_keys(t, path, _EXPLICIT_KEYS, what="an explicit [[particles]] block")
        else:
            r.check_keys(t, path, _GENERATED_KEYS, what="a generated [[particles]] block")
        material = _material_ref(r, t, f"{path}.material", names)
        radius = r.number(t, "radius", f"{path}.radius",
                          check=_interval(MIN_RADIUS, MAX_LENGTH, True, True), unit="m")
        if explicit:
            positions = r.vec3_list(t, "positions", f"{path}.positions")
            for j, p in enumerate(positions):
                if not _inside(p, domain):
                    raise r.fail(f"{path}.positions[{j}]",
                                 f"particle centre must lie strictly inside the {dom}", list(p))
            vel = {}
            for key, limit, unit in (("velocities", MAX_SPEED, "m/s"),
                                     ("angular_velocities", MAX_SPIN, "rad/s")):
                v = r.vec3_list(t, key, f"{path}.{key}", None, limit, unit)
                if v is not None and len(v) != len(positions):
                    raise r.fail(f"{path}.{key}", f"has {len(v)} entries; must have one per "
                                 f"position ({len(positions)})")
                vel[key] = v
            out.append(ParticleBlock(material=material, radius=radius, positions=positions,
                                     velocities=vel["velocities"],
                                     angular_velocities=vel["angular_velocities"]))
            continue
        count = r.integer(t, "count", f"{path}.count", check=_count(MAX_COUNT))
        arrangement = r.choice(t, "arrangement", f"{path}.arrangement", ARRANGEMENTS)
        lo, hi = _parse_region(r, t, path, domain, radius)
        seed = r.integer(t, "seed", f"{path}.seed", 0, _SEED)
        velocity = r.vec3(t, "velocity", f"{path}.velocity", (0.0, 0.0, 0.0), MAX_SPEED, "m/s")
        out.append(ParticleBlock(material=material, radius=radius, count=count,
                                 arrangement=arrangement, region_lo=lo, region_hi=hi, seed=seed,
                                 velocity=velocity))
    return tuple(out)


def _parse_region(r: _Reader, t: dict, path: str, domain: Domain, radius: float):
    """``region = { lo, hi }`` inside the domain, lo < hi, >= one diameter on every axis."""
    dom = f"domain lo = {_fmt(list(domain.lo))}, hi = {_fmt(list(domain.hi))}"
    if "region" not in t:
        raise r.fail(f"{path}.region", "missing; required: region = { lo = [x, y, z], "
                                       "hi = [x, y, z] } inside the domain")
    region = t["region"]
    if not isinstance(region, dict):
        raise r.fail(f"{path}.region", "must be a table { lo = [x, y, z], hi = [x, y, z] }",
                     region)
    r.check_keys(region, f"{path}.region", _REGION_KEYS, what="region")
    lo = r.vec3(region, "lo", f"{path}.region.lo")
    hi = r.vec3(region, "hi", f"{path}.region.hi")
    bad = [ax for ax, a, b in zip("xyz", lo, hi) if not a < b]
    if bad:
        raise r.fail(f"{path}.region.hi", f"must be > region.lo = {_fmt(list(lo))} on every "
                     f"axis (fails on {', '.join(bad)})", list(hi))
    for key, v in (("lo", lo), ("hi", hi)):
        if not all(dlo <= x <= dhi for x, dlo, dhi in zip(v, domain.lo, domain.hi)):
            raise r.fail(f"{path}.region.{key}", f"region must lie inside the {dom}", list(v))
    thin = [ax for ax, a, b in zip("xyz", lo, hi) if not b - a >= 2.0 * radius]
    if thin:
        raise r.fail(f"{path}.region", f"too small for spheres of radius {radius:g}: the "
                     f"extent must be >= one diameter ({2 * radius:g}) on every axis "
                     f"(fails on {', '.join(thin)})")
    return lo, hi


def _parse_inlets(r: _Reader, doc: dict, names: Tuple[str, ...],
                  domain: Domain) -> Tuple[Inlet, ...]:
    entries = r.table_array(doc, "inlets", required=False)
    out = []
    for i, t in enumerate(entries):
        path = f"inlets[{i}]"
        r.check_keys(t, path, _INLET_KEYS, what="[[inlets]]")
        material = _material_ref(r, t, f"{path}.material", names)
        radius = r.number(t, "radius", f"{path}.radius",
                          check=_interval(MIN_RADIUS, MAX_LENGTH, True, True), unit="m")
        count = r.integer(t, "count", f"{path}.count", check=_count(MAX_COUNT))
        rate = r.number(t, "rate", f"{path}.rate", check=_interval(1e-6, 1e9, True, True),
                        unit="particles/s")
        lo, hi = _parse_region(r, t, path, domain, radius)
        out.append(Inlet(
            material=material, radius=radius, count=count, rate=rate, region_lo=lo,
            region_hi=hi,
            velocity=r.vec3(t, "velocity", f"{path}.velocity", (0.0, 0.0, 0.0), MAX_SPEED,
                            "m/s"),
            seed=r.integer(t, "seed", f"{path}.seed", 0, _SEED),
            start=r.number(t, "start", f"{path}.start", 0.0,
                           _interval(0.0, MAX_TIME, True, True), unit="s"),
            interval=r.number(t, "interval", f"{path}.interval", None,
                              _interval(1e-9, MAX_TIME, True, True), unit="s")))
    return tuple(out)


def _check_pairs(r: _Reader, interactions: Tuple[Interaction, ...], walls: Tuple[Wall, ...],
                 particles: Tuple[ParticleBlock, ...], inlets: Tuple[Inlet, ...] = ()) -> None:
    """Every material pair that can touch needs an [[interactions]] entry."""
    have = {it.materials for it in interactions}
    first_block: dict = {}     # material -> label of the first block / inlet that uses it
    count: dict = {}
    for i, b in enumerate(particles):
        first_block.setdefault(b.material, f"particles[{i}]")
        n = len(b.positions) if b.positions is not None else b.count
        count[b.material] = count.get(b.material, 0) + n
    for i, inlet in enumerate(inlets):
        first_block.setdefault(inlet.material, f"inlets[{i}]")
        count[inlet.material] = count.get(inlet.material, 0) + inlet.count
    first_wall: dict = {}
    for i, w in enumerate(walls):
        first_wall.setdefault(w.material, i)
    pm = list(first_block)
    needed = []
    for a_i, a in enumerate(pm):
        for b in pm[a_i:]:
            if a == b and count[a] < 2:
                continue  # a single particle cannot touch one of its own material
            if a == b:
                why = (f"particle-particle: the scene has {count[a]} {_fmt(a)} particles, "
                       f"first in {first_block[a]}")
            else:
                why = (f"particle-particle: {first_block[a]} is {_fmt(a)}, "
                       f"{first_block[b]} is {_fmt(b)}")
            needed.append((tuple(sorted((a, b))), why))
    for a in pm:
        for w in first_wall:
            why = (f"particle-wall: {first_block[a]} is {_fmt(a)}, "
                   f"walls[{first_wall[w]}] is {_fmt(w)}")
            needed.append((tuple(sorted((a, w))), why))
    for pair, why in needed:
        if pair not in have:
            raise r.fail("interactions", f"no entry for the material pair {_fmt(list(pair))} "
                         f"({why}); every pair that can touch needs one [[interactions]] with "
                         f"materials = {_fmt(list(pair))}, restitution in [0, 1] and "
                         "friction >= 0")


def _parse_output(r: _Reader, doc: dict) -> OutputSettings:
    t = r.table(doc, "output", "output", required=True)
    r.check_keys(t, "output", _OUTPUT_KEYS)
    return OutputSettings(
        interval=r.number(t, "interval", "output.interval", check=_up_to(MAX_TIME), unit="s"),
        diagnostics_every=r.integer(t, "diagnostics_every", "output.diagnostics_every", 100,
                                    _count(10 ** 9)),
        progress_every=r.number(t, "progress_every", "output.progress_every", 2.0,
                                _up_to(MAX_WALL_TIME), unit="s"),
        formats=_choice_list(r, t, "formats", "output.formats", OUTPUT_FORMATS, ("xdmf",),
                             allow_empty=False),
        extra_fields=_choice_list(r, t, "extra_fields", "output.extra_fields", EXTRA_FIELDS, (),
                                  allow_empty=True),
        checkpoint_interval=r.number(t, "checkpoint_interval", "output.checkpoint_interval",
                                     None, _up_to(MAX_TIME), unit="s"),
    )


def _choice_list(r: _Reader, t: dict, key: str, path: str, allowed: Tuple[str, ...],
                 default: Tuple[str, ...], allow_empty: bool) -> Tuple[str, ...]:
    """An array of distinct strings from ``allowed`` (order kept)."""
    if key not in t:
        return default
    value = t[key]
    options = ", ".join(_fmt(a) for a in allowed)
    what = f"an array of distinct values from {options}" + ("" if allow_empty else
                                                             " (at least one)")
    if not isinstance(value, list):
        raise r.fail(path, f"must be {what}, not {_type_name(value)}", value)
    if not value and not allow_empty:
        raise r.fail(path, f"empty; must be {what}", value)
    seen = []
    for i, v in enumerate(value):
        if not isinstance(v, str):
            raise r.fail(f"{path}[{i}]", f"must be one of {options}, not {_type_name(v)}", v)
        if v not in allowed:
            raise r.fail(f"{path}[{i}]", f"unknown value; allowed: {options}", v)
        if v in seen:
            raise r.fail(path, f"lists {_fmt(v)} twice; must be {what}", value)
        seen.append(v)
    return tuple(seen)


def _parse_optional_sections(r: _Reader, doc: dict):
    t = r.table(doc, "neighbor", "neighbor", required=False)
    r.check_keys(t, "neighbor", _NEIGHBOR_KEYS)
    neighbor = NeighborSettings(skin=r.number(t, "skin", "neighbor.skin", None,
                                              _up_to(MAX_LENGTH), "m"))
    t = r.table(doc, "decomposition", "decomposition", required=False)
    r.check_keys(t, "decomposition", _DECOMPOSITION_KEYS)
    decomposition = DecompositionSettings(
        axis=r.choice(t, "axis", "decomposition.axis", DECOMPOSITION_AXES, "auto"),
        imbalance_threshold=r.number(t, "imbalance_threshold",
                                     "decomposition.imbalance_threshold", 1.1,
                                     _interval(1.0, MAX_COEFFICIENT, False, True)),
    )
    t = r.table(doc, "stability", "stability", required=False)
    r.check_keys(t, "stability", _STABILITY_KEYS)
    stability = StabilitySettings(
        max_overlap_ratio=r.number(t, "max_overlap_ratio", "stability.max_overlap_ratio", 0.05,
                                   _interval(0.0, 1.0, False, False)),
        energy_growth=r.number(t, "energy_growth", "stability.energy_growth", 0.05,
                               _up_to(MAX_ENERGY_GROWTH)),
        max_dt_ratio=r.number(t, "max_dt_ratio", "stability.max_dt_ratio", 3.0,
                              _up_to(MAX_COEFFICIENT)),
        max_restitution_error=r.number(t, "max_restitution_error",
                                       "stability.max_restitution_error", 0.1,
                                       _up_to(MAX_COEFFICIENT)),
        max_energy_gain=r.number(t, "max_energy_gain", "stability.max_energy_gain", 1e-3,
                                 _up_to(MAX_ENERGY_GROWTH)))
    return neighbor, decomposition, stability


def _description(text: str) -> str:
    """The scene's one-line description: its first line, if that is a ``#`` comment."""
    first = text.lstrip("\ufeff").split("\n", 1)[0].strip()
    return first.lstrip("#").strip() if first.startswith("#") else ""


def parse_scene(text: str, source: str = "<string>", name: str = "scene") -> Scene:
    """Parse and validate scene TOML ``text``; ``source`` is what error messages name."""
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise SceneError(f"{source}: invalid TOML: {err}") from None
    r = _Reader(source)
    r.check_keys(doc, "", _TOP_KEYS)
    simulation = _parse_simulation(r, doc)
    domain = _parse_domain(r, doc)
    contact = _parse_contact(r, doc)
    materials = _parse_materials(r, doc)
    names = tuple(m.name for m in materials)
    interactions = _parse_interactions(r, doc, names)
    walls = _parse_walls(r, doc, names)
    inlets = _parse_inlets(r, doc, names, domain)
    particles = _parse_particles(r, doc, names, domain, required=not inlets)
    _check_pairs(r, interactions, walls, particles, inlets)
    output = _parse_output(r, doc)
    neighbor, decomposition, stability = _parse_optional_sections(r, doc)
    return Scene(name=name, source=source, simulation=simulation, domain=domain,
                 contact=contact, materials=materials, interactions=interactions, walls=walls,
                 particles=particles, output=output, neighbor=neighbor,
                 decomposition=decomposition, stability=stability,
                 description=_description(text), inlets=inlets)


# --------------------------------------------------------------------------------------------
# Embedded scenes and loading
# --------------------------------------------------------------------------------------------

def _scene_dir():
    return resources.files("pdem.scene.embedded")


def _embedded_names() -> list:
    return sorted(p.name[:-5] for p in _scene_dir().iterdir()
                  if p.name.endswith(".toml") and p.is_file())


def list_embedded_scenes() -> list:
    """``[(name, description), ...]`` of the embedded scenes, sorted by name.

    The description is the scene file's first line when it is a ``# ...`` comment.
    """
    return [(n, _description(embedded_scene_text(n))) for n in _embedded_names()]


def embedded_scene_text(name: str) -> str:
    """The TOML text of embedded scene ``name`` (``pdem/scene/embedded/NAME.toml``)."""
    names = _embedded_names()
    if name not in names:
        raise SceneError(f"<embedded {name}>: no embedded scene of that name; embedded scenes: "
                         + ", ".join(names))
    return (_scene_dir() / f"{name}.toml").read_text(encoding="utf-8")


def load_scene(source: str) -> Scene:
    """Load and validate a scene from a TOML file path or an embedded scene name."""
    source = os.fspath(source)
    path = Path(source)
    if path.is_file():
        try:
            text = path.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as err:
            raise SceneError(f"{source}: cannot read scene file: {err}") from None
        return parse_scene(text, source=source, name=path.stem)
    if path.exists():
        raise SceneError(f"{source}: not a file; give a scene TOML file or an embedded scene name")
    names = _embedded_names()
    if source in names:
        return parse_scene(embedded_scene_text(source), source=f"<embedded {source}>",
                           name=source)
    raise SceneError(f"{source}: no such scene file, and no embedded scene of that name; "
                     "embedded scenes: " + ", ".join(names))
