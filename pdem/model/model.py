"""The scene resolved once: what the engine, its start-up check and the analyses read instead
of re-deriving it from the raw :class:`pdem.scene.Scene`.

:class:`Model` holds the contact model (pair table, sub-model ids) and the kernel table, the
material index and densities, the walls, gravity, the domain, the rotation and history flags,
the decomposition axis and the pile axes. What also depends on the particles present (the
time-step report, the skin and ghost width) is resolved by :meth:`Model.time_step` and
:meth:`Model.neighbour_widths` from the particle arrays, once per simulation, and the grid of
bricks, which also depends on the rank count, by :meth:`Model.decomposition_grid`."""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from decomposition import choose_grid

from pdem.core.materials import material_index
from pdem.core.timestep import TimeStepReport, choose_time_step, compute_limits
from pdem.core.walls import SIDE_BOTH, WALL_CYLINDER, WALL_RECTANGLE, WallSet
from pdem.model.contact import ContactModel
from pdem.scene import Scene, SceneError
from pdem.scene.meshes import scene_meshes

AXES = {"x": 0, "y": 1, "z": 2}


def longest_axis(extent, candidates) -> int:
    """The candidate axis of largest ``extent`` (the lowest index among equals)."""
    return max(candidates, key=lambda k: (extent[k], -k))


def pile_axes(gravity, lo, hi) -> tuple[int, int]:
    """(up, long): up = the axis against gravity (the largest |g| component; z without gravity),
    long = the longer horizontal extent of the domain ``lo``..``hi`` [m]."""
    g = np.asarray(gravity, float)
    up = int(np.argmax(np.abs(g))) if np.any(g) else 2
    extent = np.asarray(hi, float) - np.asarray(lo, float)
    return up, longest_axis(extent, [k for k in range(3) if k != up])


def normal_to_gravity(gravity) -> list[int]:
    """The axes normal to gravity (all three without gravity, or when none is normal to it)."""
    g = np.abs(np.asarray(gravity, float))
    candidates = [k for k in range(3) if g[k] <= 1e-12 * max(g.max(), 1e-300)] if g.max() > 0 else [0, 1, 2]
    return candidates or [0, 1, 2]


def decomposition_axis(choice: str, gravity, lo, hi) -> int:
    """The slab axis: ``choice`` ("x", "y", "z"), or for "auto" the longest domain axis normal
    to gravity (any axis without gravity, or when none is normal to it)."""
    if choice != "auto":
        return AXES[choice]
    extent = np.asarray(hi, float) - np.asarray(lo, float)
    return longest_axis(extent, normal_to_gravity(gravity))


def rayleigh_time(scene, reduction: float) -> float:
    """t_Rayleigh [s] of the scene's particle blocks with E and G divided by ``reduction``."""
    scaled = dataclasses.replace(scene, contact=dataclasses.replace(
        scene.contact, stiffness_reduction=float(reduction)))
    index = material_index(scene)
    # a block with a radius distribution counts as its smallest and largest radius
    kinds = {(index[b.material], float(r)) for b in scene.particles for r in b.radius_range}
    particles = {"material": np.array([k[0] for k in kinds], np.int32),
                 "radius": np.array([k[1] for k in kinds], float)}
    t_r, _, _ = compute_limits(scaled, particles)
    return t_r


@dataclass
class Model:
    """A scene resolved for the engine (see the module docstring). Build with :meth:`from_scene`."""
    scene: Scene
    contact: ContactModel
    params: np.ndarray           # (n_mat, n_mat, N_PARAMS) kernel table, 0 for pairs that never touch
    mat_index: dict
    densities: np.ndarray        # (n_mat,) [kg/m^3]
    walls: WallSet
    gravity: np.ndarray          # (3,) [m/s^2]
    domain_lo: np.ndarray        # (3,) [m]
    domain_hi: np.ndarray        # (3,) [m]
    axis: int                    # slab axis of the decomposition (when slabs are asked for)
    up_axis: int
    long_axis: int
    periodic: tuple = (False, False, False)   # axes that wrap round ([domain] periodic)

    @classmethod
    def from_scene(cls, scene) -> "Model":
        contact = ContactModel.from_scene(scene)
        index = material_index(scene)
        gravity = np.asarray(scene.simulation.gravity, float)
        lo = np.asarray(scene.domain.lo, float)
        hi = np.asarray(scene.domain.hi, float)
        up, long_ = pile_axes(scene.simulation.gravity, scene.domain.lo, scene.domain.hi)
        return cls(scene=scene, contact=contact, params=contact.kernel_params(), mat_index=index,
                   densities=np.array([m.density for m in scene.materials]),
                   walls=WallSet.from_scene(scene, index, scene_meshes(scene)),
                   gravity=gravity, domain_lo=lo,
                   domain_hi=hi,
                   axis=decomposition_axis(scene.decomposition.axis, gravity, lo, hi),
                   up_axis=up, long_axis=long_, periodic=tuple(scene.domain.periodic))

    @property
    def is_periodic(self) -> bool:
        """Whether some axis wraps round."""
        return any(self.periodic)

    def check_periodic(self, ghost_width: float) -> None:
        """Raise SceneError unless the domain is longer than twice ``ghost_width`` [m] along
        every periodic axis: a pair within reach both directly and across the boundary would
        be listed twice (and a rank's ghost layer would hold a row twice)."""
        for a, name in enumerate("xyz"):
            length = float(self.domain_hi[a] - self.domain_lo[a])
            if self.periodic[a] and not length > 2.0 * ghost_width:
                raise SceneError(
                    f"{self.scene.source}: domain.periodic: the domain is {length:.6g} m long "
                    f"along {name}, which is periodic; it must be longer than twice the ghost "
                    f"width, 2 x {ghost_width:.6g} m (the ghost width is 2 x the largest "
                    "radius + the skin); make the domain longer along "
                    f"{name}, or make {name} non-periodic")

    @property
    def rotation(self) -> bool:
        """Whether angular velocity is integrated (some sub-model makes torque)."""
        return self.contact.rotation

    @property
    def with_history(self) -> bool:
        """Whether contacts carry a history (springs)."""
        return self.contact.history_width > 0

    @property
    def has_meshes(self) -> bool:
        """Whether some wall is a mesh (pdem.core.mesh_walls)."""
        return self.walls.has_meshes

    @property
    def has_rectangles(self) -> bool:
        """Whether any wall is two-sided and thin, so that a step can carry a centre across it
        unseen: a rectangle (plate) or a cylinder with side "both" (tube)."""
        tube = (self.walls.kind == WALL_CYLINDER) & (self.walls.side == SIDE_BOTH)
        return bool(np.any(self.walls.kind == WALL_RECTANGLE) or np.any(tube))

    def time_step(self, particles: dict, dt: float | None = None) -> TimeStepReport:
        """The time step and its limits for ``particles`` (arrays ``material``, ``radius``) and
        the scene's inlets; ``dt`` overrides the scene's choice (pdem.core.timestep)."""
        return choose_time_step(self.scene, particles, dt, self.contact.linear_stiffness)

    def neighbour_widths(self, radius: np.ndarray) -> tuple[float, float]:
        """(skin, ghost width) [m]: the largest sphere present (``radius``) or yet to be poured
        (the largest radius an inlet's distribution allows) sets both; the skin is the
        scene's, else 0.3 R_max (never 0)."""
        radii = [float(radius.max())] if len(radius) else []
        radii += [i.radius_range[1] for i in self.scene.inlets]
        r_max = max(radii, default=0.0)
        skin = self.scene.neighbor.skin if self.scene.neighbor.skin is not None else 0.3 * r_max
        skin = float(skin) if skin > 0 else 1e-6
        return skin, 2.0 * r_max + skin

    def decomposition_grid(self, size: int, ghost_width: float) -> tuple[int, int, int]:
        """Bricks along x, y, z for ``size`` ranks: ``[decomposition] grid`` (its product must
        be ``size``, else a SceneError), slabs along ``axis`` when the scene names one, else
        the grid of the smallest ghost surface whose bricks are >= ``ghost_width`` [m] wide
        (decomposition.choose_grid), cutting only axes normal to gravity while such a grid
        exists: a settling bed fills the box unevenly along gravity, so cuts normal to it
        would have to follow the bed."""
        d = self.scene.decomposition
        if d.grid is not None:
            if math.prod(d.grid) != size:
                text = "[" + ", ".join(str(p) for p in d.grid) + "]"
                raise SceneError(
                    f"{self.scene.source}: decomposition.grid = {text}: px * py * pz = "
                    f"{math.prod(d.grid)}, but the run has {size} rank(s); allowed: 3 integers "
                    f">= 1 whose product is {size}, or no grid (chosen from the box)")
            return tuple(d.grid)
        if d.axis != "auto":
            return tuple(size if k == self.axis else 1 for k in range(3))
        return choose_grid(self.domain_lo, self.domain_hi, size, ghost_width,
                           normal_to_gravity(self.gravity))

    def smallest_radius(self, radius: np.ndarray) -> float:
        """The smallest sphere present (``radius``) or yet to be poured [m] (0 if none)."""
        radii_min = [float(radius.min())] if len(radius) else []
        return min(radii_min + [i.radius_range[0] for i in self.scene.inlets], default=0.0)
