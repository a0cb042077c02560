"""``--scene NAME_OR_FILE --vs lammps``: a scene without walls or inlets (the embedded
``chute``: a frozen rough base, a layer, periodic in x and y) run for the same number of steps
by pdem and by LAMMPS's ``pair_style gran/hooke/history`` on pdem's own initial state.

* The initial state: a short pdem warm-up launch (it also fills Numba's cache) writes its
  step-0 frame, and ``python -m pdem export RUN --step 0 --format lammps-data`` turns it into
  the data file LAMMPS reads (``<out>/initial.data``); its positions are checked against
  pdem's generator (``build_particles``) bit for bit.
* The input: ``bench.scene_lammps_input.lammps_scene_input`` (what differs from pdem is in its
  header comments and in the report).
* Timing: launches alternate pdem, LAMMPS, pdem, ... (``--rounds`` pairs) per rank count
  (``--ranks``), each ``--steps`` steps (default: the scene's duration or ``--duration``).
  pdem: the wall time of ``run_simulation`` (as ``pdem run`` runs it: diagnostics rows, frames,
  the final checkpoint) from the scene worker (``bench.scene_bench.worker_scene``); LAMMPS: its
  ``Loop time`` (thermo rows and text dumps at pdem's intervals). Particle-steps/s = particles x
  steps / seconds, fixed ones included (both codes compute their contacts); the speed ratio is
  taken per interleaved pair and its median reported.
* Physics at the last step (``layer_stats`` on pdem's last frame and LAMMPS's final dump): the
  layer's particle count, mean velocity along x, mean height, translational and rotational
  kinetic energy, and the pair contacts (pdem's diagnostics row, LAMMPS's contact/atom / 2).
"""
from __future__ import annotations

import datetime as _dt
import json
import os
import shutil
import statistics
import subprocess
import sys
from pathlib import Path

from bench.beds import REPO
from bench.workers import launch_worker

LAMMPS_BEGIN, LAMMPS_END = "<!-- bench:scene-lammps:begin -->", "<!-- bench:scene-lammps:end -->"
LAMMPS_HEADING = "## Whole scene: the chute against LAMMPS"
THERMO = ("step", "atoms", "ke", "rke", "cns", "vxl")
NEVER_AT_REST = -1.0    # J: the scene worker's --rest-ke that no kinetic energy is below


# ------------------------------------------------------------------------------ physics
def layer_stats(position, velocity, omega, radius, mass, free) -> dict:
    """The free particles' (``free``: bool mask) count, mean vx [m/s], mean z [m],
    translational and rotational kinetic energy [J] (solid spheres: I = 2/5 m R^2)."""
    import numpy as np
    v, w = np.asarray(velocity, float)[free], np.asarray(omega, float)[free]
    m, r = np.asarray(mass, float)[free], np.asarray(radius, float)[free]
    return {"layer": int(free.sum()), "mean_vx": float(v[:, 0].mean()) if len(v) else 0.0,
            "mean_z": float(np.asarray(position, float)[free][:, 2].mean()) if len(v) else 0.0,
            "ke": float(0.5 * (m * (v * v).sum(axis=1)).sum()),
            "rke": float(0.5 * (0.4 * m * r * r * (w * w).sum(axis=1)).sum())}


def pdem_final_stats(run_dir: Path, base_ids) -> dict:
    """``layer_stats`` of a pdem run's last frame (base: the 1-based ids of fixed particles)."""
    import numpy as np
    from pdem.io.packing import read_pdem_frame
    f = read_pdem_frame(run_dir)
    free = ~np.isin(np.asarray(f["id"]) + 1, np.asarray(base_ids, np.int64))
    return {"step": int(f["step"]), **layer_stats(f["position"], f["velocity"], f["omega"],
                                                  f["radius"], f["mass"], free)}


def lammps_final_stats(dump: Path, base_ids) -> dict:
    """``layer_stats`` of LAMMPS's final ``write_dump`` (columns id type radius mass x y z vx
    vy vz omegax omegay omegaz)."""
    import numpy as np
    from bench.other_codes import read_dump
    d = read_dump(dump)
    free = ~np.isin(d["id"].astype(np.int64), np.asarray(base_ids, np.int64))
    stack = lambda *k: np.stack([d[c] for c in k], axis=1)   # noqa: E731
    return layer_stats(stack("x", "y", "z"), stack("vx", "vy", "vz"),
                       stack("omegax", "omegay", "omegaz"), d["radius"], d["mass"], free)


def lammps_sections(log: str) -> dict:
    """The last ``MPI task timing breakdown`` table of a LAMMPS log (rows ``Name | min | avg |
    max | %varavg | %total``): {section: share of the Loop time [-]} from the %total column."""
    out: dict = {}
    for line in log.splitlines():
        if line.startswith("Section |"):
            out = {}
            continue
        f = [x.strip() for x in line.split("|")]
        if len(f) == 6 and f[0].isalpha() and f[0] != "Section":
            try:
                out[f[0]] = float(f[5]) / 100.0
            except ValueError:
                continue
    return out


# ------------------------------------------------------------------------------ launches
def export_initial(run_dir: Path, data: Path) -> None:
    """``python -m pdem export RUN_DIR --step 0 --format lammps-data DATA`` (pdem's CLI)."""
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(
        [str(REPO)] + [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p]))
    proc = subprocess.run([sys.executable, "-m", "pdem", "export", str(run_dir), "--step", "0",
                           "--format", "lammps-data", str(data)], cwd=REPO, env=env,
                          capture_output=True, text=True, timeout=600)
    if proc.returncode != 0:
        raise RuntimeError(f"pdem export failed (exit {proc.returncode}): {proc.stderr[-800:]}")


def check_initial(data: Path, scene) -> None:
    """Raise RuntimeError unless ``data`` holds pdem's initial particles exactly (ids = gid +
    1, positions and radii bit for bit)."""
    import numpy as np
    from pdem.engine.generate import build_particles
    from bench.other_codes import read_lammps_data
    got, want = read_lammps_data(data), build_particles(scene)
    order = np.argsort(want["gid"])
    same = (np.array_equal(got["id"], want["gid"][order] + 1)
            and np.array_equal(got["position"], want["position"][order])
            and np.array_equal(got["diameter"], 2.0 * want["radius"][order]))
    if not same:
        raise RuntimeError(f"{data}: not pdem's initial state (ids, positions or radii differ)")


def lammps_scene_run(scene, data: Path, steps: int, ranks: int, work: Path, timeout: float,
                     keep_frames: bool = False) -> dict:
    """One LAMMPS launch of ``scene`` from ``data`` for ``steps`` steps in ``work``: its Loop
    time, CPU share, breakdown, neighbour builds, the last thermo row and the final state's
    ``layer_stats``."""
    from bench.other_codes import (CPU_RE, launch_other, parse_loop_times, parse_run_details,
                                   parse_thermo)
    from bench.scene_lammps_input import lammps_scene_input
    shutil.rmtree(work, ignore_errors=True)
    (work / "frames").mkdir(parents=True)
    shutil.copyfile(data, work / "initial.data")
    inp = lammps_scene_input(scene, "initial.data", steps)
    (work / "in.lammps").write_text(inp.text)
    proc, log, total, cmd = launch_other("lammps", work, ranks, "in.lammps", timeout)
    loops = parse_loop_times(log)
    if proc.returncode != 0 or not loops or not (work / "final.dump").exists():
        err = [s for s in log.splitlines() if "ERROR" in s][:3]
        raise RuntimeError(f"{' '.join(cmd)} in {work} failed (exit {proc.returncode}): "
                           f"{' | '.join(err) or proc.stderr[-500:]}")
    lp, det = loops[-1], parse_run_details(log)[-1]
    cpu = [float(x) / 100.0 for x in CPU_RE.findall(log)]
    thermo = parse_thermo(log, THERMO)
    final = lammps_final_stats(work / "final.dump", inp.base_ids)
    if not keep_frames:
        shutil.rmtree(work / "frames", ignore_errors=True)
    return {"code": "lammps", "ranks": ranks, "steps": lp["steps"], "atoms": lp["atoms"],
            "wall_s": lp["wall_s"],
            "particle_steps_per_s": lp["atoms"] * lp["steps"] / lp["wall_s"],
            "cpu_share": cpu[-1] if cpu else None, "sections": lammps_sections(log),
            "neighbour_builds": det["neighbour_builds"], "thermo_end": thermo.get(steps, {}),
            "final": final, "launch_s": total, "coefficients": inp.coefficients,
            "notes": inp.notes, "workdir": str(work), "command": " ".join(cmd)}


def pdem_scene_run(args, steps: int, ranks: int, work: Path, base_ids) -> dict:
    """One pdem launch (``--worker scene``, one phase: no inlets, never 'at rest') with its
    speed and the last frame's ``layer_stats``; frames deleted unless ``--keep-frames``."""
    from bench.scene_bench import _drop_frames, scene_worker_args
    wa = scene_worker_args(args.scene, args.set or (), steps, None, NEVER_AT_REST, work)
    r = launch_worker(ranks, wa, timeout=args.timeout)
    ph = r["phases"][0]
    r["wall_s"] = ph["wall_s"]
    r["particle_steps_per_s_run"] = r["particle_steps"] / ph["wall_s"]
    r["final_stats"] = pdem_final_stats(work, base_ids)
    _drop_frames(work, args.keep_frames)
    return r


# ------------------------------------------------------------------------------ the report
def speed_rows(series: dict) -> list[dict]:
    """Per rank count: seconds and particle-steps/s of each code per launch, the speed ratio
    pdem / LAMMPS (= LAMMPS seconds / pdem seconds) per interleaved pair and its median."""
    rows = []
    for ranks, runs in series.items():
        ok = [r for r in runs if r.get("pdem") and r.get("lammps")]
        if not ok:
            continue
        ratios = [r["lammps"]["wall_s"] / r["pdem"]["wall_s"] for r in ok]
        rows.append({"ranks": ranks, "pdem_s": [r["pdem"]["wall_s"] for r in ok],
                     "lammps_s": [r["lammps"]["wall_s"] for r in ok],
                     "pdem_pps": statistics.median(r["pdem"]["particle_steps_per_s_run"]
                                                   for r in ok),
                     "lammps_pps": statistics.median(r["lammps"]["particle_steps_per_s"]
                                                     for r in ok),
                     "lammps_cpu": [r["lammps"]["cpu_share"] for r in ok],
                     "pdem_cpu": [r["pdem"]["phases"][0]["cpu_s"] / r["pdem"]["wall_s"]
                                  for r in ok],
                     "ratios": ratios, "ratio_median": statistics.median(ratios)})
    return rows


def breakdown_table(series: dict) -> str:
    """Per rank count: pdem's shares per timer and its rebuilds, LAMMPS's per section and its
    neighbour-list builds (per 1000 steps)."""
    from bench.scene_bench import PDEM_TIMERS
    timers = [t for t in PDEM_TIMERS if t != "insertion"] + ["python"]
    parts = ("Pair", "Neigh", "Comm", "Modify", "Output", "Other")
    out = ["| ranks | code | " + " | ".join(timers) + " | rebuilds / 1000 steps |",
           "|---:|---|" + "---:|" * (len(timers) + 1)]
    for ranks, runs in series.items():
        pds = [r["pdem"] for r in runs if r.get("pdem")]
        lgs = [r["lammps"] for r in runs if r.get("lammps")]
        if pds:
            cells = []
            for t in timers:
                cells.append(statistics.median(
                    (p["phases"][0]["python_s"] if t == "python" else p["phases"][0]["timers"][t])
                    / p["wall_s"] for p in pds))
            rb = statistics.median(1000.0 * p["rebuilds"] / p["steps"] for p in pds)
            out.append(f"| {ranks} | pdem | " + " | ".join(f"{100 * c:.1f} %" for c in cells)
                       + f" | {rb:.1f} |")
        if lgs:
            sec = [statistics.median(q["sections"].get(k, float("nan")) for q in lgs)
                   for k in parts]
            builds = [q["neighbour_builds"] for q in lgs if q.get("neighbour_builds") is not None]
            rb = (statistics.median(1000.0 * b / q["steps"] for b, q in zip(builds, lgs))
                  if builds else float("nan"))
            out.append(f"| {ranks} | LAMMPS | " + ", ".join(
                f"{k} {100 * v:.1f} %" for k, v in zip(parts, sec)) + " |"
                + " |" * (len(timers) - 1) + f" {rb:.1f} |")
    return "\n".join(out)


def _f(xs, fmt=".1f"):
    return ", ".join(format(x, fmt) for x in xs)


def render(series, scene, dt, steps, args, info, version, command, load_end, notes, coef) -> str:
    date = _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    rows = speed_rows(series)
    out = [LAMMPS_BEGIN, "", f"Produced by `{command}` on {date}.", "",
           f"Machine: {info['cpu']}, {info['cores']} cores, shared (load average "
           f"{info['loadavg'][0]:.2f} at the start, {load_end:.2f} at the end); pdem at git "
           f"{info['git']} (sources sha1 {info['source_sha1']}), Python {info['python']}, Numba "
           f"{info['numba']}; LAMMPS {version} (Debian package `lammps`, `lmp` under "
           "`mpirun.openmpi`).", "",
           f"Scene `{scene.name}` ({scene.source}): both codes start from pdem's step-0 state "
           f"(`pdem export --step 0 --format lammps-data`) and run {steps} steps of dt = "
           f"{dt:g} s (t = 0-{steps * dt:.4g} s). Interleaved pdem / LAMMPS pairs per rank "
           f"count: {args.rounds}. pdem: wall time of `run_simulation` (diagnostics every "
           f"{int(scene.output.diagnostics_every)} steps, frames every "
           f"{scene.output.interval:g} s); LAMMPS: `Loop time` (thermo and dumps at the same "
           "intervals). Particle-steps/s count all particles, the fixed base included; CPU share = "
           "the process's CPU seconds / wall seconds (below 1: other processes took the "
           "core).", "",
           "| ranks | pdem [s] | LAMMPS [s] | pdem particle-steps/s | LAMMPS particle-steps/s "
           "| CPU share pdem / LAMMPS | pdem / LAMMPS speed per pair | median |",
           "|---:|---|---|---:|---:|---|---|---:|"]
    for r in rows:
        cpu = ", ".join(f"{a:.2f} / " + ("-" if c is None else f"{c:.2f}")
                        for a, c in zip(r["pdem_cpu"], r["lammps_cpu"]))
        out.append(f"| {r['ranks']} | {_f(r['pdem_s'])} | {_f(r['lammps_s'])} | "
                   f"{r['pdem_pps']:,.0f} | {r['lammps_pps']:,.0f} | {cpu} | "
                   f"{_f(r['ratios'], '.2f')} | **{r['ratio_median']:.2f}** |")
    out += ["", "Where the time goes (median share of the run's wall time over launches; pdem: "
            "`Simulation.timers`, Python between kernels = wall time minus the timers; LAMMPS: "
            "its timing breakdown's %total):", "", breakdown_table(series)]
    first = next((r for rs in series.values() for r in rs if r.get("pdem") and r.get("lammps")),
                 None)
    if first is not None:
        p, q = first["pdem"], first["lammps"]
        ps, qs, th = p["final_stats"], q["final"], q["thermo_end"]
        out += ["", f"Physics at step {steps} (first pair, {first['pdem']['ranks']} rank(s); "
                "the layer = the free particles; a granular flow is chaotic, and the models "
                "differ as listed below, so these should be comparable, not equal):", "",
                "| quantity | pdem | LAMMPS |", "|---|---:|---:|",
                f"| particles in the layer | {ps['layer']} | {qs['layer']} |",
                f"| mean velocity along x of the layer [m/s] | {ps['mean_vx']:.4g} | "
                f"{qs['mean_vx']:.4g} |",
                f"| mean height of the layer [mm] | {1e3 * ps['mean_z']:.4g} | "
                f"{1e3 * qs['mean_z']:.4g} |",
                f"| translational KE [J] | {ps['ke']:.4g} | {qs['ke']:.4g} |",
                f"| rotational KE [J] | {ps['rke']:.4g} | {qs['rke']:.4g} |",
                f"| pair contacts | {p['final'].get('contacts')} | "
                f"{th.get('cns', float('nan')) / 2:.0f} |"]
    out += ["", f"LAMMPS coefficients (gran/hooke/history): kn = {coef['kn']:.6g} N/m, kt = "
            f"{coef['kt']:.6g} N/m, gamman = {coef['gamman']:.6g} 1/s, gammat = "
            f"{coef['gammat']:.6g} 1/s (doc page pair_gran). What differs between the two "
            "setups: " + "; ".join(notes) + ".", "", LAMMPS_END]
    return "\n".join(out)


def update_lammps_section(section: str) -> None:
    """Replace the chute-vs-LAMMPS block of BENCHMARKS.md (appended under LAMMPS_HEADING if
    absent)."""
    from bench.report import BENCHMARKS_MD, _replace_block
    text = BENCHMARKS_MD.read_text() if BENCHMARKS_MD.exists() else "# pdem benchmarks\n"
    replaced = _replace_block(text, LAMMPS_BEGIN, LAMMPS_END, section)
    BENCHMARKS_MD.write_text(replaced if replaced is not None else
                             text.rstrip() + f"\n\n{LAMMPS_HEADING}\n\n{section}\n")


# ------------------------------------------------------------------------------ the driver
def driver_scene_lammps(args, scene) -> int:
    from bench.other_codes import ensure_codes, package_version
    from bench.report import command_line, machine_info
    from bench.scene_bench import SCENE_DIR, _drop_frames, run_steps, scene_worker_args
    from bench.scene_lammps_input import lammps_scene_input

    from pdem.engine.generate import build_particles
    from pdem.model import Model
    dt = float(Model.from_scene(scene).time_step(build_particles(scene)).dt)
    steps = args.steps or run_steps(scene, dt, args.duration)
    probe = lammps_scene_input(scene, "initial.data", steps)
    if ensure_codes(["lammps"], args.install, input if sys.stdin.isatty() else None):
        raise SystemExit("--scene --vs lammps: lmp not found; install with "
                         "`apt-get install -y lammps` or rerun with --install")
    out = Path(args.out) if args.out else SCENE_DIR / f"{scene.name}-lammps"
    out.mkdir(parents=True, exist_ok=True)
    info = machine_info()
    print(f"scene {scene.name} ({scene.source}): {steps} steps of dt = {dt:g} s on pdem and "
          f"LAMMPS; load average {info['loadavg'][0]:.2f}", flush=True)
    print("LAMMPS input differs from pdem in: " + "; ".join(probe.notes), flush=True)
    warm = min(steps, 2 * int(scene.output.diagnostics_every))
    # the warm-up launch: fills Numba's cache (no timed launch compiles) and writes step 0
    launch_worker(1, scene_worker_args(args.scene, args.set or (), warm, None, NEVER_AT_REST,
                                       out / "pdem-warmup"), timeout=args.timeout)
    data = out / "initial.data"
    export_initial(out / "pdem-warmup", data)
    check_initial(data, scene)
    _drop_frames(out / "pdem-warmup", args.keep_frames)
    print(f"initial state: {data} (pdem export of the warm-up launch's step 0, equal to pdem's "
          "generator bit for bit)", flush=True)
    series: dict = {}
    for ranks in [int(r) for r in args.ranks.split(",")]:
        for k in range(args.rounds):
            tag = f"r{ranks}-{k + 1}"
            pair = {}
            for code, launch in (
                    ("pdem", lambda: pdem_scene_run(args, steps, ranks, out / f"pdem-{tag}",
                                                    probe.base_ids)),
                    ("lammps", lambda: lammps_scene_run(scene, data, steps, ranks,
                                                        out / f"lammps-{tag}", args.timeout,
                                                        args.keep_frames))):
                try:
                    pair[code] = launch()
                    r = pair[code]
                    pps = r.get("particle_steps_per_s_run", r.get("particle_steps_per_s"))
                    print(f"ranks {ranks} round {k + 1}: {code} {r['wall_s']:.1f} s, "
                          f"{pps:,.0f} particle-steps/s", flush=True)
                except (RuntimeError, subprocess.TimeoutExpired, OSError) as exc:
                    print(f"ranks {ranks} round {k + 1}: {code} failed: {exc}", flush=True)
                    pair[code] = None
            series.setdefault(ranks, []).append(pair)
    text = render(series, scene, dt, steps, args, info, package_version("lammps"),
                  command_line(), os.getloadavg()[0], probe.notes, probe.coefficients)
    (out / "chute-lammps.md").write_text(text + "\n")
    (out / "chute-lammps.json").write_text(json.dumps(
        {"machine": info, "steps": steps, "dt": dt, "coefficients": probe.coefficients,
         "series": [{"ranks": k, "rounds": v} for k, v in series.items()]}, indent=1))
    print()
    print(text)
    print(f"wrote {out / 'chute-lammps.md'}, {out / 'chute-lammps.json'}")
    if args.update_benchmarks:
        update_lammps_section(text)
        print("updated BENCHMARKS.md")
    return 0 if speed_rows(series) else 1
