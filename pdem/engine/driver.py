"""The run loop around a :class:`pdem.engine.simulation.Simulation`: the schedule of diagnostics
rows, frames and checkpoints, the progress line, SIGINT/SIGTERM handling, and the summary of
the run (:class:`RunSummary`)."""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path

from pdem.engine.simulation import Simulation
from pdem.scene import source_text
from pdem.engine.loads import CONTACT_FIELDS, contact_frame
from pdem.engine.state import frame_fields, write_checkpoint_collective


@dataclass
class RunSummary:
    """What one :func:`run_simulation` call did: steps, simulated time [s], wall time [s], the
    particles present at the end (``rank_counts`` per rank), ``particle_steps`` (the particles
    present in each step, summed over the steps and ranks), removals (``removed_ids`` sorted),
    the last diagnostics row and the timers (seconds per part of the step; ``insertion`` is the
    part of ``rebuild`` spent in the inserter); ``interrupted`` is the signal number
    (``signal.SIGINT``/``SIGTERM``) that stopped it early, or None; ``checkpoint`` the
    checkpoint file written last (None if none)."""
    steps: int
    time: float
    wall_seconds: float
    particles: int
    removed: int
    removed_ids: list
    rank_counts: list
    last_diagnostics: dict = field(default_factory=dict)
    timers: dict = field(default_factory=dict)
    interrupted: int | None = None
    checkpoint: Path | None = None
    particle_steps: int | None = None

    @property
    def particle_steps_per_second(self) -> float:
        """Particle-steps per wall second: ``particle_steps`` (a pour counts the particles each
        step had, not the final count); without it, the final count times the steps."""
        done = self.particle_steps if self.particle_steps is not None else self.particles * self.steps
        return done / self.wall_seconds if self.wall_seconds > 0 else 0.0


def format_progress(row: dict, steps_per_second: float, eta: float) -> str:
    """One progress line: step, time, particles, max KE, total KE, contacts, overlap, speed, ETA."""
    return (f"step {row['step']:>8d}  t = {row['time']:.4f} s  particles {row['particles']:>7d}  "
            f"max KE {row['max_kinetic_energy']:.3e} J  total KE {row['total_kinetic_energy']:.3e} J  "
            f"contacts {row['contacts'] + row['wall_contacts']:>7d}  overlap {row['max_overlap_ratio']:.2e}  "
            f"imbalance {row['imbalance']:.2f}  {steps_per_second:,.0f} steps/s  ETA {eta:,.0f} s")


def run_simulation(sim: Simulation, n_steps: int, out_dir: Path | None, *, log=print,
                   write_frames: bool = True, restarted: bool = False,
                   checkpoints: bool = True, handle_signals: bool = True,
                   on_row=None) -> RunSummary:
    """Advance ``sim`` by ``n_steps`` steps, writing diagnostics.csv, particle frames,
    walls.vtu (and, when walls move, walls_<step>.vtu per frame with walls.pvd) and
    checkpoint.h5 to ``out_dir`` (rank 0 writes; every rank must call this).

    Frames (formats ``output.formats``: XDMF 3 + HDF5 and/or VTU + PVD, gathered to rank 0,
    no ghosts, sorted by id) at the first step, every ``output.interval`` and at the end; a
    diagnostics row every ``output.diagnostics_every`` steps and at the end; a checkpoint every
    ``output.checkpoint_interval`` (if set) and at the end (``checkpoints=False``: none).

    ``restarted``: ``sim`` continues a checkpoint; the diagnostics log and the frame files in
    ``out_dir`` are kept up to (not including) the checkpoint's step and appended to, and the
    first row/frame is only written where an uninterrupted run would have written one, so the
    output equals that of an uninterrupted run.

    ``handle_signals``: while running, SIGINT/SIGTERM (main thread only) set a flag that is
    checked, collectively, at every diagnostics step; the run then writes a last row, frame and
    checkpoint and stops early. The summary tells which signal.

    ``on_row(row)``, if given, is called on every rank with each diagnostics row (the same row
    everywhere), after it is logged and the energy checked: a caller's hook for what happens
    between rows (``scripts/bench`` times the phases of a scene with it)."""
    from pdem.io import (DiagnosticsLog, VtuContactWriter, VtuParticleWriter, VtuWallWriter,
                         XdmfParticleWriter, write_walls_vtu)

    scene = sim.scene
    root = sim.rank == 0
    comm = sim.comm
    out_dir = Path(out_dir) if out_dir is not None else None
    frame_every = max(1, int(round(scene.output.interval / sim.dt)))
    diag_every = scene.output.diagnostics_every
    ckpt_interval = scene.output.checkpoint_interval
    ckpt_every = (max(1, int(round(ckpt_interval / sim.dt))) if ckpt_interval is not None
                  else None)
    extra = tuple(scene.output.extra_fields)
    do_frames = write_frames and out_dir is not None
    start_step = sim.step
    end_step = start_step + n_steps
    writers = []
    wall_writer = None    # moving walls: their geometry in every frame
    contact_writer = None
    log_csv = None
    if root and out_dir is not None:
        out_dir.mkdir(parents=True, exist_ok=True)
        log_csv = DiagnosticsLog(out_dir / "diagnostics.csv", sim.diagnostic_columns,
                                 append=restarted, restart_step=start_step - 1 if restarted else None)
        if do_frames:
            cut = sim.time if restarted else None
            for fmt in scene.output.formats:
                cls = XdmfParticleWriter if fmt == "xdmf" else VtuParticleWriter
                writers.append(_open_frame_writer(cls, out_dir, cut, log))
            if scene.output.contacts:
                # a continuation keeps the frame of its first step: the forces restored with
                # the checkpoint do not give the contacts (pdem.engine.loads), the first part
                # of the run wrote them
                contact_writer = _open_frame_writer(
                    VtuContactWriter, out_dir, None if cut is None else cut + 0.5 * sim.dt, log)
            walls = sim.walls.as_dicts()
            if walls:
                write_walls_vtu(out_dir / "walls.vtu", walls, scene.domain.lo, scene.domain.hi)
            if sim.wall_motion is not None:
                wall_writer = VtuWallWriter(out_dir, scene.domain.lo, scene.domain.hi, cut)
    ckpt_path = out_dir / "checkpoint.h5" if (out_dir is not None and checkpoints) else None
    ckpt_text = source_text(scene) if ckpt_path is not None and root else ""
    t_start = time.perf_counter()
    last_print = t_start
    last_row = None
    last_ckpt_step = None

    def diagnostics_row():
        row = sim.diagnostics()
        row["wall_seconds"] = time.perf_counter() - t_start
        if log_csv is not None:
            log_csv.write_row(row)
        sim.check_energy()  # after the row is on disk, so the evidence survives the stop
        if on_row is not None:
            on_row(row)
        return row

    def frame():
        t0 = time.perf_counter()
        data = frame_fields(sim, extra)
        if data is not None:
            for w in writers:
                w.write_frame(sim.step, sim.time, data)
        if wall_writer is not None:
            wall_writer.write_walls(sim.step, sim.time, sim.walls.as_dicts())
        if scene.output.contacts and not (restarted and sim.step == start_step):
            contacts = contact_frame(sim)
            if contact_writer is not None and contacts is not None:
                contact_writer.write_frame(sim.step, sim.time, contacts["end_a"],
                                           contacts["end_b"],
                                           {k: contacts[k] for k in CONTACT_FIELDS})
        sim.timers["output"] += time.perf_counter() - t0

    def checkpoint():
        nonlocal last_ckpt_step
        if ckpt_path is None or last_ckpt_step == sim.step:
            return
        t0 = time.perf_counter()
        write_checkpoint_collective(sim, ckpt_path, ckpt_text)
        sim.timers["output"] += time.perf_counter() - t0
        last_ckpt_step = sim.step

    stop = _StopFlag(handle_signals)
    interrupted = None
    first_particle_steps = sim.particle_steps   # this rank's owned particles, summed over steps
    with stop:
        if not restarted or start_step % diag_every == 0:
            last_row = diagnostics_row()
        if do_frames and (not restarted or start_step % frame_every == 0):
            frame()
        while sim.step < end_step:
            # up to the next step on which the loop has something to do (pdem.core.steps runs
            # the quiet steps between in one compiled call on one rank)
            nxt = min(end_step, (sim.step // diag_every + 1) * diag_every)
            if do_frames:
                nxt = min(nxt, (sim.step // frame_every + 1) * frame_every)
            if ckpt_every is not None:
                nxt = min(nxt, (sim.step // ckpt_every + 1) * ckpt_every)
            sim.advance_up_to(nxt - sim.step)
            at_end = sim.step == end_step
            diag_step = sim.step % diag_every == 0 or at_end
            if diag_step:
                last_row = diagnostics_row()
                if handle_signals:
                    signum = stop.signum if comm.size == 1 else comm.allreduce(stop.signum, "max")
                    if signum and not at_end:
                        interrupted = int(signum)
                        at_end = True
                now = time.perf_counter()
                if root and (now - last_print >= scene.output.progress_every or at_end):
                    done = sim.step - start_step
                    rate = done / (now - t_start)
                    log(format_progress(last_row, rate, (end_step - sim.step) / rate if rate else 0.0))
                    last_print = now
            if do_frames and (sim.step % frame_every == 0 or at_end):
                frame()
            if ckpt_every is not None and sim.step % ckpt_every == 0 and not at_end:
                checkpoint()
            if interrupted:
                break
        if last_row is None:  # a restart with 0 steps off the diagnostics grid: no row to log
            last_row = sim.diagnostics()
        sim.check_stability()
        checkpoint()
    if root and math.isfinite(sim.monitor.energy_growth_max):
        log(f"  energy monitor: largest rise of kinetic + gravitational energy above its start "
            f"{sim.monitor.energy_growth_max:+.3g} of the releasable energy (stops above "
            f"{scene.stability.energy_growth:g})")
    wall = time.perf_counter() - t_start
    counts = comm.allgather(sim.n_owned)
    particle_steps = sim.particle_steps - first_particle_steps
    particle_steps = comm.allreduce(particle_steps, "sum") if comm.size > 1 else particle_steps
    removed_ids = comm.gather(list(sim.removed_ids), root=0) if comm.size > 1 else [sim.removed_ids]
    all_removed = sorted(i for part in (removed_ids or []) for i in part)
    return RunSummary(steps=sim.step - start_step, time=sim.time, wall_seconds=wall,
                      particles=int(sum(counts)), removed=int(last_row["removed"]),
                      removed_ids=all_removed, rank_counts=counts, last_diagnostics=last_row,
                      timers=dict(sim.timers), interrupted=interrupted,
                      checkpoint=ckpt_path if last_ckpt_step is not None else None,
                      particle_steps=int(particle_steps))


def _open_frame_writer(cls, out_dir: Path, cut: float | None, log):
    """A frame writer; on a restart whose frame files were damaged (a run killed while writing
    a frame), those are moved aside (``NAME.damaged``) with a warning and a new series starts."""
    import os
    try:
        return cls(out_dir, append_after_time=cut)
    except Exception as exc:  # noqa: BLE001 - h5py/XML errors of a damaged file
        if cut is None:
            raise
        index = getattr(cls, "__name__", "")
        damaged = ([out_dir / "particles.h5"] if index == "XdmfParticleWriter" else
                   [out_dir / "contacts.pvd"] if index == "VtuContactWriter" else
                   [out_dir / "particles.pvd"])
        for p in damaged:
            if p.exists():
                os.replace(p, p.with_name(p.name + ".damaged"))
        log(f"  warning: could not append to the frames in {out_dir} ({type(exc).__name__}: "
            f"{exc}); moved {', '.join(p.name for p in damaged)} aside (*.damaged) and started "
            "a new frame series")
        return cls(out_dir, append_after_time=cut)


class _StopFlag:
    """SIGINT/SIGTERM handlers that only record the signal (restored on exit).

    A second signal of the same kind while the first is pending raises KeyboardInterrupt
    (SIGINT) or SystemExit(143) (SIGTERM), for a user who does not want to wait for the
    checkpoint. Outside the main thread no handler can be installed; then nothing is done."""

    def __init__(self, enabled: bool = True):
        self.enabled = enabled
        self.signum = 0
        self._old = {}

    def _handler(self, signum, frame):
        import signal
        if self.signum == signum:
            if signum == signal.SIGINT:
                raise KeyboardInterrupt
            raise SystemExit(128 + signum)
        self.signum = max(self.signum, int(signum))

    def __enter__(self):
        import signal
        import threading
        if self.enabled and threading.current_thread() is threading.main_thread():
            for s in (signal.SIGINT, signal.SIGTERM):
                self._old[s] = signal.signal(s, self._handler)
        return self

    def __exit__(self, *exc):
        import signal
        for s, h in self._old.items():
            signal.signal(s, h)
        self._old.clear()
        return False
