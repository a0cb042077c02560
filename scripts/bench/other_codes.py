"""The other codes of ``--vs``: LIGGGHTS and LAMMPS on the same settled bed, box, materials and
time step, written as a LAMMPS-format data file plus an input script, run by the Debian
packages' binaries (``liggghts``, ``lmp``; both link Open MPI, so more than one rank goes
through ``mpirun.openmpi``, never through the venv's MPICH ``mpiexec``), timed from their own
"Loop time" lines. See BENCHMARKS.md, "pdem vs LIGGGHTS and LAMMPS".

Also pdem's contact definitions recounted on their final dumps (``bed_contacts``) and the
bench model's per-pair constants (``model_constants``). SI units throughout.
"""
from __future__ import annotations

import math
import os
import re
import shlex
import shutil
import subprocess
import time
from pathlib import Path

from bench.beds import (BEDS, CACHE, DEFAULT_STEPS, FRICTION, MATERIALS, RADIUS, REPO,
                        RESTITUTION, STIFFNESS_REDUCTION, bed_path, box_bounds, locality_order)

VS_CODES = ("liggghts", "lammps")
VS_BINARIES = {"liggghts": "liggghts", "lammps": "lmp"}
VS_PACKAGES = {"liggghts": "liggghts", "lammps": "lammps"}
MPIRUN_OPENMPI = "mpirun.openmpi"
VS_DIR = CACHE / "vs"


def _constants(m: dict) -> dict:
    return {"density": m["density"], "E": m["youngs_modulus"], "G": m["shear_modulus"],
            "nu": m["poisson_ratio"]}


# the bench materials (scene_text): E, G, nu as given there, before the stiffness reduction
ALUMINA = _constants(MATERIALS["alumina"])
GLASS = _constants(MATERIALS["glass"])
SKIN = 0.3 * RADIUS               # pdem's default neighbour skin (0.3 x largest radius)
DIAG_EVERY = 100                  # pdem's diagnostics_every in the bench scene = thermo interval
LOOP_RE = re.compile(r"Loop time of\s+([-+0-9.eE]+)\s+on\s+(\d+)\s+procs?\s+for\s+(\d+)\s+steps"
                     r"\s+with\s+(\d+)\s+atoms")
CPU_RE = re.compile(r"([0-9.]+)% CPU use with")
BREAK_RE = re.compile(r"^(\w+)\s+time \(%\) = ([-+0-9.eE]+) \(", re.M)
BUILDS_RE = re.compile(r"Neighbor list builds = (\d+)")


def lammps_data_text(positions, radius, density, lo, hi, atom_types: int = 2,
                     title: str = "pdem bench bed", types=None, velocities=None,
                     angular_velocities=None) -> str:
    """A LAMMPS/LIGGGHTS data file (``atom_style sphere`` and LIGGGHTS ``atom_style granular``
    share the Atoms line ``id type diameter density x y z``): spheres of type 1 unless
    ``types`` (per atom, 1-based) is given; ``radius`` and ``density`` one value or one per
    atom. Without ``velocities`` no Velocities section: the codes start every atom at rest
    (with them, ``id vx vy vz wx wy wz``, spins zero unless ``angular_velocities``).
    Numbers are written with ``repr(float)``, which round-trips float64 exactly."""
    import numpy as np
    pos = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    n = len(pos)
    lines = [f"# {title}", "", f"{n} atoms", f"{atom_types} atom types", "",
             f"{float(lo[0])!r} {float(hi[0])!r} xlo xhi",
             f"{float(lo[1])!r} {float(hi[1])!r} ylo yhi",
             f"{float(lo[2])!r} {float(hi[2])!r} zlo zhi", "", "Atoms", ""]
    diameters = [repr(2.0 * float(r)) for r in np.broadcast_to(np.asarray(radius, float), (n,))]
    rhos = [repr(float(r)) for r in np.broadcast_to(np.asarray(density, float), (n,))]
    kinds = [int(t) for t in types] if types is not None else [1] * n
    for k, (x, y, z) in enumerate(pos.tolist()):
        lines.append(f"{k + 1} {kinds[k]} {diameters[k]} {rhos[k]} {x!r} {y!r} {z!r}")
    if velocities is not None:
        v = np.asarray(velocities, float).reshape(-1, 3).tolist()
        w = (np.asarray(angular_velocities, float).reshape(-1, 3) if angular_velocities is not None
             else np.zeros((n, 3))).tolist()
        lines += ["", "Velocities", ""]
        lines += [f"{k + 1} " + " ".join(repr(c) for c in v[k] + w[k]) for k in range(n)]
    return "\n".join(lines) + "\n"


def write_lammps_data(path, positions, radius: float, density: float, lo, hi,
                      atom_types: int = 2, title: str = "pdem bench bed") -> None:
    """The settled bed as a data file (``lammps_data_text``) of equal spheres of type 1; type
    2 is declared for the walls' material (LIGGGHTS reads wall properties per atom type). No
    Velocities section: the codes start every atom at rest."""
    Path(path).write_text(lammps_data_text(positions, radius, density, lo, hi, atom_types, title))


def read_lammps_data(path) -> dict:
    """Parse what write_lammps_data writes: ids, types, diameters, densities, positions (sorted
    by id), box lo/hi and the number of atom types."""
    import numpy as np
    text = Path(path).read_text().splitlines()
    lo, hi, natoms, ntypes = [0.0] * 3, [0.0] * 3, 0, 0
    rows, in_atoms = [], False
    for line in text:
        s = line.split("#", 1)[0].strip()
        if not s:
            continue
        f = s.split()
        if in_atoms:
            if len(f) == 7 and f[0].isdigit():
                rows.append(f)
                continue
            in_atoms = False
        if s == "Atoms":
            in_atoms = True
        elif f[-1] == "atoms" and len(f) == 2:
            natoms = int(f[0])
        elif f[-2:] == ["atom", "types"]:
            ntypes = int(f[0])
        elif len(f) == 4 and f[2].endswith("lo") and f[3].endswith("hi"):
            axis = "xyz".index(f[2][0])
            lo[axis], hi[axis] = float(f[0]), float(f[1])
    rows.sort(key=lambda r: int(r[0]))
    if len(rows) != natoms:
        raise ValueError(f"{path}: header says {natoms} atoms, Atoms section has {len(rows)}")
    return {"id": np.array([int(r[0]) for r in rows]), "type": np.array([int(r[1]) for r in rows]),
            "diameter": np.array([float(r[2]) for r in rows]),
            "density": np.array([float(r[3]) for r in rows]),
            "position": np.array([[float(v) for v in r[4:7]] for r in rows]).reshape(-1, 3),
            "lo": tuple(lo), "hi": tuple(hi), "atom_types": ntypes}


def parse_loop_times(log: str) -> list[dict]:
    """Every ``Loop time of T on P procs for S steps with N atoms`` line of a LAMMPS/LIGGGHTS
    log, in order: wall seconds, procs, steps, atoms."""
    return [{"wall_s": float(m.group(1)), "procs": int(m.group(2)), "steps": int(m.group(3)),
             "atoms": int(m.group(4))} for m in LOOP_RE.finditer(log)]


def parse_run_details(log: str) -> list[dict]:
    """Per ``Loop time`` line of a LAMMPS/LIGGGHTS log, what follows it before the next one: the
    time breakdown ``{"Pair": s, "Neigh": s, "Comm": s, "Outpt": s, "Other": s, ...}`` [s] and
    ``neighbour_builds`` (the run's "Neighbor list builds" count; None if absent)."""
    starts = [m.start() for m in LOOP_RE.finditer(log)] + [len(log)]
    out = []
    for a, b in zip(starts, starts[1:]):
        part = log[a:b]
        builds = BUILDS_RE.search(part)
        out.append({"breakdown": {m.group(1): float(m.group(2)) for m in BREAK_RE.finditer(part)},
                    "neighbour_builds": int(builds.group(1)) if builds else None})
    return out


def parse_thermo(log: str, columns: tuple[str, ...]) -> dict[int, dict]:
    """Thermo rows of a LAMMPS/LIGGGHTS log whose header (after stripping ``c_``) is
    ``columns``: {step: {column: value}}; a step printed twice (end of one run, start of the
    next) keeps its first row (the values are the same). The lines LIGGGHTS writes between
    the rows (``INFO: Particle insertion ...`` and its continuation, ``WARNING: ...``) are
    skipped."""
    rows: dict[int, dict] = {}
    want = [c.lower() for c in columns]
    active = False
    for line in log.splitlines():
        f = line.split()
        if not f:
            active = False
            continue
        if [x.lower().removeprefix("c_") for x in f] == want:
            active = True
            continue
        if active and (f[0] in ("INFO:", "WARNING:") or line.startswith(" - a total")):
            continue
        if active:
            try:
                vals = [float(x) for x in f]
            except ValueError:
                active = False
                continue
            if len(vals) == len(want):
                rows.setdefault(int(vals[0]), dict(zip(want, vals)))
            else:
                active = False
    return rows


def contact_pairs(pos, contact_distance: float):
    """Index pairs (i < j) with |x_i - x_j| < contact_distance (equal spheres), by a cell list
    of cell size contact_distance, in NumPy; returns (i, j, distance)."""
    import numpy as np
    pos = np.asarray(pos, dtype=np.float64)
    if len(pos) < 2:
        e = np.zeros(0, np.int64)
        return e, e, np.zeros(0)
    c = np.floor(pos / contact_distance).astype(np.int64)
    c -= c.min(axis=0)
    dims = c.max(axis=0) + 1
    key = (c[:, 0] * dims[1] + c[:, 1]) * dims[2] + c[:, 2]
    order = np.argsort(key, kind="stable")
    ks = key[order]
    found_i, found_j = [], []
    for dx in (-1, 0, 1):
        for dy in (-1, 0, 1):
            for dz in (-1, 0, 1):
                nc = c + np.array([dx, dy, dz])
                ok = np.all((nc >= 0) & (nc < dims), axis=1)
                nk = (nc[:, 0] * dims[1] + nc[:, 1]) * dims[2] + nc[:, 2]
                lo = np.searchsorted(ks, nk, "left")
                cnt = np.where(ok, np.searchsorted(ks, nk, "right") - lo, 0)
                i = np.repeat(np.arange(len(pos)), cnt)
                offs = np.arange(int(cnt.sum())) - np.repeat(np.cumsum(cnt) - cnt, cnt)
                j = order[np.repeat(lo, cnt) + offs]
                keep = i < j
                found_i.append(i[keep])
                found_j.append(j[keep])
    i = np.concatenate(found_i)
    j = np.concatenate(found_j)
    d = np.sqrt(((pos[i] - pos[j]) ** 2).sum(axis=1))
    m = d < contact_distance
    return i[m], j[m], d[m]


def bed_contacts(pos, radius: float, lx: float, ly: float) -> dict:
    """pdem's contact definitions on equal spheres: pair contacts (distance < 2R), particle-wall
    contacts with the 5 planes of the box (distance to the plane < R); pair overlap stats."""
    import numpy as np
    pos = np.asarray(pos, dtype=np.float64)
    i, j, d = contact_pairs(pos, 2.0 * radius)
    walls = ((pos[:, 2] < radius).sum() + (pos[:, 0] < radius).sum()
             + (pos[:, 0] > lx - radius).sum() + (pos[:, 1] < radius).sum()
             + (pos[:, 1] > ly - radius).sum())
    ov = 2.0 * radius - d
    return {"contacts": int(len(d)), "wall_contacts": int(walls),
            "median_overlap": float(np.median(ov)) if len(ov) else 0.0,
            "max_overlap": float(ov.max()) if len(ov) else 0.0}


def read_dump(path) -> dict:
    """The last snapshot of a LAMMPS/LIGGGHTS ``dump custom`` text file as {column: array}."""
    import numpy as np
    lines = Path(path).read_text().splitlines()
    start = max(k for k, s in enumerate(lines) if s.startswith("ITEM: ATOMS"))
    cols = lines[start].split()[2:]
    head = max(k for k in range(start) if lines[k].startswith("ITEM: NUMBER OF ATOMS"))
    n = int(lines[head + 1])
    body = lines[start + 1:start + 1 + n]
    a = np.array([[float(v) for v in s.split()] for s in body if s.strip()]).reshape(-1, len(cols))
    a = a[np.argsort(a[:, cols.index("id")])] if "id" in cols else a
    return {c: a[:, k] for k, c in enumerate(cols)}


def model_constants() -> dict:
    """Per-pair constants of the bench model, from pdem's own mixing rules and damping ratio:
    E*, G* (after the stiffness reduction), R*, M* for alumina-alumina ("pp") and alumina-glass
    walls ("pw"), and zeta (pdem's 'restitution' damping ratio for e = 0.9, Hertz)."""
    from pdem.core.damping import damping_ratio, linear_damping_ratio
    from pdem.core.materials import effective_shear_modulus, effective_youngs_modulus, sphere_mass
    f = STIFFNESS_REDUCTION
    a, g = ALUMINA, GLASS
    m = sphere_mass(a["density"], RADIUS)
    out = {"mass": m, "zeta": damping_ratio("restitution", "hertz", RESTITUTION),
           "zeta_linear": linear_damping_ratio(RESTITUTION)}
    for key, (b, R_eff, M_eff) in {"pp": (a, RADIUS / 2, m / 2), "pw": (g, RADIUS, m)}.items():
        out[key] = {"E_eff": effective_youngs_modulus(a["E"] / f, a["nu"], b["E"] / f, b["nu"]),
                    "G_eff": effective_shear_modulus(a["G"] / f, a["nu"], b["G"] / f, b["nu"]),
                    "R_eff": R_eff, "M_eff": M_eff}
    return out


def lammps_hertz_coefficients(E_eff: float, G_eff: float, R_eff: float, M_eff: float,
                              zeta: float, delta_ref: float) -> dict:
    """Kn, Kt, gamma_n, gamma_t of LAMMPS ``pair_style gran/hertz/history`` (and ``fix
    wall/gran hertz/history``) that reproduce pdem's contact law for one material pair.

    LAMMPS (doc page pair_gran, https://docs.lammps.org/pair_gran.html; source
    GRANULAR/pair_gran_hertz_history.cpp) computes for Hertz
        Fn = sqrt(R* delta) (Kn delta - m_eff gamma_n v_n),
        Ft = -sqrt(R* delta) (Kt s_t + m_eff gamma_t v_t)   (capped at xmu |Fn|),
    with m_eff = M*. pdem: Fn = Kn_H delta - 2 zeta sqrt(Kn_H M*) v_n with
    Kn_H = 4/3 E* sqrt(R* delta), and Ft = -Kt_M s - 2 zeta sqrt(Kt_M M*) v_t with
    Kt_M = 8 G* sqrt(R* delta). The elastic parts match exactly for every overlap with
        Kn = 4/3 E*,   Kt = 8 G*
    (for one material E* = E / (2 (1 - nu^2)), so Kn = 2 E / (3 (1 - nu^2)) = 4 G / (3 (1 - nu)),
    Kt = 4 G / (2 - nu): the values the LAMMPS doc gives). The dashpots cannot match for every
    overlap (LAMMPS' grows as delta^(1/2), pdem's and LIGGGHTS' as delta^(1/4)); they are matched
    at the reference overlap delta_ref:
        gamma_n = 2 zeta sqrt(Kn_H(delta_ref) / M*) / sqrt(R* delta_ref), same for t with Kt_M.
    Units: Kn, Kt [Pa]; gamma_n, gamma_t [1/(m s)]."""
    s = math.sqrt(R_eff * delta_ref)
    kn_h = 4.0 / 3.0 * E_eff * s
    kt_m = 8.0 * G_eff * s
    return {"kn": 4.0 / 3.0 * E_eff, "kt": 8.0 * G_eff,
            "gamman": 2.0 * zeta * math.sqrt(kn_h / M_eff) / s,
            "gammat": 2.0 * zeta * math.sqrt(kt_m / M_eff) / s}


def thermo_lines(every: int) -> list[str]:
    """The thermo output that pdem's diagnostics rows are compared with: atoms, KE,
    rotational KE and the contact count (``compute contact/atom`` summed, each pair twice)
    every ``every`` steps (lost atoms ignored: they leave the box, as pdem removes them)."""
    return ["compute ke all ke", "compute rke all erotate/sphere",
            "compute cn all contact/atom", "compute cns all reduce sum c_cn",
            "thermo_style custom step atoms c_ke c_rke c_cns",
            "thermo_modify norm no lost ignore format float %20.12g",
            f"thermo {every}"]


def _run_lines(warmup: int, steps: int, repeats: int, dump_file: str) -> list[str]:
    """The input lines both codes share after their model: gravity, integration, the thermo
    output pdem's diagnostics are compared with (KE, rotational KE, contact count every
    DIAG_EVERY steps), the warm-up and timed runs, and the final dump (its format follows)."""
    return ["fix grav all gravity 9.81 vector 0.0 0.0 -1.0",
            "fix integr all nve/sphere", *thermo_lines(DIAG_EVERY),
            f"run {warmup}", *[f"run {steps}"] * repeats,
            f"dump fin all custom 1 {dump_file} id x y z vx vy vz omegax omegay omegaz"]


def liggghts_input(data_file: str, n: int, dt: float, warmup: int, steps: int, repeats: int,
                   dump_file: str) -> str:
    """LIGGGHTS input: the bench bed and model (see BENCHMARKS.md for what differs from pdem)."""
    lx, ly = BEDS[n]
    a, g = ALUMINA, GLASS
    f = STIFFNESS_REDUCTION
    e, mu = RESTITUTION, FRICTION
    walls = [("floor", "zplane", 0.0), ("left", "xplane", 0.0), ("right", "xplane", lx),
             ("front", "yplane", 0.0), ("back", "yplane", ly)]
    return "\n".join([
        f"# pdem bench bed N = {n} (bench-cache/bed_{n}.npz) for LIGGGHTS; written by scripts/bench",
        "atom_style granular", "atom_modify map array", "boundary f f f",
        "newton off", "communicate single vel yes", "units si",
        "hard_particles yes       # E/10 = 3.8e10 Pa is above LIGGGHTS' 1e9 Pa guard",
        "processors * 1 1         # ranks split the box along x, like pdem's slabs",
        f"read_data {data_file}",
        f"neighbor {SKIN!r} bin", "neigh_modify delay 0",
        "# type 1 = alumina spheres, type 2 = glass (the walls' material)",
        f"fix m1 all property/global youngsModulus peratomtype {a['E'] / f!r} {g['E'] / f!r}",
        f"fix m2 all property/global poissonsRatio peratomtype {a['nu']!r} {g['nu']!r}",
        f"fix m3 all property/global coefficientRestitution peratomtypepair 2 {e} {e} {e} {e}",
        f"fix m4 all property/global coefficientFriction peratomtypepair 2 {mu} {mu} {mu} {mu}",
        "pair_style gran model hertz tangential history limitForce on",
        "pair_coeff * *", f"timestep {dt!r}",
        *[f"fix {name} all wall/gran model hertz tangential history primitive type 2 "
          f"{kind} {pos!r} limitForce on" for name, kind, pos in walls],
        *_run_lines(warmup, steps, repeats, dump_file),
        # full precision: the default %g (6 digits) moves particles by up to 5e-7 m, more
        # than the contact overlaps (~1e-7 m), which would spoil the contact recount
        'dump_modify fin sort id format "%d' + " %.17g" * 9 + '"', "run 0", ""])


def lammps_input(data_file: str, n: int, dt: float, warmup: int, steps: int, repeats: int,
                 dump_file: str, delta_ref: float) -> tuple[str, dict]:
    """LAMMPS input (classic gran/hertz/history, coefficients from lammps_hertz_coefficients at
    delta_ref) and the coefficients used."""
    lx, ly = BEDS[n]
    k = model_constants()
    pp = lammps_hertz_coefficients(**k["pp"], zeta=k["zeta"], delta_ref=delta_ref)
    pw = lammps_hertz_coefficients(**k["pw"], zeta=k["zeta"], delta_ref=delta_ref)

    def coeffs(c):
        return f"{c['kn']!r} {c['kt']!r} {c['gamman']!r} {c['gammat']!r} {FRICTION!r} 1"

    text = "\n".join([
        f"# pdem bench bed N = {n} (bench-cache/bed_{n}.npz) for LAMMPS; written by scripts/bench",
        f"# Kn = 4/3 E*, Kt = 8 G*; gamma matched to pdem's dashpot at overlap {delta_ref:.4g} m",
        "atom_style sphere", "atom_modify map array", "boundary f f f",
        "comm_modify vel yes", "units si",
        "processors * 1 1         # ranks split the box along x, like pdem's slabs (the default",
        "                         # grid would cut the tall, mostly empty box along z)",
        f"read_data {data_file}",
        f"neighbor {SKIN!r} bin", "neigh_modify delay 0",
        f"pair_style gran/hertz/history {coeffs(pp)} limit_damping",
        "pair_coeff * *", f"timestep {dt!r}",
        "# walls: glass (alumina-glass E*, G*; R* = R, M* = m); this LAMMPS has no limit_damping for walls",
        f"fix floor all wall/gran hertz/history {coeffs(pw)} zplane 0.0 NULL",
        f"fix xwalls all wall/gran hertz/history {coeffs(pw)} xplane 0.0 {lx!r}",
        f"fix ywalls all wall/gran hertz/history {coeffs(pw)} yplane 0.0 {ly!r}",
        *_run_lines(warmup, steps, repeats, dump_file),
        "dump_modify fin sort id format float %.17g", "run 0", ""])
    return text, {"pp": pp, "pw": pw, "delta_ref": delta_ref}


def package_version(pkg: str) -> str:
    try:
        return subprocess.run(["dpkg-query", "-W", "-f=${Version}", pkg], capture_output=True,
                              text=True).stdout.strip() or "?"
    except OSError:
        return "?"


def ensure_codes(codes, install: bool, ask=None, which=shutil.which, run=subprocess.run) -> list[str]:
    """The codes whose binary is missing after an optional install; [] when all are there.

    Missing binaries are installed from Debian's packages (``apt-get install -y``, through
    ``sudo -n`` when not root) if ``install`` is set, or if ``ask`` (a prompt function, given
    when stdin is a terminal) gets "y"; otherwise nothing is installed and the caller says how.
    """
    missing = [c for c in codes if which(VS_BINARIES[c]) is None]
    if not missing:
        return []
    packages = [VS_PACKAGES[c] for c in missing]
    if not install and ask is not None:
        install = ask(f"{', '.join(VS_BINARIES[c] for c in missing)} not found; install the Debian "
                      f"package(s) {' '.join(packages)} with apt-get? [y/N] ").strip().lower() == "y"
    if install:
        sudo = [] if os.geteuid() == 0 else ["sudo", "-n"]
        env = dict(os.environ, DEBIAN_FRONTEND="noninteractive")
        run(sudo + ["apt-get", "update", "-q"], env=env)
        run(sudo + ["apt-get", "install", "-y", "-q"] + packages, env=env)
    return [c for c in missing if which(VS_BINARIES[c]) is None]


def launch_other(code: str, work: Path, ranks: int, input_name: str, timeout: float,
                 screen: str = "none"):
    """Run LIGGGHTS or LAMMPS on ``work/input_name`` on ``ranks`` ranks in ``work``, with its log
    in ``work/log.txt`` and its screen output to ``screen`` ("none", or a file name: LIGGGHTS'
    mesh reader writes to the screen and crashes without one). Returns (the finished
    process, the log text, the launch's wall seconds, the command)."""
    exe = shutil.which(VS_BINARIES[code])
    if exe is None:
        raise RuntimeError(f"{VS_BINARIES[code]} not found: apt-get install -y {VS_PACKAGES[code]}")
    env = dict(os.environ, OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1",
               OMP_NUM_THREADS="1")
    # Open MPI even for 1 rank: a bare singleton start of these binaries failed intermittently
    # here (ORTE "Data unpack would read past end of buffer"); --bind-to none: the cores are shared
    cmd = [MPIRUN_OPENMPI, "-np", str(ranks), "--bind-to", "none", "--oversubscribe",
           exe, "-in", input_name, "-log", "log.txt", "-screen", screen]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, cwd=work, capture_output=True, text=True, env=env,
                          timeout=timeout)
    total = time.perf_counter() - t0
    log = (work / "log.txt").read_text() if (work / "log.txt").exists() else ""
    return proc, log, total, cmd


def vs_run(code: str, n: int, ranks: int, args, tag: str) -> dict:
    """One launch of LIGGGHTS or LAMMPS on bed n: warm-up, args.repeats windows of steps, then
    the final state dumped. Returns windows, thermo rows (KE, rotational KE, contacts from the
    code's contact/atom), and the dump's contacts recounted with pdem's definitions."""
    import numpy as np
    steps = args.steps or DEFAULT_STEPS[n]
    work = VS_DIR / f"{code}-{n}-r{ranks}-{tag}"
    work.mkdir(parents=True, exist_ok=True)
    data = VS_DIR / f"bed_{n}.data"
    if not data.exists():
        raw = np.asarray(np.load(bed_path(n))["position"], dtype=np.float64)
        lo, hi = box_bounds(n)
        # atoms in the same spatially sorted order as pdem's timed bed (--layout sorted), so
        # that no code starts with a random memory layout
        write_lammps_data(data, raw[locality_order(raw)], RADIUS, ALUMINA["density"], lo, hi,
                          title=f"pdem bench bed N = {n} from bench-cache/bed_{n}.npz, "
                                "rows in pdem's cell order")
    dump = work / "final.dump"
    dump.unlink(missing_ok=True)
    extra = {}
    if code == "liggghts":
        text = liggghts_input(str(data), n, args.dt_vs, args.warmup, steps, args.repeats, str(dump))
    else:
        text, extra = lammps_input(str(data), n, args.dt_vs, args.warmup, steps, args.repeats,
                                   str(dump), args.delta_ref[n])
    (work / "in.bench").write_text(text)
    proc, log, total, cmd = launch_other(code, work, ranks, "in.bench", args.timeout)
    loops = parse_loop_times(log)
    if proc.returncode != 0 or len(loops) < 1 + args.repeats:
        err = [s for s in log.splitlines() if "ERROR" in s][:3]
        raise RuntimeError(f"{shlex.join(cmd)} in {work} failed (exit {proc.returncode}): "
                           f"{' | '.join(err) or proc.stderr[-500:]}")
    # LAMMPS (not LIGGGHTS) prints "NN% CPU use with ..." after each Loop time line
    cpu = [float(x) / 100.0 for x in CPU_RE.findall(log)]
    windows = [{"wall_s": lp["wall_s"], "particle_steps_per_s": lp["atoms"] * lp["steps"] / lp["wall_s"],
                "steps": lp["steps"], "cpu_share": cpu[1 + k] if len(cpu) == len(loops) else None}
               for k, lp in enumerate(loops[1:1 + args.repeats])]
    thermo = parse_thermo(log, ("step", "atoms", "ke", "rke", "cns"))
    final = read_dump(dump)
    pos = np.stack([final["x"], final["y"], final["z"]], axis=1)
    lx, ly = BEDS[n]
    m = model_constants()["mass"]
    inertia = 0.4 * m * RADIUS ** 2
    ke_dump = float(0.5 * m * (final["vx"] ** 2 + final["vy"] ** 2 + final["vz"] ** 2).sum()
                    + 0.5 * inertia * (final["omegax"] ** 2 + final["omegay"] ** 2
                                       + final["omegaz"] ** 2).sum())
    return {"code": code, "size": n, "ranks": ranks, "steps": steps, "repeats": args.repeats,
            "warmup": args.warmup, "windows": windows, "warmup_s": loops[0]["wall_s"],
            "launch_s": total, "thermo": {str(k): v for k, v in thermo.items()},
            "final": {**bed_contacts(pos, RADIUS, lx, ly), "total_kinetic_energy": ke_dump,
                      "step": args.warmup + args.repeats * steps},
            "coefficients": extra, "workdir": str(work.relative_to(REPO)),
            "command": shlex.join([MPIRUN_OPENMPI, "-np", str(ranks), "--bind-to", "none",
                                   "--oversubscribe", VS_BINARIES[code], "-in", "in.bench"])}

