"""A LIGGGHTS 3.8 input written from a pdem scene (``--scene NAME_OR_FILE --vs liggghts``).

What is written (``liggghts_scene_input``), from the scene as pdem resolves it
(``pdem.model.Model``, the time step and the neighbour skin of ``Model.time_step`` and
``Model.neighbour_widths``):

* the domain box with fixed boundaries (``boundary f f f``: a particle leaving it is lost, as
  pdem removes it), the processor grid cut along pdem's slab axis;
* one atom type per scene material (1-based, in the scene's order), Young's modulus after the
  stiffness reduction, Poisson's ratio, and per pair the friction and a restitution ``e_L``
  that gives LIGGGHTS' Hertz dashpot pdem's damping coefficient (``liggghts_restitution``);
  ``hard_particles yes`` when a reduced modulus is above LIGGGHTS' 1e9 Pa guard;
* ``pair_style gran model hertz tangential history limitForce on`` (no rolling), the same
  model on every wall; gravity; ``fix nve/sphere``;
* plane walls along an axis as ``primitive`` planes, other planes as a mesh of the plane
  clipped to the domain box, rectangles as a two-triangle mesh (ASCII STL files,
  ``fix mesh/surface`` + one ``wall/gran ... mesh``);
* initial particles (pdem's own ``build_particles``) as a data file with velocities;
* each inlet as ``fix insert/rate/region`` on the inlet's region with pdem's batches
  (``inlet_batches``: the steps and counts of pdem.engine.insertion when every batch fits),
  radius, density and velocity: one fix for the first batch and one for the rest when the rest
  are regular, else one fix per batch (at most ``MAX_BATCH_FIXES``), else one fix at the rate;
* thermo (atoms, KE, rotational KE, contacts) every ``output.diagnostics_every`` steps, a text
  dump of every particle every ``output.interval`` (pdem's frames), and one
  ``run STEP upto`` per phase, so that each phase has its own ``Loop time``.

Scenes with features the writer cannot express raise ``UnsupportedScene`` naming them
(``unsupported_features``). What still differs is listed in ``SceneInput.notes`` and in
BENCHMARKS.md ("Whole scene: the sandpile against LIGGGHTS"). SI units throughout.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

LIGGGHTS_HARD_MODULUS = 1e9     # Pa: above it LIGGGHTS wants ``hard_particles yes``
MAX_BATCH_FIXES = 64            # irregular batch schedules up to this many get one fix each
NEVER_TOUCH = (0.5, 0.0)        # (e, mu) of material pairs that no interaction names


class UnsupportedScene(ValueError):
    """A scene the LIGGGHTS writer cannot express; the message names every feature."""


@dataclass
class SceneInput:
    """The LIGGGHTS input of a scene: ``text`` (the input script), ``files`` (name -> content:
    STL meshes, the data file of initial particles), ``notes`` (what differs from pdem), and
    the numbers both codes share: dt [s], skin [m], the batches per inlet ((step, count), ...),
    steps between diagnostics rows and between frames."""
    text: str
    files: dict
    notes: list
    dt: float
    skin: float
    batches: list
    diag_every: int
    frame_every: int
    fixes: list = field(default_factory=list)   # (fix id, inlet, nparticles, start, every)


# ------------------------------------------------------------------------------ scene facts
def unsupported_features(scene) -> list[str]:
    """The features of ``scene`` that the writer cannot express in LIGGGHTS (empty if none)."""
    c = scene.contact
    bad = []
    if c.normal != "hertz":
        bad.append(f"contact.normal = {c.normal!r} (the writer writes LIGGGHTS' hertz model only)")
    if c.tangential != "mindlin":
        bad.append(f"contact.tangential = {c.tangential!r} (LIGGGHTS' tangential history is "
                   "pdem's mindlin; no frictionless equivalent is written)")
    if c.rolling != "none":
        bad.append(f"contact.rolling = {c.rolling!r} (no rolling resistance is written)")
    for w in scene.walls:
        if w.kind not in ("plane", "rectangle"):
            bad.append(f"wall {w.name or '?'!r} of kind {w.kind!r}")
        elif w.moves:
            bad.append(f"wall {w.name or '?'!r} with a motion, rotation or remove_at (moving "
                       "walls are not written)")
    for label, items in (("particles", scene.particles), ("inlets", scene.inlets)):
        for i, x in enumerate(items):
            if getattr(x, "radius_distribution", None) is not None:
                bad.append(f"{label}[{i}].radius = {{ distribution = "
                           f"{x.radius_distribution.distribution!r} }} (one radius per "
                           "block or inlet is written)")
    return bad


def end_time(step: int, dt: float) -> float:
    """pdem's time at the end of step ``step`` (1-based) as the engine forms it when it asks
    whether a batch is due: the time after step - 1 steps plus dt."""
    return (step - 1) * dt + dt


def inlet_interval(inlet) -> float:
    """Seconds between the inlet's batches (pdem.engine.insertion.default_interval if unset)."""
    from pdem.engine.insertion import default_interval
    return inlet.interval if inlet.interval is not None else default_interval(inlet)


def inlet_batches(inlet, dt: float) -> list[tuple[int, int]]:
    """pdem's insertion batches of ``inlet`` when every batch fits: [(step, count), ...].

    pdem.engine.insertion: batch k is due at t_k = start + k interval, on the first step whose
    end time t has floor((t + dt/2 - start) / interval) >= k; it brings the inlet up to
    min(count, round(rate (k + 1) interval)). Batches that ask for nothing are skipped;
    batches due on the same step run as one (the latest target)."""
    interval = inlet_interval(inlet)
    out: list[list[int]] = []
    inserted, k = 0, 0
    while inserted < inlet.count:
        target = min(inlet.count, int(round(inlet.rate * (k + 1) * interval)))
        if target > inserted:
            def due(s):
                return math.floor((end_time(s, dt) + 0.5 * dt - inlet.start) / interval) >= k
            s = max(1, math.ceil((inlet.start + k * interval) / dt - 0.5))
            while not due(s):
                s += 1
            while s > 1 and due(s - 1):
                s -= 1
            if out and out[-1][0] == s:
                out[-1][1] += target - inserted
            else:
                out.append([s, target - inserted])
            inserted = target
        k += 1
    return [(s, n) for s, n in out]


def pour_end_time(model, dt: float) -> float | None:
    """End of pouring [s]: the last batch of every inlet plus the fall time of a sphere from the
    top of the inlet (its centre one radius below the region's highest corner along -g, with
    the inlet's velocity) to the lowest level a centre can reach
    (pdem.core.wall_checks.lowest_centre_level); None without inlets."""
    import numpy as np
    from pdem.core.wall_checks import lowest_centre_level
    scene = model.scene
    if not scene.inlets:
        return None
    g = float(np.linalg.norm(model.gravity))
    up = -model.gravity / g if g > 0 else np.zeros(3)
    ends = []
    for inlet in scene.inlets:
        last = inlet_batches(inlet, dt)[-1][0] * dt
        fall = 0.0
        if g > 0:
            corners = np.array([[x, y, z] for x in (inlet.region_lo[0], inlet.region_hi[0])
                                for y in (inlet.region_lo[1], inlet.region_hi[1])
                                for z in (inlet.region_lo[2], inlet.region_hi[2])])
            h0 = float((corners @ up).max()) - inlet.radius
            h_min = lowest_centre_level(model.walls, up, model.domain_lo, model.domain_hi,
                                        inlet.radius)
            v_up = float(np.asarray(inlet.velocity) @ up)
            drop = max(h0 - h_min, 0.0)
            # h0 + v_up t - g t^2 / 2 = h_min
            fall = (v_up + math.sqrt(v_up * v_up + 2.0 * g * drop)) / g
        ends.append(last + fall)
    return max(ends)


def liggghts_restitution(damping: str, e: float) -> float:
    """The restitution e_L to give LIGGGHTS so that its Hertz dashpot equals pdem's.

    LIGGGHTS (``model hertz``): gamma_n = -2 sqrt(5/6) beta sqrt(S_n m*), S_n = 2 E* sqrt(R*
    delta), beta = ln e_L / sqrt(ln^2 e_L + pi^2); pdem: 2 zeta sqrt(Kn M*), Kn = 4/3 E*
    sqrt(R* delta) = 2/3 S_n. They are equal when sqrt(5/4) |beta| = zeta, i.e.
    ln e_L = -pi b / sqrt(1 - b^2), b = zeta / sqrt(5/4), with zeta pdem's damping ratio of
    ``damping`` for e (pdem.core.damping.damping_ratio)."""
    from pdem.core.damping import damping_ratio
    zeta = damping_ratio(damping, "hertz", e)
    b = zeta / math.sqrt(1.25)
    if b <= 0.0:
        return 1.0
    if b >= 1.0:
        raise UnsupportedScene(f"damping ratio {zeta:.3g}: beyond what LIGGGHTS' restitution "
                               "can express")
    return math.exp(-math.pi * b / math.sqrt(1.0 - b * b))


def exact_rate(n: int, every: int, dt: float) -> float:
    """A particle rate r with n <= r * (every * dt) < n + 1e-9, the expression LIGGGHTS forms
    for the particles per insertion, so that int(r every dt + u) = n for u in [0, 1)."""
    span = float(every) * dt
    r = n / span
    while r * span < n:
        r = math.nextafter(r, math.inf)
    return r


def _primes(start: int):
    """Primes from ``start`` up (LIGGGHTS wants prime seeds above 10000 for its templates)."""
    n = start
    while True:
        if n > 1 and all(n % d for d in range(2, int(math.isqrt(n)) + 1)):
            yield n
        n += 1


# ------------------------------------------------------------------------------ geometry
def stl_text(name: str, triangles) -> str:
    """ASCII STL of ``triangles`` ((3, 3) vertex arrays [m]); normals from the vertex order."""
    import numpy as np
    lines = [f"solid {name}"]
    for tri in triangles:
        a, b, c = (np.asarray(v, float) for v in tri)
        n = np.cross(b - a, c - a)
        n = n / np.linalg.norm(n)
        lines += [f"  facet normal {float(n[0])!r} {float(n[1])!r} {float(n[2])!r}", "    outer loop",
                  *[f"      vertex {float(v[0])!r} {float(v[1])!r} {float(v[2])!r}" for v in (a, b, c)],
                  "    endloop", "  endfacet"]
    return "\n".join(lines + [f"endsolid {name}", ""])


def rectangle_triangles(corner, edge1, edge2):
    """The two triangles of the rectangle corner + s edge1 + t edge2 (s, t in [0, 1])."""
    import numpy as np
    c, e1, e2 = (np.asarray(v, float) for v in (corner, edge1, edge2))
    return [(c, c + e1, c + e1 + e2), (c, c + e1 + e2, c + e2)]


def plane_triangles(point, normal, lo, hi):
    """Triangles covering the plane (x - point) . normal = 0 inside the box lo..hi (a fan over
    the convex polygon where the plane cuts the box's edges); [] if it misses the box."""
    import numpy as np
    p, n = np.asarray(point, float), np.asarray(normal, float)
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])
                        for z in (lo[2], hi[2])])
    side = (corners - p) @ n
    pts = []
    for i in range(8):
        for j in range(i + 1, 8):
            if np.count_nonzero(corners[i] != corners[j]) != 1:
                continue                       # not an edge of the box
            a, b = side[i], side[j]
            if a == 0.0:
                pts.append(corners[i])
            if (a < 0.0 < b) or (b < 0.0 < a):
                pts.append(corners[i] + a / (a - b) * (corners[j] - corners[i]))
    if len(pts) < 3:
        return []
    pts = np.unique(np.round(np.array(pts), 15), axis=0)
    centre = pts.mean(axis=0)
    u = pts[0] - centre
    u /= np.linalg.norm(u)
    v = np.cross(n / np.linalg.norm(n), u)
    order = np.argsort(np.arctan2((pts - centre) @ v, (pts - centre) @ u))
    ring = pts[order]
    return [(centre, ring[k], ring[(k + 1) % len(ring)]) for k in range(len(ring))]


def _axis_plane(w):
    """("xplane" | "yplane" | "zplane", offset) of a plane wall normal to an axis, else None."""
    nz = [k for k in range(3) if w.normal[k] != 0.0]
    if len(nz) != 1:
        return None
    k = nz[0]
    return ("xyz"[k] + "plane", float(w.point[k]))


# ------------------------------------------------------------------------------ the input
NOTES = [
    "normal dashpot: equal to pdem's (restitution e_L per pair, liggghts_restitution); the "
    "tangential dashpot is then sqrt(2/3) of pdem's (LIGGGHTS scales it with S_t = 8 G* "
    "sqrt(R* delta), pdem with 2 zeta sqrt(Kt M*)), and LIGGGHTS drops it while sliding",
    "Coulomb limit on the tangential spring alone (pdem: spring + dashpot); no Thornton-Yin "
    "rescale of the stored spring while the overlap grows (pdem scales it by "
    "sqrt(delta_old / delta))",
    "shear modulus from E and nu, G = E / (2 (1 + nu)) (pdem takes the scene's G)",
    "insertion: same region, radius, velocity, batch steps and counts, but LIGGGHTS' own "
    "random positions (seeded per rank, so they also change with the rank count), at most "
    "50 tries per particle (pdem: 8 candidates per particle + 16 per batch), and a batch "
    "that does not fit is retried by LIGGGHTS' schedule, not brought up to pdem's target",
    "each phase is its own `run N upto`: LIGGGHTS sets up (one neighbour build) at every phase "
    "start, outside its Loop time; pdem's stepping has no such break",
    "contacts counted by `compute contact/atom` at every thermo row (an extra pass over the "
    "neighbour list); pdem counts touching pairs in its pair kernel",
    "pdem's stability checks (overlap limit, energy monitor, tunnelling) have no LIGGGHTS "
    "counterpart; output: pdem writes XDMF/HDF5 frames and diagnostics.csv, LIGGGHTS text "
    "dumps and its log, at the same intervals",
]


def _fix_name(name: str, k: int) -> str:
    import re
    return re.sub(r"\W", "_", name) if name else f"wall{k}"


def _insertion_groups(batches, interval_steps: int):
    """(start, every, nparticles, per insertion) of the LIGGGHTS fixes that insert pdem's
    ``batches`` ((step, count), ...): the first batch on its own and the rest as one fix when
    they are regular (equal steps apart, equal counts but a smaller last one), else one fix
    per batch up to MAX_BATCH_FIXES; beyond that one fix at every ``interval_steps`` with the
    mean count (approximate: flagged by a per-insertion count that is not an integer)."""
    first = [(batches[0][0], 1, batches[0][1], float(batches[0][1]))]
    rest = batches[1:]
    if not rest:
        return first
    gaps = {b[0] - a[0] for a, b in zip(rest, rest[1:])}
    n = rest[0][1]
    if len(gaps) <= 1 and all(c == n for _, c in rest[:-1]) and rest[-1][1] <= n:
        every = gaps.pop() if gaps else 1
        return first + [(rest[0][0], every, sum(c for _, c in rest), float(n))]
    if len(batches) <= MAX_BATCH_FIXES:
        return [(s, 1, c, float(c)) for s, c in batches]
    total = sum(c for _, c in batches)
    return [(batches[0][0], interval_steps, total, total / len(batches))]


def liggghts_scene_input(scene, run_to, dump_dir: str = "frames") -> SceneInput:
    """The LIGGGHTS input of ``scene`` (a pdem.scene.Scene), run in one ``run STEP upto`` per
    step of ``run_to`` (the phase ends, increasing). Raises UnsupportedScene."""
    import numpy as np
    from pdem.engine.generate import build_particles
    from pdem.model import Model

    from bench.other_codes import lammps_data_text, thermo_lines

    bad = unsupported_features(scene)
    if bad:
        raise UnsupportedScene(f"{scene.source}: the LIGGGHTS writer cannot express: "
                               + "; ".join(bad))
    model = Model.from_scene(scene)
    initial = build_particles(scene)
    dt = float(model.time_step(initial).dt)
    skin = float(model.neighbour_widths(initial["radius"])[0])
    mats = scene.materials
    index = model.mat_index
    nt = len(mats)
    f = scene.contact.stiffness_reduction
    moduli = [float(m.youngs_modulus / f) for m in mats]
    notes = list(NOTES)
    for m in mats:
        g_l = m.youngs_modulus / (2.0 * (1.0 + m.poisson_ratio))
        if abs(g_l - m.shear_modulus) > 1e-9 * m.shear_modulus:
            notes.append(f"{m.name}: G = {m.shear_modulus:.4g} Pa in pdem, {g_l:.4g} Pa in "
                         f"LIGGGHTS ({100 * (g_l / m.shear_modulus - 1):+.2f} %)")
    inter = {tuple(sorted(i.materials)): i for i in scene.interactions}
    e_pair, mu_pair = [], []
    for a in mats:
        for b in mats:
            it = inter.get(tuple(sorted((a.name, b.name))))
            e_pair.append(liggghts_restitution(scene.contact.damping, it.restitution)
                          if it else NEVER_TOUCH[0])
            mu_pair.append(it.friction if it else NEVER_TOUCH[1])
    lo, hi = model.domain_lo, model.domain_hi
    diag_every = int(scene.output.diagnostics_every)
    frame_every = max(1, int(round(scene.output.interval / dt)))
    files: dict[str, str] = {}
    head = ["atom_style granular", "atom_modify map array", "boundary f f f", "newton off",
            "communicate single vel yes", "units si"]
    if max(moduli) > LIGGGHTS_HARD_MODULUS:
        head.append(f"hard_particles yes       # E = {max(moduli):.3g} Pa is above LIGGGHTS' "
                    f"{LIGGGHTS_HARD_MODULUS:g} Pa guard")
    head.append(f"processors {('* 1 1', '1 * 1', '1 1 *')[model.axis]}    "
                "# ranks cut the box along pdem's slab axis")
    n0 = len(initial["radius"])
    if n0:
        files["particles.data"] = lammps_data_text(
            initial["position"], initial["radius"],
            model.densities[initial["material"]], lo, hi, atom_types=nt,
            types=initial["material"] + 1, velocities=initial["velocity"],
            angular_velocities=initial["angular_velocity"],
            title=f"initial particles of {scene.name} (pdem build_particles)")
        head.append("read_data particles.data")
    else:
        head += ["region domain block " + " ".join(repr(float(x)) for pair in zip(lo, hi)
                                               for x in pair) + " units box",
                 f"create_box {nt} domain"]
    head += [f"neighbor {skin!r} bin", "neigh_modify delay 0      # rebuild when an atom has "
             "moved skin / 2, checked every step (pdem's criterion)",
             "# atom types: " + ", ".join(f"{k + 1} = {m.name}" for k, m in enumerate(mats)),
             "fix m1 all property/global youngsModulus peratomtype "
             + " ".join(repr(e) for e in moduli),
             "fix m2 all property/global poissonsRatio peratomtype "
             + " ".join(repr(m.poisson_ratio) for m in mats),
             f"fix m3 all property/global coefficientRestitution peratomtypepair {nt} "
             + " ".join(repr(e) for e in e_pair) + "   # e_L: pdem's normal dashpot",
             f"fix m4 all property/global coefficientFriction peratomtypepair {nt} "
             + " ".join(repr(m) for m in mu_pair),
             "pair_style gran model hertz tangential history limitForce on", "pair_coeff * *",
             f"timestep {dt!r}"]
    g = np.asarray(model.gravity, float)
    gn = float(np.linalg.norm(g))
    if gn > 0:
        head.append(f"fix grav all gravity {gn!r} vector "
                    + " ".join(repr(float(c) / gn) for c in g))
    walls, meshes = [], []
    model_kw = "model hertz tangential history"
    for k, w in enumerate(scene.walls):
        name = _fix_name(w.name, k)
        t = index[w.material] + 1
        plane = _axis_plane(w) if w.kind == "plane" else None
        if plane is not None:
            walls.append(f"fix w_{name} all wall/gran {model_kw} primitive type {t} "
                         f"{plane[0]} {plane[1]!r} limitForce on")
            continue
        tris = (rectangle_triangles(w.corner, w.edge1, w.edge2) if w.kind == "rectangle"
                else plane_triangles(w.point, w.normal, lo, hi))
        if not tris:
            notes.append(f"plane {name} misses the domain box: not written")
            continue
        files[f"{name}.stl"] = stl_text(name, tris)
        walls.append(f"fix mesh_{name} all mesh/surface file {name}.stl type {t}")
        meshes.append(f"mesh_{name}")
    if meshes:
        walls.append(f"fix w_meshes all wall/gran {model_kw} mesh n_meshes {len(meshes)} "
                     f"meshes {' '.join(meshes)} limitForce on")
    seeds = _primes(15485863)
    inserts, all_batches, fixes = [], [], []
    for i, inlet in enumerate(scene.inlets):
        t = index[inlet.material] + 1
        rho = float(model.densities[index[inlet.material]])
        batches = inlet_batches(inlet, dt)
        all_batches.append(batches)
        rlo, rhi = inlet.region_lo, inlet.region_hi
        v = inlet.velocity
        inserts += [f"# inlet {i}: {len(batches)} batches, pdem's steps and counts "
                    + ", ".join(f"{s}:{c}" for s, c in batches[:6])
                    + (" ..." if len(batches) > 6 else ""),
                    f"region ins{i} block " + " ".join(repr(float(x)) for pair in zip(rlo, rhi)
                                                       for x in pair) + " units box",
                    f"fix pts{i} all particletemplate/sphere {next(seeds)} atom_type {t} "
                    f"density constant {rho!r} radius constant {float(inlet.radius)!r}",
                    f"fix pdd{i} all particledistribution/discrete {next(seeds)} 1 pts{i} 1.0"]
        groups = _insertion_groups(batches, max(1, int(round(inlet_interval(inlet) / dt))))
        for g_k, (start, every, count, per) in enumerate(groups):
            if per != int(per):
                notes.append(f"inlet {i}: {len(batches)} irregular batches written as one "
                             f"insertion of {per:.2f} particles (LIGGGHTS rounds at random) "
                             f"every {every} steps")
            rate = exact_rate(int(per), every, dt) if per == int(per) else inlet.rate
            fid = f"ins{i}_{g_k}"
            fixes.append((fid, i, count, start, every))
            inserts.append(f"fix {fid} all insert/rate/region seed {next(seeds)} "
                           f"distributiontemplate pdd{i} nparticles {count} particlerate "
                           f"{rate!r} insert_every {every} start {start} overlapcheck yes "
                           f"all_in yes vel constant {float(v[0])!r} {float(v[1])!r} "
                           f"{float(v[2])!r} region ins{i}")
    tail = ["fix integr all nve/sphere", *thermo_lines(diag_every),
            f"dump frames all custom {frame_every} {dump_dir}/frame_*.dump id type radius x y z "
            "vx vy vz omegax omegay omegaz",
            *[f"run {int(s)} upto" for s in run_to], ""]
    title = [f"# {scene.name} ({scene.source}) for LIGGGHTS 3.8, written by scripts/bench "
             "--scene from pdem's scene", *[f"# differs from pdem: {n}" for n in notes]]
    text = "\n".join(title + head + walls + inserts + tail)
    return SceneInput(text=text, files=files, notes=notes, dt=dt, skin=float(skin),
                      batches=all_batches, diag_every=diag_every, frame_every=frame_every,
                      fixes=fixes)
