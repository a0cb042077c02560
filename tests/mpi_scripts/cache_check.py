"""Whether a parallel run compiles anything, or loads every kernel from Numba's disk cache.

usage: cache_check.py SCENE STEPS

The scene runs STEPS steps through the driver with the compiled steps (pdem.core.rank_steps) on
a communicator of the same processes with the ranks in reverse order (``Split``), then step by
step on the world communicator; both global states must hold the same bits. Rank 0 prints
``compiled N loaded H same B``: N the kernels of pdem and decomposition compiled in this process
on any rank (Numba's cache misses, their names after it), H the compiled steps' kernel loaded
from the cache (hits of ``quiet_steps_ranks``, summed over ranks), B 1 when the states agree.
"""
import sys

import numpy as np
from numba.core.registry import CPUDispatcher

from decomposition import MpiComm, world_comm
from pdem.engine.driver import run_simulation
from pdem.engine.simulation import Simulation
from pdem.scene import load_scene


def compiled_here():
    """Names of the Numba kernels of pdem and decomposition compiled in this process."""
    names = set()
    for mod_name, mod in list(sys.modules.items()):
        if mod is None or not mod_name.startswith(("pdem", "decomposition")):
            continue
        for name, obj in list(vars(mod).items()):
            if isinstance(obj, CPUDispatcher) and sum(obj.stats.cache_misses.values()):
                names.add(f"{obj.py_func.__module__}.{name}")
    return names


def run(scene, steps, comm, fused):
    sim = Simulation(scene, comm, fused_steps=fused, check_impacts=False, force=True)
    run_simulation(sim, steps, None, log=lambda *a, **k: None, write_frames=False)
    state = sim.global_state()
    assert sim._fused == fused
    sim.decomp.close()
    return state


def main():
    scene, steps = load_scene(sys.argv[1]), int(sys.argv[2])
    world = world_comm()
    reversed_comm = MpiComm(world.comm.Split(0, world.size - 1 - world.rank))
    # each state on its communicator's rank 0: the fused one on the last world rank
    fused = world.bcast(run(scene, steps, reversed_comm, True), root=world.size - 1)
    stepwise = world.bcast(run(scene, steps, world, False), root=0)
    same = (fused.keys() == stepwise.keys()
            and all(np.array_equal(fused[k], stepwise[k]) for k in stepwise))
    from pdem.core.rank_steps import quiet_steps_ranks
    loaded = world.allreduce(sum(quiet_steps_ranks.stats.cache_hits.values()), "sum")
    names = sorted(set().union(*world.allgather(compiled_here())))
    all_same = world.allreduce(int(same), "min")
    reversed_comm.comm.Free()
    if world.rank == 0:
        print(f"compiled {len(names)} loaded {loaded} same {all_same} {' '.join(names)}",
              flush=True)


if __name__ == "__main__":
    main()
