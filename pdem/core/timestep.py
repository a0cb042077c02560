"""Time-step limits (paper Eq. 10-11) and the choice of dt.

Three limits, as STAR-CCM+ and LIGGGHTS check them:

- Rayleigh: t_R = pi R / V_R with V_R = (0.87 + 1.12 nu)/(1 + nu) sqrt(G / rho) (paper Eq. 10-11;
  the Rayleigh-wave speed approximation of Graff 1975 / Viktorov 1967). Taken over every particle
  material and radius present (initial particles and those ``[[inlets]]`` will insert); the
  smallest wins, so in a size distribution the smallest radius it allows sets it (t_R is
  proportional to R; Li, Xu & Thornton 2005, Powder Technol. 160:219-228, take the critical
  step of a polydisperse assembly from its smallest particle in the same way).
- Hertz impact duration of an elastic head-on impact at the scene's maximum impact speed v:
  t_H = 2.87 (M*^2 / (R* E*^2 v))^(1/5) (Johnson 1985, Eq. 11.24, as used by LIGGGHTS
  ``fix check/timestep/gran``), over every particle-particle and particle-wall pair that can occur.
  For the linear normal model it is the half period pi sqrt(M*/Kn). For walton_braun (loading
  stiffness K1, unloading K2 = K1 / e^2) it is the half period of the stiffer, unloading
  spring, pi sqrt(M*/K2) = e pi sqrt(M*/K1): the contact itself lasts
  pi/2 (sqrt(M*/K1) + sqrt(M*/K2)) (a quarter period on each branch, Walton & Braun 1986), but
  its unloading quarter is resolved only as finely as an elastic contact of stiffness K2, and
  velocity Verlet is stable only for dt < 2 sqrt(M*/K2) on it.
- Geometric: the time a particle at the maximum impact speed needs to travel its own (smallest)
  radius, t_G = R_min / v. A step of dt moves it dt/t_G radii.

``dt = "auto"`` takes ``dt_fraction`` times the smallest limit. A given dt is reported as a
fraction of each; above the Rayleigh limit a warning is issued (the paper's reduced case runs at
about 1.9 t_R).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from pdem.core.materials import (effective_mass, effective_radius, pair_moduli, scaled_materials,
                        sphere_mass, material_index, interaction_lookup)


def rayleigh_time(radius: float, shear_modulus: float, density: float, poisson_ratio: float) -> float:
    """t_R = pi R / V_R [s], V_R = (0.87 + 1.12 nu)/(1 + nu) sqrt(G/rho) (paper Eq. 10-11)."""
    v_r = (0.87 + 1.12 * poisson_ratio) / (1.0 + poisson_ratio) * math.sqrt(shear_modulus / density)
    return math.pi * radius / v_r


def hertz_duration(M_eff: float, R_eff: float, E_eff: float, speed: float) -> float:
    """t_H = 2.87 (M*^2 / (R* E*^2 v))^(1/5) [s]: duration of an elastic Hertz impact at approach
    speed v (Johnson 1985, Eq. 11.24)."""
    return 2.87 * (M_eff * M_eff / (R_eff * E_eff * E_eff * speed)) ** 0.2


def linear_duration(M_eff: float, k: float) -> float:
    """t_c = pi sqrt(M*/k) [s]: half period of an undamped linear spring contact."""
    return math.pi * math.sqrt(M_eff / k)


def walton_braun_duration(M_eff: float, k_load: float, restitution: float) -> float:
    """pi sqrt(M*/K2) [s] with K2 = k_load / e^2: the shorter of walton_braun's two branch
    durations (loading pi sqrt(M*/K1), unloading pi sqrt(M*/K2); see the module docstring)."""
    return min(linear_duration(M_eff, k_load),
               linear_duration(M_eff, k_load / (restitution * restitution)))


@dataclass(frozen=True)
class TimeStepReport:
    rayleigh: float
    hertz: float
    geometric: float
    dt: float
    auto: bool
    fraction: float          # dt_fraction used when auto

    @property
    def limits(self) -> dict[str, float]:
        return {"rayleigh": self.rayleigh, "hertz": self.hertz, "geometric": self.geometric}

    @property
    def smallest(self) -> tuple[str, float]:
        name = min(self.limits, key=self.limits.get)
        return name, self.limits[name]

    def ratios(self) -> dict[str, float]:
        return {k: self.dt / v for k, v in self.limits.items()}

    def warnings(self) -> list[str]:
        out = []
        if self.dt > self.rayleigh:
            out.append(f"dt = {self.dt:.3g} s is {self.dt / self.rayleigh:.2f} x the Rayleigh limit "
                       f"{self.rayleigh:.3g} s: expect few steps per contact; check the stability "
                       "monitor (max kinetic energy) and the overlap ratio")
        if self.dt > 0.2 * self.hertz:
            out.append(f"dt = {self.dt:.3g} s resolves an impact at max_impact_speed with only "
                       f"{self.hertz / self.dt:.1f} steps (Hertz duration {self.hertz:.3g} s)")
        return out


def particle_kinds(scene, particles, extra_kinds=None) -> list[tuple[int, float]]:
    """Distinct (material index, radius) present among the particles, plus those that inlets
    will insert (``scene.inlets``) and ``extra_kinds`` (an iterable of (material index or
    name, radius)), sorted. A block or inlet with a radius distribution adds the smallest and
    the largest radius it can create (``radius_range``), so that the limits follow the
    distribution's bounds, not the radii one sample happened to draw."""
    import numpy as np
    index = {m.name: k for k, m in enumerate(scene.materials)}
    extra = [(index[m.material], float(r)) for m in scene.inlets for r in m.radius_range]
    extra += [(index[b.material], float(r)) for b in scene.particles
              if getattr(b, "radius_distribution", None) is not None for r in b.radius_range]
    extra += [(index[m] if isinstance(m, str) else int(m), float(r))
              for m, r in (extra_kinds or ())]
    mats = np.asarray(particles["material"]).astype(float) if len(particles["radius"]) else np.zeros(0)
    rads = np.asarray(particles["radius"], float) if len(particles["radius"]) else np.zeros(0)
    if extra:
        mats = np.concatenate([mats, np.array([float(m) for m, _ in extra])])
        rads = np.concatenate([rads, np.array([r for _, r in extra])])
    if len(rads) == 0:
        return []
    pairs = np.unique(np.stack([mats, rads], axis=1), axis=0)
    return [(int(m), float(r)) for m, r in pairs]


def compute_limits(scene, particles, linear_stiffness=None,
                   extra_kinds=None) -> tuple[float, float, float]:
    """(t_Rayleigh, t_Hertz, t_geometric) [s] over every particle kind and contact pair present
    or to come (inlets, ``extra_kinds``: see :func:`particle_kinds`).

    ``linear_stiffness(mat_i, mat_j, M_eff)`` gives Kn for the linear normal model (K1 for
    walton_braun)."""
    mats = scaled_materials(scene)
    kinds = particle_kinds(scene, particles, extra_kinds)
    v = scene.simulation.max_impact_speed
    if not kinds:
        return math.inf, math.inf, math.inf
    t_r = min(rayleigh_time(r, mats[m].shear_modulus, mats[m].density, mats[m].poisson_ratio)
              for m, r in kinds)
    inter = interaction_lookup(scene)
    index = material_index(scene)
    t_h = math.inf

    def duration(mi, mj, R_eff, M_eff, it):
        if scene.contact.normal == "linear":
            return linear_duration(M_eff, linear_stiffness(mi, mj, M_eff))
        if scene.contact.normal == "walton_braun":
            if it is None:          # a pair that never touches
                return math.inf
            return walton_braun_duration(M_eff, linear_stiffness(mi, mj, M_eff), it.restitution)
        E_eff, _ = pair_moduli(mats[mi], mats[mj])
        return hertz_duration(M_eff, R_eff, E_eff, v)

    for a, (mi, ri) in enumerate(kinds):
        m_i = sphere_mass(mats[mi].density, ri)
        for mj, rj in kinds[a:]:
            it = inter.get(tuple(sorted((mats[mi].name, mats[mj].name))))
            if it is None:
                continue
            m_j = sphere_mass(mats[mj].density, rj)
            t_h = min(t_h, duration(mi, mj, effective_radius(ri, rj), effective_mass(m_i, m_j),
                                    it))
        for wall in scene.walls:
            mj = index[wall.material]
            t_h = min(t_h, duration(mi, mj, ri, m_i,
                                    inter.get(tuple(sorted((mats[mi].name, mats[mj].name))))))
    t_g = min(r for _, r in kinds) / v
    return t_r, t_h, t_g


def choose_time_step(scene, particles, override_dt=None, linear_stiffness=None,
                     extra_kinds=None) -> TimeStepReport:
    """Resolve dt: ``override_dt`` (command line), else the scene's dt, else auto. The limits
    cover the particles given, the scene's inlets and ``extra_kinds``."""
    t_r, t_h, t_g = compute_limits(scene, particles, linear_stiffness, extra_kinds)
    dt = override_dt if override_dt is not None else scene.simulation.dt
    frac = scene.simulation.dt_fraction
    auto = dt is None
    if auto:
        smallest = min(t_r, t_h, t_g)
        if math.isinf(smallest):
            raise ValueError("dt = \"auto\" needs at least one particle to derive a time step; "
                             "give simulation.dt explicitly")
        dt = frac * smallest
    return TimeStepReport(t_r, t_h, t_g, float(dt), auto, frac)
