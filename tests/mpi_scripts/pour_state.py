"""Run a pour scene (one with [[inlets]]) for N steps on however many ranks mpiexec gives and save
the global state, the insertion history and the inserter's checkpoint state (rank 0).

usage: pour_state.py SCENE STEPS OUT.npz
"""
import sys

import numpy as np

from decomposition import world_comm
from pdem.scene import load_scene
from pdem.engine.simulation import Simulation


def main():
    scene_path, steps, out = sys.argv[1], int(sys.argv[2]), sys.argv[3]
    comm = world_comm()
    sim = Simulation(load_scene(scene_path), comm)
    for _ in range(steps):
        sim.advance()
    diag = sim.diagnostics()
    state = sim.global_state()
    ins = sim.inserter
    hist = np.array([[h["step"], h["inlet"], h["requested"], h["inserted"], h["accepted"]]
                     for h in ins.history], np.int64).reshape(-1, 5)
    gaps = np.array([h["min_gap"] for h in ins.history], float)
    # every rank must hold the same insertion state
    states = comm.allgather(ins.state_json())
    counts = comm.allgather(int(sim.next_id))
    if comm.rank == 0:
        assert all(s == states[0] for s in states), "insertion state differs between ranks"
        assert all(c == counts[0] for c in counts), "next_id differs between ranks"
        np.savez(out, size=comm.size, grid=sim.decomp.layout.grid, contacts=diag["contacts"],
                 particles=diag["particles"], next_id=sim.next_id,
                 inserted=ins.inserted, requested=ins.requested, history=hist, min_gaps=gaps,
                 insertion_state=np.array(states[0]), rebuilds=sim.rebuilds, **state)
        print(f"ranks {comm.size} particles {diag['particles']} contacts {diag['contacts']} "
              f"inserted {ins.inserted}/{ins.requested} grid {sim.decomp.layout.grid} cuts "
              f"{[np.round(c, 4).tolist() for c in sim.decomp.layout.cuts]}")


if __name__ == "__main__":
    main()
