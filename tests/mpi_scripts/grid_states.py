"""Run a scene for N steps once per brick grid on however many ranks mpiexec gives, save each
global state (rank 0).

usage: grid_states.py SCENE STEPS OUTDIR GRID [GRID ...]

GRID is ``auto`` (the grid pdem chooses) or ``PXxPYxPZ`` (``[decomposition] grid`` set to it);
each run writes OUTDIR/state_GRID.npz with everything run_state.py saves, the grid included.
One launch serves several grids, so the processes start (and load the compiled kernels) once.
"""
import sys
from pathlib import Path

import numpy as np

from decomposition import world_comm
from pdem.engine.simulation import Simulation
from pdem.scene import load_scene


def main():
    scene_path, steps, outdir = sys.argv[1], int(sys.argv[2]), Path(sys.argv[3])
    comm = world_comm()
    for grid in sys.argv[4:]:
        sets = [] if grid == "auto" else [f"decomposition.grid=[{grid.replace('x', ', ')}]"]
        sim = Simulation(load_scene(scene_path, sets), comm, check_impacts=False)
        for _ in range(steps):
            sim.advance()
        diag = sim.diagnostics()
        state = sim.global_state()
        meta = sim.restart_metadata()
        sim.decomp.close()
        if comm.rank == 0:
            np.savez(outdir / f"state_{grid}.npz", size=comm.size, contacts=diag["contacts"],
                     particles=diag["particles"], **meta, **state)
            cuts = [np.round(c, 4).tolist() for c in sim.decomp.layout.cuts]
            print(f"ranks {comm.size} grid {sim.decomp.layout.grid} rebuilds {sim.rebuilds} "
                  f"contacts {diag['contacts']} particles {diag['particles']} cuts {cuts}",
                  flush=True)


if __name__ == "__main__":
    main()
