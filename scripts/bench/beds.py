"""The benchmark bed: its scene, the cache of settled beds, and a Simulation of a settled bed.

The scene: n alumina spheres (R = 3 mm) as a random block at packing fraction 0.25 over the
floor of an open-topped glass box (floor and 4 side planes) of BEDS[n] (length x, width y) by
BOX_HEIGHT; written by pdem's one TOML writer (``pdem.scene.writer.dump_toml``). Lengths in m,
times in s.
"""
from __future__ import annotations

import math
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
CACHE = REPO / "bench-cache"

RADIUS = 0.003
BOX_HEIGHT = 0.3
POUR_DT = 5e-6
POUR_FRACTION = 0.25               # packing fraction of the random block that is poured
BEDS = {4000: (0.2, 0.03), 32000: (0.8, 0.06), 128000: (1.6, 0.12)}   # box length x, width y
DEFAULT_STEPS = {4000: 2000, 32000: 500, 128000: 150}
DOMAIN_LO = (-0.01, -0.01, -0.01)
MATERIALS = {
    "alumina": {"density": 4000.0, "youngs_modulus": 380e9, "shear_modulus": 154e9,
                "poisson_ratio": 0.23},
    "glass": {"density": 2500.0, "youngs_modulus": 70e9, "shear_modulus": 28e9,
              "poisson_ratio": 0.25},
}
STIFFNESS_REDUCTION = 10
RESTITUTION = 0.9
FRICTION = 0.092


def pour_heights(n: int, lx: float, ly: float) -> tuple[float, float, float]:
    """(z0, z1, top): bottom and top of the poured block of n spheres over an lx x ly floor and
    the top of the domain, 0.1 above the box or the block, whichever is higher."""
    sphere = 4.0 / 3.0 * math.pi * RADIUS ** 3
    z0 = 0.001
    z1 = max(z0 + 4 * RADIUS, z0 + n * sphere / (lx * ly * POUR_FRACTION))
    top = max(BOX_HEIGHT + 0.1, z1 + 0.1)
    return z0, z1, top


def box_bounds(n: int) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """(lo, hi) of the bench scene's domain for bed n (the same numbers scene_text writes)."""
    lx, ly = BEDS[n]
    return DOMAIN_LO, (lx + 0.01, ly + 0.01, pour_heights(n, lx, ly)[2])


def scene_text(n: int, dt: float, lx: float | None = None, ly: float | None = None,
               seed: int = 1, diagnostics_every: int = 100, particles: dict | None = None) -> str:
    """TOML of the benchmark bed: n spheres as a random block over the box floor (or the
    ``[[particles]]`` table ``particles`` instead of that block)."""
    from pdem.scene.writer import dump_toml
    if lx is None or ly is None:
        lx, ly = BEDS[n]
    z0, z1, top = pour_heights(n, lx, ly)
    planes = [("floor", (0.0, 0.0, 0.0), (0.0, 0.0, 1.0)),
              ("left", (0.0, 0.0, 0.0), (1.0, 0.0, 0.0)),
              ("right", (lx, 0.0, 0.0), (-1.0, 0.0, 0.0)),
              ("front", (0.0, 0.0, 0.0), (0.0, 1.0, 0.0)),
              ("back", (0.0, ly, 0.0), (0.0, -1.0, 0.0))]
    doc = {
        "simulation": {"dt": dt, "duration": 1.0, "gravity": [0.0, 0.0, -9.81]},
        "domain": {"lo": list(DOMAIN_LO), "hi": [lx + 0.01, ly + 0.01, top]},
        "contact": {"normal": "hertz", "damping": "restitution", "tangential": "mindlin",
                    "rolling": "none", "stiffness_reduction": STIFFNESS_REDUCTION},
        "materials": MATERIALS,
        "interactions": [{"materials": list(pair), "restitution": RESTITUTION, "friction": FRICTION}
                         for pair in (("alumina", "alumina"), ("alumina", "glass"))],
        "walls": [{"name": name, "kind": "plane", "point": list(point), "normal": list(normal),
                   "material": "glass"} for name, point, normal in planes],
        "particles": [particles if particles is not None else
                      {"material": "alumina", "radius": RADIUS, "count": n,
                       "arrangement": "random",
                       "region": {"lo": [0.0, 0.0, z0], "hi": [lx, ly, z1]}, "seed": seed}],
        "output": {"interval": 1.0, "diagnostics_every": diagnostics_every, "progress_every": 1e9},
    }
    return (f"# pdem benchmark bed: {n} alumina spheres (6 mm) poured into a {lx} x {ly} x "
            f"{BOX_HEIGHT} m glass box\n" + dump_toml(doc))


def bed_path(n: int) -> Path:
    return CACHE / f"bed_{n}.npz"


def locality_order(pos):
    """Row order of pdem's rebuild (pdem.engine.state.sorted_for_locality): cells of the ghost width
    (2R + skin), x-major, stable within a cell."""
    import numpy as np
    cell = 2.0 * RADIUS + 0.3 * RADIUS
    c = np.clip(np.floor((pos - np.array(DOMAIN_LO)) / cell).astype(np.int64), 0, None)
    dims = c.max(axis=0) + 1
    key = (c[:, 0] * dims[1] + c[:, 1]) * dims[2] + c[:, 2]
    return np.lexsort((np.arange(len(pos)), key))


def bed_file(n: int, keep_velocities: bool = False, layout: str = "sorted") -> Path:
    """The cached settled bed of n particles as a CSV packing (pdem.io.packing) in the row
    order of ``layout``, with zero velocities unless asked; written when missing or older
    than the bed."""
    import numpy as np
    from pdem.io.packing import write_csv_packing

    path = CACHE / f"bed_{n}_{layout}{'_v' if keep_velocities else ''}.csv"
    if path.exists() and path.stat().st_mtime >= bed_path(n).stat().st_mtime:
        return path
    data = np.load(bed_path(n))
    pos = np.ascontiguousarray(data["position"], dtype=np.float64)
    # "sorted": the row order pdem itself gives after a rebuild; the constructor does not sort,
    # and a settled bed may go thousands of steps without a rebuild, so an id-ordered (spatially
    # random) bed would be timed with a random memory layout
    order = locality_order(pos) if layout == "sorted" else np.arange(len(pos))
    zero = np.zeros((len(pos), 3))
    write_csv_packing(path, {"position": pos[order],
                             "velocity": data["v"][order] if keep_velocities else zero,
                             "omega": data["omega"][order] if keep_velocities else zero})
    return path


def settled_simulation(n: int, dt: float, comm, keep_velocities: bool = False,
                       layout: str = "sorted"):
    """A Simulation of the cached settled bed of n particles (zero velocities unless asked),
    loaded through ``[[particles]] file = ...`` with ``overlaps = "allow"`` (a settled bed is
    in contact with itself and the floor).

    ``layout = "sorted"``: particles renumbered in spatial cell order (as pdem orders rows after
    a rebuild); ``"id"``: the cached order (pour ids, spatially random)."""
    from pdem.engine.simulation import Simulation
    from pdem.scene import parse_scene

    lx, ly = BEDS[n]
    block = {"file": str(bed_file(n, keep_velocities, layout)), "format": "csv",
             "material": "alumina", "radius": RADIUS, "overlaps": "allow"}
    # the domain of a one-sphere pour (top 0.1 above the box), as the bed has always been timed in
    scene = parse_scene(scene_text(1, dt, lx, ly, particles=block), source=f"<bench bed {n}>",
                        name=f"bed{n}")
    # no start-up impact check: the bed is timed at the paper's step on purpose (a settled bed
    # has no 3 m/s impacts; the check refuses that step for them)
    return Simulation(scene, comm, dt=dt, check_impacts=False)
