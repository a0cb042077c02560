"""Throughput benchmark of pdem on a settled dense bed of 6 mm alumina spheres.

What it measures
----------------
Particle-steps per second (N x steps / wall seconds) of ``pdem.engine.driver.run_simulation``
(the driver the CLI uses, without file output: diagnostics and the energy check every
``output.diagnostics_every`` = 100 steps, as in a normal run) on a SETTLED bed:

* alumina spheres, radius 3 mm, rho 4000, E 380 GPa, G 154 GPa, nu 0.23; glass walls (rho 2500,
  E 70 GPa, G 28 GPa, nu 0.25); E and G divided by 10 (``stiffness_reduction = 10``);
  Hertz-Mindlin with tangential history, restitution 0.9, friction 0.092, gravity;
* each bed is poured into its own open-topped glass box (floor + 4 side planes), never tiled:
  N = 4000 in 0.2 x 0.03 x 0.3 m, 32000 in 0.8 x 0.06 x 0.3 m, 128000 in 1.6 x 0.12 x 0.3 m
  (x longest, so the slabs are cut along x);
* pouring: a random block at packing fraction 0.25 filling the box up to ~0.3 m, run at
  dt = 5e-6 s until the largest particle kinetic energy is below ``--settle-ke`` (after at least
  ``--settle-min`` s) or ``--settle-max`` s of simulated time; the settled state is cached in
  ``bench-cache/bed_<N>.npz`` (pouring on 2 ranks gives the same bed bit for bit as on 1);
* timing: the cached positions are loaded with zero velocities and no springs, a warm-up of
  ``--warmup`` steps lets the bed relax and rebuild its springs, then ``--repeats`` windows of
  ``--steps`` steps are timed (barrier before and after each); the table gives the median,
  the contacts per particle seen in the timed windows (2 x pair contacts / N; wall contacts / N
  separately), the phase breakdown from ``Simulation.timers`` and peak RSS.

The settled positions overlap a little (they are in contact), so the bed is loaded as a
``[[particles]] file = "bench-cache/bed_<N>_<layout>.csv"`` block (``format = "csv"``, written
from the cached bed with every double exact) with ``overlaps = "allow"``.

Usage
-----
    python scripts/bench [--sizes 4000,32000] [--ranks 1,2] [--steps N] [--repeats R]
                         [--rounds K] [--dt 5e-6[,1e-5]] [--layout sorted[,id]]
                         [--probe SECONDS] [--json FILE] [--update-benchmarks]
    python scripts/bench --vs liggghts,lammps [--sizes 4000,32000] [--ranks 1,2] [--rounds 3]
                         [--json FILE] [--update-benchmarks]
    python scripts/bench --scene sandpile|FILE [--vs liggghts] [--set KEY=VALUE] [--ranks 1,2]
                         [--rounds R] [--duration S] [--rest-ke J] [--out DIR]
                         [--update-benchmarks]
    python scripts/bench --scene chute --vs lammps [--ranks 1,2] [--rounds R] [--steps N]
                         [--out DIR] [--update-benchmarks]

``--rounds K`` launches each rank count K times, alternating (1, 2, 1, 2, ...), and pools the
windows, so that drifts of a shared machine's load hit every rank count alike. Each window also
records each rank's CPU time; "CPU share" (CPU s / wall s) below 1 flags windows in which other
processes took the cores. ``--probe S`` runs each bed S simulated seconds per dt afterwards
(energy monitor on) and reports the largest particle kinetic energy: a stability check of dt.

``--vs liggghts[,lammps]`` times LIGGGHTS and/or LAMMPS (Debian packages ``liggghts``, ``lammps``;
binaries ``liggghts``, ``lmp``; when one is missing the script asks whether to install it with
apt-get if it runs in a terminal, installs it without asking under ``--install``, and otherwise
stops with the command to run) on the same bed instead: the bed is written as a LAMMPS data file
(``bench-cache/vs/bed_<N>.data``, rows in pdem's sorted order) with an input script per code
(same box, walls, materials, dt, skin, warm-up and windows; LAMMPS' gran/hertz/history
coefficients from ``lammps_hertz_coefficients``), launches alternate pdem, LIGGGHTS, LAMMPS,
pdem, ... (``--rounds`` pairs) per rank count, the other codes are timed from their ``Loop time``
lines, and after the warm-up and at the last step their KE and contact counts are compared with
pdem's diagnostics (``--contact-tol``, ``--wall-tol``, ``--speed-tol``, ``--speed-floor``; see
``vs_check``). They link Open MPI, so they always run under ``mpirun.openmpi -np R`` (never the
venv's MPICH ``mpiexec``). ``--update-benchmarks`` then rewrites the "pdem vs LIGGGHTS and
LAMMPS" block of BENCHMARKS.md.

``--scene NAME_OR_FILE`` runs a whole pdem scene (pouring included) as ``pdem run`` does, timed
per phase (pouring / settling / at rest, derived from the scene: ``scene_bench``), and with
``--vs liggghts`` against LIGGGHTS on the input written from the scene (``scene_input``: walls,
rectangles as STL meshes, inlets with pdem's batches, the model; scenes it cannot express are
refused with the features named), interleaved per ``--rounds`` and ``--ranks``; tables, CSV and
JSON go to ``--out`` (``scene_report``), ``--update-benchmarks`` rewrites the "Whole scene"
block of BENCHMARKS.md. ``--scene chute --vs lammps`` (a scene without walls or inlets, one
material, equal spheres) runs pdem and LAMMPS's ``pair_style gran/hooke/history`` for
``--steps`` steps from pdem's own step-0 state (``pdem export``), with the fixed particles
under ``fix freeze`` and the periodic axes as ``boundary p`` (``scene_lammps_input``), launches
interleaved per ``--rounds`` and ``--ranks``, and reports particle-steps/s of both, the median
of the per-pair speed ratios and the layer's mean x velocity and kinetic energy at the end
(``scene_lammps``; ``--update-benchmarks`` rewrites the "chute against LAMMPS" block).

Ranks > 1 run as ``mpiexec -n R python scripts/bench --worker time ...`` subprocesses (the
mpiexec next to the Python executable, from the ``mpich`` wheel); rank 0 prints one line
``BENCH_JSON {...}``. Parallel efficiency = throughput(R ranks) / (R x throughput(1 rank)) from
the same invocation.

Modules: ``beds`` (the bench scene, the cached beds, a Simulation of a settled bed),
``workers`` (the processes that pour, time and probe, and their launch), ``driver`` (the pdem
benchmark), ``other_codes`` (LIGGGHTS and LAMMPS: data files, inputs, logs, runs),
``compare`` (``--vs``: pdem against them), ``report`` (summaries, tables, BENCHMARKS.md),
``scene_input`` (the LIGGGHTS input of a scene), ``scene_bench`` (``--scene``: phases, the pdem
worker, the LIGGGHTS launch, the interleaved rounds), ``scene_report`` (its tables and files),
``scene_lammps_input`` (the LAMMPS input of a scene), ``scene_lammps`` (``--scene --vs
lammps``: the export, the launches, the report),
``cli`` (the options). Importing the package imports none of them.
"""
