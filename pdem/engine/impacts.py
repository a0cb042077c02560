"""Impact micro-benchmarks: one collision simulated through pdem itself, at a given step.

The start-up check of the time step (:mod:`pdem.engine.startcheck`) and ``pdem sweep`` both
measure what a step does to a collision with these: a two-sphere head-on impact, or a sphere
hitting a plane wall, built as a small scene (the run's contact model, stiffness reduction,
materials and pair coefficients, no gravity) and stepped with the same kernels as a run.

The simulation class is passed in (``simulation_class``) rather than imported: the simulation
runs the start-up check when it is built, so this module must not depend on it.
"""
from __future__ import annotations

import math

import numpy as np

from pdem.engine.monitor import InstabilityError
from pdem.scene import SceneError, parse_scene
from pdem.scene.writer import dump_toml

__all__ = ["benchmark_setup", "impact_scene_text", "kinetic_energy", "run_impact"]


def _material_table(m) -> dict:
    return {"density": m.density, "youngs_modulus": m.youngs_modulus,
            "shear_modulus": m.shear_modulus, "poisson_ratio": m.poisson_ratio}


def _contact_table(contact, reduction: float, damping: str | None = None) -> dict:
    table = {"normal": contact.normal, "damping": damping or contact.damping,
             "tangential": contact.tangential, "rolling": contact.rolling,
             "stiffness_reduction": float(reduction)}
    if contact.rolling == "epsd":
        table["rolling_damping"] = contact.rolling_damping
    if contact.linear_stiffness is not None:
        table["linear_stiffness"] = contact.linear_stiffness
    if contact.collision_duration is not None:
        table["collision_duration"] = contact.collision_duration
    return table


def benchmark_setup(scene) -> dict:
    """Material, radius, interactions and wall material the micro-benchmarks use: the first
    particle block's (or else the first inlet's) material and radius (of a radius
    distribution, its smallest radius: the shortest contact), the first wall's material."""
    if not scene.particles and not scene.inlets:
        raise SceneError(f"{scene.source}: the scene has no particles to benchmark")
    block = scene.particles[0] if scene.particles else scene.inlets[0]
    mats = {m.name: m for m in scene.materials}
    inter = {it.materials: it for it in scene.interactions}
    pmat = mats[block.material]
    pp = inter.get((pmat.name, pmat.name))
    wall_mat = mats[scene.walls[0].material] if scene.walls else None
    pw = inter.get(tuple(sorted((pmat.name, wall_mat.name)))) if wall_mat is not None else None
    return {"material": pmat, "radius": float(block.radius_range[0]), "pp": pp,
            "wall_material": wall_mat, "pw": pw, "speed": float(scene.simulation.max_impact_speed),
            "contact": scene.contact, "stability": scene.stability}


def impact_scene_text(setup: dict, reduction: float, dt: float, kind: str, *, phase: float = 0.5,
                      damping: str | None = None, angle_deg: float = 0.0,
                      restitution: float | None = None, friction: float | None = None,
                      monitor: bool = True) -> str:
    """TOML of a two-sphere head-on impact (``kind = "pp"``; relative speed v along x, centre of
    mass at rest) or of a sphere hitting a plane wall z = 0 (``kind = "pw"``; speed v at
    ``angle_deg`` from the normal). The second sphere is ``setup["material_b"]`` /
    ``setup["radius_b"]`` when given (default: a copy of the first). The surfaces start
    (2 + phase) steps of travel apart. The scene's rolling model and the pair's
    rolling_friction are kept. ``monitor = False`` relaxes the overlap and energy limits of
    the stability monitor (to measure what an unstable step would produce; NaN is still
    caught)."""
    m, R, v = setup["material"], setup["radius"], setup["speed"]
    m_b = setup.get("material_b") or m
    R_b = float(setup.get("radius_b") or R)
    st = setup["stability"]
    gap = (2.0 + phase) * v * dt
    half = 8.0 * max(R, R_b) + 50.0 * v * dt
    it = setup[kind]
    if it is None:
        raise SceneError(f"no interaction for the {kind} benchmark")
    doc = {"simulation": {"dt": float(dt), "duration": 1.0, "gravity": [0.0, 0.0, 0.0],
                          "max_impact_speed": v},
           "domain": ({"lo": [-half] * 3, "hi": [half] * 3} if kind == "pp"
                      else {"lo": [-half, -half, -R], "hi": [half, half, half]}),
           "contact": _contact_table(setup["contact"], reduction, damping)}
    other = m_b if kind == "pp" else setup["wall_material"]
    doc["materials"] = {m.name: _material_table(m)}
    if other.name != m.name:
        doc["materials"][other.name] = _material_table(other)
    doc["interactions"] = [{
        "materials": list(it.materials),
        "restitution": float(it.restitution if restitution is None else restitution),
        "friction": float(it.friction if friction is None else friction),
        "rolling_friction": float(it.rolling_friction)}]
    if kind == "pp":
        if m_b == m and R_b == R:
            x = R + 0.5 * gap
            doc["particles"] = [{"material": m.name, "radius": R,
                                 "positions": [[-x, 0.0, 0.0], [x, 0.0, 0.0]],
                                 "velocities": [[0.5 * v, 0.0, 0.0], [-0.5 * v, 0.0, 0.0]]}]
        else:
            # centre of mass at rest: each sphere moves with the other's share of the mass
            mass_a, mass_b = m.density * R ** 3, m_b.density * R_b ** 3
            va, vb = v * mass_b / (mass_a + mass_b), -v * mass_a / (mass_a + mass_b)
            doc["particles"] = [
                {"material": m.name, "radius": R, "positions": [[-(R + 0.5 * gap), 0.0, 0.0]],
                 "velocities": [[va, 0.0, 0.0]]},
                {"material": m_b.name, "radius": R_b, "positions": [[R_b + 0.5 * gap, 0.0, 0.0]],
                 "velocities": [[vb, 0.0, 0.0]]}]
    else:
        a = math.radians(angle_deg)
        vn, vt = v * math.cos(a), v * math.sin(a)
        doc["walls"] = [{"kind": "plane", "point": [0.0, 0.0, 0.0], "normal": [0.0, 0.0, 1.0],
                         "material": setup["wall_material"].name}]
        doc["particles"] = [{"material": m.name, "radius": R,
                             "positions": [[0.0, 0.0, R + gap * math.cos(a)]],
                             "velocities": [[vt, 0.0, -vn]]}]
    doc["output"] = {"interval": 1.0, "diagnostics_every": 1}
    doc["stability"] = {"max_overlap_ratio": st.max_overlap_ratio if monitor else 0.999,
                        "energy_growth": st.energy_growth if monitor else 1e12}
    return dump_toml(doc)


def kinetic_energy(sim) -> float:
    """Translational plus rotational kinetic energy [J] of the rows a simulation owns:
    sum m v^2 / 2 + I w^2 / 2 with I = 2/5 m R^2 (solid sphere)."""
    n = sim.n_owned
    loc = sim.local
    m = loc["mass"][:n]
    e = 0.5 * float(np.sum(m * np.sum(loc["velocity"][:n] ** 2, axis=1)))
    if sim.rotation:
        inertia = 0.4 * m * loc["radius"][:n] ** 2
        e += 0.5 * float(np.sum(inertia * np.sum(loc["angular_velocity"][:n] ** 2, axis=1)))
    return e


def run_impact(text: str, kind: str, simulation_class, max_steps: int = 200000) -> dict:
    """Run one impact scene until the contact has ended and the bodies separate.

    ``simulation_class``: :class:`pdem.engine.simulation.Simulation` (see the module docstring).
    Returns dict(restitution, overlap (max ratio), steps (in contact), energy_ratio,
    tangential (contact-point restitution, pw only), stable, reason). The pdem stability
    monitor (NaN, overlap limit, energy growth) is active: InstabilityError -> stable False."""
    scene = parse_scene(text, source=f"<sweep {kind} impact>", name=f"impact-{kind}")
    # this impact is itself the measurement of what the step does: no start-up check on it
    sim = simulation_class(scene, check_impacts=False)
    out = {"restitution": math.nan, "overlap": 0.0, "steps": 0, "energy_ratio": math.nan,
           "tangential": math.nan, "stable": True, "reason": ""}
    if sim.n_owned == 0:
        out.update(stable=False, reason="no particle")
        return out
    loc = sim.local
    R = float(loc["radius"][0])

    def state():
        v = sim.local["velocity"][:sim.n_owned].copy()
        w = (sim.local["angular_velocity"][:sim.n_owned].copy() if sim.rotation
             else np.zeros_like(v))
        order = np.argsort(sim.local["gid"][:sim.n_owned])
        return v[order], w[order]

    v0, w0 = state()
    ke0 = kinetic_energy(sim)
    started = ended = False
    try:
        sim.diagnostics()
        sim.check_energy()
        for _ in range(max_steps):
            sim.advance()
            sim.diagnostics()
            sim.check_energy()
            ratio = float(sim.last_overlap_ratio)
            if ratio > 0.0:
                started = True
                out["steps"] += 1
                out["overlap"] = max(out["overlap"], ratio)
            elif started:
                ended = True
                break
            if sim.n_owned < (2 if kind == "pp" else 1):
                raise_reason = "a particle left the benchmark domain"
                out.update(stable=False, reason=raise_reason)
                return out
        sim.check_stability()
    except InstabilityError as exc:
        out.update(stable=False, reason=str(exc))
        return out
    if not ended:
        out.update(stable=False, reason="the contact did not end within the step budget")
        return out
    v1, w1 = state()
    out["energy_ratio"] = kinetic_energy(sim) / ke0 if ke0 > 0 else math.nan
    if kind == "pp":
        out["restitution"] = -(v1[0, 0] - v1[1, 0]) / (v0[0, 0] - v0[1, 0])
    else:
        out["restitution"] = v1[0, 2] / -v0[0, 2]
        u0 = v0[0, 0] - R * w0[0, 1]
        u1 = v1[0, 0] - R * w1[0, 1]
        if abs(u0) > 0:
            out["tangential"] = -u1 / u0
    return out
