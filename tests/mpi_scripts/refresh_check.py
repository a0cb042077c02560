"""The compiled ghost refresh (decomposition.compiled) against the Python one, on every rank.

usage: refresh_check.py SCENE STEPS GRID [GRID ...]

For each grid (``auto`` or ``PXxPYxPZ``), a scene is stepped STEPS steps by ``advance()``; then
the owned rows of position, velocity (and angular velocity) get new random values, and the
ghost rows are refreshed twice from them: by ``BrickDecomposition.refresh_ghosts`` and, from
ghost rows overwritten with NaN, by ``refresh_ghost_rows`` over the plan's tables. Both must
hold the same bits. The first grid is checked once more on a communicator of the same processes
with the ranks in reverse order (``Split``), which ``compiled_kernels`` serves too: kernels
sending along world ranks would send to the wrong peers there. Rank 0 prints one line per
check: ``grid G ghosts N stages S self-sends K same B spin P comm world|reversed``.
"""
import sys

import numpy as np

from decomposition import MpiComm, compiled_kernels, world_comm
from pdem.engine.simulation import Simulation
from pdem.scene import load_scene


def check(scene_path, steps, grid, comm, kernels, name):
    sets = [] if grid == "auto" else [f"decomposition.grid=[{grid.replace('x', ', ')}]"]
    sim = Simulation(load_scene(scene_path, sets), comm, fused_steps=False, check_impacts=False)
    for _ in range(steps):
        sim.advance()
    n = sim.n_owned
    fields = sim.contact.ghost_refresh_fields
    rng = np.random.default_rng(17 + comm.rank)
    for f in fields:
        sim.local[f][:n] = rng.normal(size=(n, 3))
    sim.decomp.refresh_ghosts(sim._owned_views, fields, sim._ghost_views)
    python = {f: sim.local[f][n:].copy() for f in fields}
    for f in fields:
        sim.local[f][n:] = np.nan
    sides, stage_sides, rows = sim.decomp.ghost_tables()
    send, recv = kernels.refresh_buffers(sides, sim.rotation)
    err = kernels.refresh_ghost_rows(kernels.call_table(comm), sides, stage_sides, rows, send,
                                     recv, n,
                                     sim.local["position"], sim.local["velocity"], sim._omega)
    same = err == 0 and all(np.array_equal(python[f], sim.local[f][n:]) for f in fields)
    ghosts = comm.allreduce(sim.n_local - n, "sum")
    self_sends = comm.allreduce(int(np.sum(sides[:, 0] == comm.rank)), "sum")
    all_same = comm.allreduce(int(same), "min")
    sim.decomp.close()
    if comm.rank == 0:
        print(f"grid {'x'.join(map(str, sim.decomp.layout.grid))} ghosts {ghosts} stages "
              f"{len(stage_sides) - 1} self-sends {self_sends} same {all_same} spin "
              f"{int(sim.rotation)} comm {name}", flush=True)


def main():
    scene_path, steps = sys.argv[1], int(sys.argv[2])
    comm = world_comm()
    kernels = compiled_kernels(comm)
    assert kernels is not None, "the compiled exchanges do not serve the world communicator"
    reversed_comm = MpiComm(comm.comm.Split(0, comm.size - 1 - comm.rank))
    assert compiled_kernels(reversed_comm) is kernels, "a split communicator is not served"
    for grid in sys.argv[3:]:
        check(scene_path, steps, grid, comm, kernels, "world")
    check(scene_path, steps, sys.argv[3], reversed_comm, kernels, "reversed")
    reversed_comm.comm.Free()


if __name__ == "__main__":
    main()
