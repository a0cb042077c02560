"""Run scenes for N steps through the driver twice each on however many ranks mpiexec gives,
once with the compiled steps (pdem.core.rank_steps on several ranks) and once step by step
(``fused_steps=False``), and save both global states (rank 0).

usage: fused_state.py OUTDIR RUN [RUN ...], RUN = NAME:SCENE:STEPS:GRID

GRID is ``auto`` or ``PXxPYxPZ`` (``[decomposition] grid``). One launch serves several runs, so
the processes start (and compile the parallel steps) once. Writes OUTDIR/NAME_fused.npz and
OUTDIR/NAME_stepwise.npz: the global state, the step
count, rebuilds, the particle count given so far (next_id), the time the compiled calls took
(``steps`` timer, summed over ranks), the ghost rows at the end (all ranks) and the last diagnostics row; a run stopped by an
InstabilityError saves its step and message (``failure``) instead of the row (the time step is
not checked: ``force``).
"""
import json
import sys
from pathlib import Path

import numpy as np

from decomposition import world_comm
from pdem.engine.driver import run_simulation
from pdem.engine.monitor import InstabilityError
from pdem.engine.simulation import Simulation
from pdem.scene import load_scene


def main():
    outdir = Path(sys.argv[1])
    comm = world_comm()
    for run in sys.argv[2:]:
        tag, scene_path, steps, grid = run.split(":")
        sets = [] if grid == "auto" else [f"decomposition.grid=[{grid.replace('x', ', ')}]"]
        both(comm, tag, load_scene(scene_path, sets), int(steps), outdir)


def both(comm, tag, scene, steps, outdir):
    for name, fused in ((f"{tag}_fused", True), (f"{tag}_stepwise", False)):
        sim = Simulation(scene, comm, fused_steps=fused, check_impacts=False, force=True)
        try:
            summary = run_simulation(sim, steps, None, log=lambda *a, **k: None,
                                     write_frames=False)
            row = {k: v for k, v in summary.last_diagnostics.items() if k != "wall_seconds"}
            failure = ""
        except InstabilityError as exc:
            row, failure = {}, f"step {sim.step}: {exc}"
        state = sim.global_state()
        steps_time = comm.allreduce(sim.timers["steps"], "sum")
        fused_here = comm.allgather(bool(sim._fused))
        ghosts = comm.allreduce(sim.n_local - sim.n_owned, "sum")
        sim.decomp.close()
        if comm.rank == 0:
            np.savez(outdir / f"{name}.npz", size=comm.size, step=sim.step,
                     rebuilds=sim.rebuilds, next_id=sim.next_id, steps_time=steps_time, ghosts=ghosts,
                     fused=all(fused_here), grid=np.array(sim.decomp.layout.grid),
                     diagnostics=json.dumps(row, sort_keys=True), failure=failure, **state)
            print(f"{name}: ranks {comm.size} grid {sim.decomp.layout.grid} step {sim.step} "
                  f"rebuilds {sim.rebuilds} particles {row.get('particles')} "
                  f"steps timer {steps_time:.3f} s", flush=True)


if __name__ == "__main__":
    main()
