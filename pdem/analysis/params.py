"""The calibration table: per contact pair E*, G*, R*, M*, stiffnesses and damping at a reference
overlap, and the time-step limits (reproduces Tables 2 and 3 of Gemeli, Casarin & Trentin 2023).
"""
from __future__ import annotations

import math

from pdem.core import damping as damping_models
from pdem.model.contact import ContactModel
from pdem.core.materials import (effective_mass, effective_radius, hertz_normal_stiffness,
                        interaction_lookup, mindlin_tangential_stiffness, pair_moduli,
                        scaled_materials, sphere_mass)
from pdem.core.timestep import choose_time_step, particle_kinds


def calibration_table(scene, particles, reference_overlap_ratio=1e-3, override_dt=None) -> dict:
    """All rows of the table as plain data (JSON-ready).

    reference_overlap_ratio: delta_ref / R of the smaller particle of the pair (paper: 0.1 %)."""
    model = ContactModel.from_scene(scene)
    mats = scaled_materials(scene)
    inter = interaction_lookup(scene)
    kinds = particle_kinds(scene, particles)
    rows = []

    def row(kind, mi, ri, mj_name, E_eff, G_eff, R_eff, M_eff, it, rmin):
        delta = reference_overlap_ratio * rmin
        if scene.contact.normal == "hertz":
            kn = hertz_normal_stiffness(E_eff, R_eff, delta)
        else:
            mj = [m.name for m in mats].index(mj_name)
            kn = model.linear_stiffness(mi, mj, M_eff)
        kt = mindlin_tangential_stiffness(G_eff, R_eff, delta) if scene.contact.tangential != "none" else 0.0
        zeta = damping_models.damping_ratio(scene.contact.damping, scene.contact.normal, it.restitution)
        extra = {}
        if scene.contact.normal == "walton_braun":
            # Kn is the loading stiffness K1; the unloading one is K1 / e^2 (pdem.core.contact)
            mj = [m.name for m in mats].index(mj_name)
            extra["Kn_unload"] = model.unloading_stiffness(mi, mj)
        return extra | {
            "pair": kind, "materials": [mats[mi].name, mj_name], "radius": ri,
            "E_eff": E_eff, "G_eff": G_eff, "R_eff": R_eff, "M_eff": M_eff,
            "reference_overlap": delta, "Kn": kn, "Kt": kt,
            "restitution": it.restitution, "friction": it.friction, "damping_ratio": zeta,
            "Nn": 2.0 * zeta * math.sqrt(kn * M_eff),
            "Nt": 2.0 * zeta * math.sqrt(kt * M_eff) if kt > 0 else 0.0,
        }

    for a, (mi, ri) in enumerate(kinds):
        m_i = sphere_mass(mats[mi].density, ri)
        for mj, rj in kinds[a:]:
            key = tuple(sorted((mats[mi].name, mats[mj].name)))
            if key not in inter:
                continue
            E_eff, G_eff = pair_moduli(mats[mi], mats[mj])
            m_j = sphere_mass(mats[mj].density, rj)
            rows.append(row("particle-particle", mi, ri, mats[mj].name, E_eff, G_eff,
                            effective_radius(ri, rj), effective_mass(m_i, m_j), inter[key],
                            min(ri, rj)))
        seen = set()
        for wall in scene.walls:
            if wall.material in seen:
                continue
            seen.add(wall.material)
            wm = [m.name for m in mats].index(wall.material)
            key = tuple(sorted((mats[mi].name, wall.material)))
            if key not in inter:
                continue
            E_eff, G_eff = pair_moduli(mats[mi], mats[wm])
            rows.append(row("particle-wall", mi, ri, wall.material, E_eff, G_eff, ri, m_i,
                            inter[key], ri))
    ts = choose_time_step(scene, particles, override_dt, model.linear_stiffness)
    return {
        "scene": scene.name,
        "contact": {"normal": scene.contact.normal, "damping": scene.contact.damping,
                    "tangential": scene.contact.tangential, "rolling": scene.contact.rolling,
                    "stiffness_reduction": scene.contact.stiffness_reduction},
        "materials": [{"name": m.name, "density": m.density, "youngs_modulus": m.youngs_modulus,
                       "shear_modulus": m.shear_modulus, "poisson_ratio": m.poisson_ratio}
                      for m in mats],
        "pairs": rows,
        "time_step": {"rayleigh": ts.rayleigh, "hertz": ts.hertz, "geometric": ts.geometric,
                      "max_impact_speed": scene.simulation.max_impact_speed,
                      "dt": ts.dt, "auto": ts.auto, "dt_fraction": ts.fraction if ts.auto else None,
                      "ratios": ts.ratios(), "warnings": ts.warnings()},
    }


def format_table(table: dict) -> str:
    """Human-readable calibration table."""
    c = table["contact"]
    lines = [f"scene {table['scene']}: normal {c['normal']}, damping {c['damping']}, "
             f"tangential {c['tangential']}, stiffness reduction {c['stiffness_reduction']:g} "
             "(E and G below are after the reduction)", "", "materials:"]
    for m in table["materials"]:
        lines.append(f"  {m['name']:<12s} rho {m['density']:8.1f} kg/m^3  E {m['youngs_modulus']:.3e} Pa  "
                     f"G {m['shear_modulus']:.3e} Pa  nu {m['poisson_ratio']:.3f}")
    lines += ["", "contact pairs (stiffness and damping at the reference overlap):"]
    hdr = (f"  {'pair':<18s} {'materials':<20s} {'R [m]':>9s} {'E* [Pa]':>10s} {'G* [Pa]':>10s} "
           f"{'R* [m]':>9s} {'M* [kg]':>9s} {'delta [m]':>9s} {'Kn [N/m]':>10s} {'Kt [N/m]':>10s} "
           f"{'e':>5s} {'zeta':>7s} {'Nn [Ns/m]':>10s} {'Nt [Ns/m]':>10s} {'mu':>6s}")
    lines.append(hdr)
    for r in table["pairs"]:
        lines.append(
            f"  {r['pair']:<18s} {'-'.join(r['materials']):<20s} {r['radius']:9.3e} {r['E_eff']:10.3e} "
            f"{r['G_eff']:10.3e} {r['R_eff']:9.3e} {r['M_eff']:9.3e} {r['reference_overlap']:9.2e} "
            f"{r['Kn']:10.3e} {r['Kt']:10.3e} {r['restitution']:5.2f} {r['damping_ratio']:7.4f} "
            f"{r['Nn']:10.3e} {r['Nt']:10.3e} {r['friction']:6.3f}")
    if c["normal"] == "walton_braun":
        unload = {"-".join(r["materials"]): r["Kn_unload"] for r in table["pairs"]}
        lines.append("  walton_braun: Kn is the loading stiffness K1; the unloading one, K1 / e^2: "
                     + ", ".join(f"{k} {v:.3e} N/m" for k, v in unload.items()))
    t = table["time_step"]
    lines += ["", "time step:",
              f"  Rayleigh limit   {t['rayleigh']:.3e} s   (dt = {t['ratios']['rayleigh']:.3f} t_R)",
              f"  Hertz duration   {t['hertz']:.3e} s   at {t['max_impact_speed']:g} m/s "
              f"(dt = {t['ratios']['hertz']:.3f} t_H, {1 / t['ratios']['hertz']:.1f} steps per impact)",
              f"  geometric limit  {t['geometric']:.3e} s   (dt = {t['ratios']['geometric']:.3f} t_G: "
              "radii travelled per step at max_impact_speed)",
              f"  dt               {t['dt']:.3e} s   "
              + (f"(auto: {t['dt_fraction']:g} x the smallest limit)" if t["auto"] else "(given)")]
    for w in t["warnings"]:
        lines.append(f"  warning: {w}")
    return "\n".join(lines)
