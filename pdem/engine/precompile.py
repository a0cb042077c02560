"""Compile every Numba kernel a run uses into its disk cache, ahead of the first run.

pdem's kernels are ``@njit(cache=True)``: the first process that calls one compiles it (for a
two-sphere scene about 30 CPU seconds of Numba's compiler, almost all of it before step 0) and
writes machine code next to the module (``__pycache__/*.nbi``, ``*.nbc``); later processes load
it in well under a second. This module makes that first compilation happen before the first run:
it runs each embedded scene through the engine (``Simulation``, so the start-up impact check of
the time step too) for a few steps, on one rank, without output, until a neighbour-list rebuild
and a pour insertion have happened. Every kernel is then compiled for the argument types the
engine passes (one signature each: the sub-models are run-time arguments, so one compilation
serves every contact model), and any later run of any scene finds them in the cache.

The wheel build (``setup.py``: ``python -m pdem.engine.precompile`` on the built package) runs it,
so ``pip install .`` compiles on the machine that installs and ships the cache in the wheel.

Why such a cache is sound, and when it is not used (``numba.core.caching``): an entry is found
by the kernel's signature, the bytecode hash of its Python function and the target machine
(LLVM triple, CPU name and CPU feature string, ``codegen.magic_tuple``); the index is valid only
for the Numba version and the source file it was written for. Numba 0.68 stamps the source by
its content (SHA-256), so the cache stays valid when pip copies the files into site-packages;
older Numba stamps it by modification time, which the install changes, and ignores it. A
wheel built on another CPU, by another Numba version or from other sources is therefore never
loaded: Numba compiles as if there were no cache. The machine code is the one the JIT would
produce on this machine, so results are bit for bit those of a JIT-compiled run. Numba reads the
in-tree cache only when the package's ``__pycache__`` folders are writable (it checks by creating
a file); otherwise it uses its user-wide cache and compiles once there.

``python -m pdem.engine.precompile`` prints what it did; it needs numpy and numba only.
"""
from __future__ import annotations

import sys
import time

from pdem.engine.loads import contact_frame
from pdem.scene import SceneError, list_embedded_scenes, load_scene

# steps run per scene at most; a scene stops earlier once it has rebuilt (and inserted, if it pours)
MAX_STEPS = 400


def _exercise(name: str, simulation_class) -> dict:
    """Build the embedded scene ``name`` and step it until every kernel of a run has run."""
    scene = load_scene(name)
    sim = simulation_class(scene)
    pours = sim.inserter is not None
    diag_every = max(1, min(scene.output.diagnostics_every, 50))
    sim.diagnostics()
    sim.check_energy()
    steps = 0
    while steps < MAX_STEPS and not (sim.rebuilds > 0 and (sim.next_id > 0 or not pours)):
        # as the driver steps (pdem.engine.stepping: the compiled quiet steps on one rank)
        steps += sim.advance_up_to(min(diag_every - steps % diag_every, MAX_STEPS - steps))
        if steps % diag_every == 0:
            sim.diagnostics()
            sim.check_energy()
    sim.check_stability()
    contact_frame(sim)   # its wall kernel, for scenes with [output] contacts = true
    return {"scene": name, "steps": steps, "rebuilds": sim.rebuilds, "particles": sim.next_id}


def precompile(scenes=None, log=print) -> list:
    """Run ``scenes`` (default: every embedded scene) as :func:`_exercise` does; returns one
    dict per scene (scene, steps, rebuilds, particles, seconds)."""
    from pdem.engine.simulation import Simulation
    names = scenes if scenes is not None else [n for n, _ in list_embedded_scenes()]
    rows = []
    for name in names:
        t0 = time.perf_counter()
        try:
            row = _exercise(name, Simulation)
        except SceneError as exc:
            log(f"  {name}: skipped ({exc})")
            continue
        row["seconds"] = time.perf_counter() - t0
        log(f"  {name}: {row['steps']} steps, {row['rebuilds']} rebuild(s), "
            f"{row['seconds']:.1f} s")
        rows.append(row)
    return rows


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    t0 = time.perf_counter()
    print("pdem: compiling the Numba kernels into their cache")
    precompile(argv or None)
    print(f"pdem: kernels compiled and cached in {time.perf_counter() - t0:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
