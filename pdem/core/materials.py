"""Material mixing rules and the per-pair contact parameters (paper Eq. 4-9).

Equivalent properties follow Johnson (1985, *Contact Mechanics*, ch. 4 and 7) as restated by
Gemeli, Casarin & Trentin (2023, Eq. 7-9):

    1/R* = 1/R_i + 1/R_j            M* = m_i m_j / (m_i + m_j)
    1/E* = (1 - nu_i^2)/E_i + (1 - nu_j^2)/E_j
    1/G* = (2 - nu_i)/G_i + (2 - nu_j)/G_j

A flat wall is the limit R_j -> inf, m_j -> inf, so R* = R_i and M* = m_i.
"""
from __future__ import annotations

import math
from dataclasses import dataclass


def effective_youngs_modulus(E_i: float, nu_i: float, E_j: float, nu_j: float) -> float:
    """E* [Pa] from 1/E* = (1-nu_i^2)/E_i + (1-nu_j^2)/E_j (Johnson 1985, Eq. 4.22)."""
    return 1.0 / ((1.0 - nu_i * nu_i) / E_i + (1.0 - nu_j * nu_j) / E_j)


def effective_shear_modulus(G_i: float, nu_i: float, G_j: float, nu_j: float) -> float:
    """G* [Pa] from 1/G* = (2-nu_i)/G_i + (2-nu_j)/G_j (Mindlin 1949; paper Eq. 9)."""
    return 1.0 / ((2.0 - nu_i) / G_i + (2.0 - nu_j) / G_j)


def effective_radius(R_i: float, R_j: float) -> float:
    """R* [m] from 1/R* = 1/R_i + 1/R_j; R_j = inf (a wall) gives R_i."""
    if math.isinf(R_j):
        return R_i
    return R_i * R_j / (R_i + R_j)


def effective_mass(m_i: float, m_j: float) -> float:
    """M* [kg] = m_i m_j / (m_i + m_j); m_j = inf (a wall) gives m_i."""
    if math.isinf(m_j):
        return m_i
    return m_i * m_j / (m_i + m_j)


def sphere_mass(density: float, radius: float) -> float:
    """m = 4/3 pi R^3 rho [kg]."""
    return 4.0 / 3.0 * math.pi * radius ** 3 * density


def hertz_normal_stiffness(E_eff: float, R_eff: float, overlap: float) -> float:
    """Secant Hertz stiffness Kn = 4/3 E* sqrt(R* delta_n) [N/m] (paper Eq. 4; Johnson 1985 Eq. 4.23).

    The elastic normal force is then Fn = Kn delta_n = 4/3 E* sqrt(R*) delta_n^(3/2).
    """
    return 4.0 / 3.0 * E_eff * math.sqrt(R_eff * overlap)


def mindlin_tangential_stiffness(G_eff: float, R_eff: float, overlap: float) -> float:
    """Mindlin's tangential stiffness Kt = 8 G* sqrt(R* delta_n) [N/m] (paper Eq. 5, with the normal
    overlap as in Mindlin 1949 and the paper's own Table 2; the paper prints delta_t)."""
    return 8.0 * G_eff * math.sqrt(R_eff * overlap)


@dataclass(frozen=True)
class ScaledMaterial:
    """A material after the scene's stiffness reduction (E and G divided by the factor)."""

    name: str
    density: float
    youngs_modulus: float
    shear_modulus: float
    poisson_ratio: float


def scaled_materials(scene) -> list[ScaledMaterial]:
    """The scene's materials, in declaration order, with E and G divided by stiffness_reduction."""
    f = scene.contact.stiffness_reduction
    return [
        ScaledMaterial(m.name, m.density, m.youngs_modulus / f, m.shear_modulus / f, m.poisson_ratio)
        for m in scene.materials
    ]


def pair_moduli(a: ScaledMaterial, b: ScaledMaterial) -> tuple[float, float]:
    """(E*, G*) [Pa] of a material pair."""
    return (
        effective_youngs_modulus(a.youngs_modulus, a.poisson_ratio, b.youngs_modulus, b.poisson_ratio),
        effective_shear_modulus(a.shear_modulus, a.poisson_ratio, b.shear_modulus, b.poisson_ratio),
    )


def interaction_lookup(scene) -> dict[tuple[str, str], object]:
    """Map sorted (material, material) -> Interaction."""
    return {tuple(sorted(i.materials)): i for i in scene.interactions}


def material_index(scene) -> dict[str, int]:
    """Material name -> index in declaration order (the particle ``material`` array uses these)."""
    return {m.name: k for k, m in enumerate(scene.materials)}

