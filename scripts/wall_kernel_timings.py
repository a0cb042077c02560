"""The wall kernel of a scene, timed on one state, for comparing checkouts of pdem.

    PYTHONPATH=CHECKOUT python scripts/wall_kernel_timings.py SCENE STEPS [REPEATS]

Builds the embedded or given SCENE on one rank, advances it STEPS steps, then times the wall
kernel that scene's simulation calls (``pdem.core.forces.wall_forces`` for plane, cylinder and
rectangle walls, ``pdem.core.mesh_walls.mesh_wall_forces`` with a mesh,
``pdem.core.moving_walls.moving_wall_forces`` when walls move) on copies of that state's
arrays: the minimum over REPEATS (default 300) of the mean of 5 back-to-back calls, in
microseconds. It also prints a SHA-256 of the forces and springs one call writes, so that two
checkouts can be seen to give the same bits. Used for BENCHMARKS.md, "One staging of a wall
contact for the three wall kernels".
"""
import hashlib
import sys

from decomposition import SelfComm
from pdem.engine.simulation import Simulation
from pdem.scene import load_scene
from pdem.core.moving_walls import moving_wall_forces

from kernel_timings import best_us   # scripts/: the same timing as the other kernels'


def main(argv):
    if len(argv) < 3:
        print(__doc__)
        return 2
    scene, steps = argv[1], int(argv[2])
    repeats = int(argv[3]) if len(argv) > 3 else 300
    sim = Simulation(load_scene(scene), SelfComm(), log=lambda *a, **k: None)
    while sim.step < steps:
        sim.advance_up_to(steps - sim.step)
    loc = sim.local
    moving = not sim._static_kernel
    kernel = moving_wall_forces if moving else sim._wall_kernel
    extra = (sim.wall_motion.table,) if moving else ()

    def arrays():
        return (sim.n_owned, sim.wall_start, sim.wall_index, loc["position"], loc["velocity"],
                sim._omega, loc["radius"], loc["mass"], loc["material"], sim.params,
                sim.contact.normal_id, sim.contact.tangential_id, sim.contact.rolling_id,
                sim.dt, sim.wall_geometry, sim.wall_hist_flat.copy(),
                sim.wall_force.copy()) + extra

    once = arrays()
    result = kernel(*once)
    digest = hashlib.sha256(once[-1 - len(extra)].tobytes() + once[-2 - len(extra)].tobytes()
                            + repr(result).encode()).hexdigest()[:16]
    args = arrays()
    print(f"scene={scene} step={sim.step} N={sim.n_owned} entries={len(sim.wall_index)} "
          f"kernel={kernel.__name__} us={best_us(lambda: kernel(*args), repeats, 5):.2f} "
          f"sha256={digest}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
