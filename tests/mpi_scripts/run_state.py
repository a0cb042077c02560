"""Run a scene for N steps on however many ranks mpiexec gives, save the global state (rank 0).

usage: run_state.py SCENE STEPS OUT.npz [RESTART.npz]

With RESTART.npz (a file this script wrote), the run continues from that state instead of the
scene's initial particles. The saved file holds everything ``Simulation(restart=...)`` needs.
"""
import sys

import numpy as np

from decomposition import world_comm
from pdem.scene import load_scene
from pdem.engine.simulation import Simulation


def main():
    scene_path, steps, out = sys.argv[1], int(sys.argv[2]), sys.argv[3]
    restart = dict(np.load(sys.argv[4])) if len(sys.argv) > 4 else None
    comm = world_comm()
    sim = Simulation(load_scene(scene_path), comm, restart=restart)
    for _ in range(steps):
        sim.advance()
    diag = sim.diagnostics()
    state = sim.global_state()
    meta = sim.restart_metadata()
    if comm.rank == 0:
        np.savez(out, size=comm.size, contacts=diag["contacts"],
                 **{k: v for k, v in meta.items()}, **state)
        cuts = [np.round(c, 4).tolist() for c in sim.decomp.layout.cuts]
        print(f"ranks {comm.size} rebuilds {sim.rebuilds} contacts {diag['contacts']} "
              f"particles {diag['particles']} grid {sim.decomp.layout.grid} cuts {cuts}")


if __name__ == "__main__":
    main()
