"""The report: per-run summaries, the markdown tables, the machine, and the blocks of
BENCHMARKS.md that the benchmark rewrites (the results, and "pdem vs LIGGGHTS and LAMMPS").
"""
from __future__ import annotations

import datetime as _dt
import os
import platform
import shlex
import statistics
import subprocess
import sys

from bench.beds import BEDS, BOX_HEIGHT, REPO
from bench.other_codes import SKIN, VS_PACKAGES, model_constants
from bench.workers import PHASES

BENCHMARKS_MD = REPO / "BENCHMARKS.md"
BEGIN, END = "<!-- bench:results:begin -->", "<!-- bench:results:end -->"
VS_BEGIN, VS_END = "<!-- bench:vs:begin -->", "<!-- bench:vs:end -->"
VS_HEADING = "## pdem vs LIGGGHTS and LAMMPS"


def command_line() -> str:
    """This invocation as the command a reader reruns."""
    return "python scripts/bench " + shlex.join(sys.argv[1:])


def _replace_block(text: str, begin: str, end: str, section: str) -> str | None:
    """``text`` with everything from ``begin`` to ``end`` replaced by ``section`` (which holds
    both markers); None when ``text`` lacks a marker."""
    if begin in text and end in text:
        pre, rest = text.split(begin, 1)
        return pre + section + rest.split(end, 1)[1]
    return None


def summarize(r: dict) -> dict:
    w = r["windows"]
    if not w:
        return {"median_pps": float("nan")}
    pps = [x["particle_steps_per_s"] for x in w]
    walls = [x["wall_s"] for x in w]
    n = w[-1]["particles"]
    # phases: mean over ranks, then median over windows, as % of the window wall time
    share = {}
    for k in PHASES:
        vals = [statistics.mean(p[k] for p in x["phases_per_rank"]) / x["wall_s"] for x in w]
        share[k] = 100.0 * statistics.median(vals)
    share["other"] = 100.0 - sum(share.values())
    # CPU share: this process's CPU seconds / window wall seconds (mean over ranks): 1.0 when
    # every rank had its core for the whole window (MPICH busy-polls while waiting, so a rank
    # waiting for a peer still counts as busy); well below 1 means other processes took cores
    cpu_share = statistics.median(statistics.mean(p.get("cpu", float("nan")) for p in x["phases_per_rank"])
                                  / x["wall_s"] for x in w)
    pps_cpu = statistics.median(x["particles"] * r["steps"] / max(p.get("cpu", float("nan")) for p in x["phases_per_rank"])
                                for x in w)
    peak = [x["peak_mb"] for x in r["rss_per_rank"]]
    base = [x["base_mb"] for x in r["rss_per_rank"]]
    return {"median_pps": statistics.median(pps), "min_pps": min(pps), "max_pps": max(pps),
            "median_step_ms": 1e3 * statistics.median(walls) / r["steps"],
            "contacts_per_particle": statistics.median(2.0 * x["contacts"] / n for x in w),
            "wall_contacts_per_particle": statistics.median(x["wall_contacts"] / n for x in w),
            "rebuilds_per_1000": 1000.0 * statistics.median(x["rebuilds"] for x in w) / r["steps"],
            "max_ke": max(x["max_kinetic_energy"] for x in w),
            "imbalance": statistics.median(x["imbalance"] for x in w),
            "phases_pct": share, "cpu_share": cpu_share, "pps_per_cpu_s": pps_cpu, "peak_rss_mb_max": max(peak), "peak_rss_mb_sum": sum(peak),
            "rss_bytes_per_particle": (sum(peak) - sum(base)) * 1024 * 1024 / n}


def machine_info() -> dict:
    model = platform.processor()
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True).stdout
        for line in out.splitlines():
            if line.startswith("Model name:"):
                model = line.split(":", 1)[1].strip()
    except OSError:
        pass
    try:
        head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                              text=True, cwd=REPO).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--", "pdem", "decomposition"],
                               capture_output=True, text=True, cwd=REPO).stdout.strip()
    except OSError:
        head, dirty = "?", ""
    import hashlib
    digest = hashlib.sha1()
    for f in sorted(list((REPO / "pdem").rglob("*.py")) + list((REPO / "decomposition").rglob("*.py"))):
        digest.update(str(f.relative_to(REPO)).encode() + b"\0" + f.read_bytes())
    import numba, numpy
    return {"source_sha1": digest.hexdigest()[:12],"cpu": model, "cores": os.cpu_count(), "python": platform.python_version(),
            "numpy": numpy.__version__, "numba": numba.__version__, "git": head,
            "dirty": bool(dirty), "dirty_files": dirty.splitlines()[:10],
            "loadavg": os.getloadavg()}


def table(results: list[dict]) -> str:
    rows = ["| N | ranks | dt [s] | layout | steps x windows | median particle-steps/s (min-max) | "
            "ms/step | parallel eff. | contacts/particle (pair) | wall contacts/particle | "
            "rebuilds/1000 steps | CPU share | peak RSS/rank [MB] | RSS/particle [B] |",
            "|---:|---:|---:|---|---|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in results:
        s = r["summary"]
        if not r["windows"]:
            rows.append(f"| {r['size']} | {r['ranks']} | {r['dt']:g} | {r['layout']} | "
                        f"{r['steps']} x 0 | {r['status'][:80]} | | | | | | | | |")
            continue
        eff = f"{r['efficiency']:.2f}" if r.get("efficiency") is not None else "-"
        note = "" if r["status"] == "ok" else f" ({r['status'][:60]}...)"
        rows.append(
            f"| {r['size']} | {r['ranks']} | {r['dt']:g} | {r['layout']} | {r['steps']} x {len(r['windows'])} | "
            f"{s['median_pps']:,.0f} ({s['min_pps']:,.0f}-{s['max_pps']:,.0f}){note} | "
            f"{s['median_step_ms']:.2f} | {eff} | {s['contacts_per_particle']:.2f} | "
            f"{s['wall_contacts_per_particle']:.3f} | {s['rebuilds_per_1000']:.0f} | "
            f"{s['cpu_share']:.2f} | "
            f"{s['peak_rss_mb_max']:.0f} | {s['rss_bytes_per_particle']:,.0f} |")
    return "\n".join(rows)


def phase_table(results: list[dict]) -> str:
    cols = PHASES + ("other",)
    rows = ["| N | ranks | dt [s] | layout | " + " | ".join(cols) + " |",
            "|---:|---:|---:|---|" + "---:|" * len(cols)]
    for r in results:
        if not r["windows"]:
            continue
        p = r["summary"]["phases_pct"]
        rows.append(f"| {r['size']} | {r['ranks']} | {r['dt']:g} | {r['layout']} | "
                    + " | ".join(f"{p[c]:.1f}" for c in cols) + " |")
    return "\n".join(rows)


def render(results, compile_info, beds, info, command, probes=()) -> str:
    date = _dt.datetime.now().astimezone().strftime("%Y-%m-%d %H:%M %Z")
    lines = [BEGIN, "", f"Produced by `{command}` on {date}.", "",
             f"Machine: {info['cpu']}, {info['cores']} cores (shared; load average at start "
             f"{info['loadavg'][0]:.2f}); Python {info['python']}, NumPy {info['numpy']}, "
             f"Numba {info['numba']}; pdem at git {info['git']}"
             + (" with uncommitted changes in pdem/ or decomposition/" if info["dirty"] else "")
             + f" (sha1 of pdem/ and decomposition/ sources: {info['source_sha1']}).", "",
             "Method: settled bed loaded from `bench-cache/bed_<N>.npz` (zero velocities, no "
             "springs), warm-up, then timed windows of `run_simulation` (no file output; "
             "diagnostics every 100 steps); median over windows; efficiency = throughput(R ranks) "
             "/ (R x throughput(1 rank)) from this same invocation.", "",
             table(results), "",
             "Share of the window wall time per `Simulation.timers` phase [%] (mean over ranks, "
             "median over windows; `ghosts` includes the per-step rebuild/overlap allreduce, so "
             "on 2 ranks it also holds the wait for the slower rank; `other` is loop overhead "
             "outside the timers):", "",
             phase_table(results), ""]
    # marginal memory: RSS difference between two bed sizes on 1 rank (removes the ~150 MB of
    # Python, NumPy, Numba/LLVM that the per-particle column above includes)
    one = {}
    for r in results:
        if r["ranks"] == 1 and r["windows"]:
            one.setdefault(r["size"], r["summary"]["peak_rss_mb_max"])
    if len(one) >= 2:
        (n0, m0), (n1, m1) = sorted(one.items())[0], sorted(one.items())[-1]
        lines += [f"Marginal peak RSS on 1 rank between N = {n0} and N = {n1}: "
                  f"{(m1 - m0) * 1024 * 1024 / (n1 - n0):,.0f} bytes per particle "
                  f"({m0:.0f} MB -> {m1:.0f} MB).", ""]
    if beds:
        lines += ["Beds (poured at dt = 5e-6 s, cached):", "",
                  "| N | box [m] | poured on ranks | settled at t [s] | status | max KE [J] | "
                  "bed height [m] | pour wall time [s] |", "|---:|---|---:|---:|---|---:|---:|---:|"]
        for n, m in sorted(beds.items()):
            lx, ly = BEDS[n]
            lines.append(f"| {n} | {lx} x {ly} x {BOX_HEIGHT} | {m['ranks']} | {m['time']:.3f} | "
                         f"{m['status']} | {m['max_kinetic_energy']:.2e} | {m['bed_height']:.3f} | "
                         f"{m['wall_seconds']:.0f} |")
        lines.append("")
    if probes:
        lines += ["Stability probes (settled bed, zero initial velocities, energy monitor and "
                  "overlap check on; largest particle kinetic energy sampled every 0.005 s):", "",
                  "| N | dt [s] | simulated [s] | ranks | result | max particle KE: first / "
                  "largest / last [J] | rebuilds |", "|---:|---:|---:|---:|---|---|---:|"]
        for pr in probes:
            ke = [x[1] for x in pr["series"]] or [float("nan")]
            lines.append(f"| {pr['size']} | {pr['dt']:g} | {pr['probe_s']:g} | {pr['ranks']} | "
                         f"{pr['status'][:120]} | {ke[0]:.2e} / {max(ke):.2e} / {ke[-1]:.2e} | "
                         f"{pr['rebuilds']} |")
        lines.append("")
    if compile_info:
        c = compile_info
        lines += ["Whole-process times of a tiny run (200 spheres, build + 2 steps + gather): "
                  f"imports only {c['import_s']:.2f} s; cold Numba compile (empty "
                  f"`NUMBA_CACHE_DIR`) {c['cold_s']:.1f} s; warm cache load {c['warm_s']:.2f} s "
                  "(min of 2).", ""]
    lines.append(END)
    return "\n".join(lines)


def update_benchmarks(section: str) -> None:
    if BENCHMARKS_MD.exists():
        text = BENCHMARKS_MD.read_text()
        replaced = _replace_block(text, BEGIN, END, section)
        if replaced is not None:
            BENCHMARKS_MD.write_text(replaced)
            return
        BENCHMARKS_MD.write_text(text.rstrip() + "\n\n## Results\n\n" + section + "\n")
    else:
        BENCHMARKS_MD.write_text("# pdem benchmarks\n\n## Results\n\n" + section + "\n")



def vs_table(rows: list[dict]) -> str:
    out = ["| N | ranks | other code | pairs | pdem median particle-steps/s | other median "
           "particle-steps/s | pdem/other per pair | median of ratios | CPU share pdem / other |",
           "|---:|---:|---|---:|---:|---:|---|---:|---|"]
    for r in rows:
        out.append(f"| {r['size']} | {r['ranks']} | {r['code']} | {r['pairs']} | "
                   f"{r['pdem_median']:,.0f} | {r['other_median']:,.0f} | "
                   + ", ".join(f"{x:.2f}" for x in r["ratios"]) + f" | **{r['ratio_median']:.2f}** | "
                   + f"{r['pdem_cpu_share']:.2f} / "
                   + (f"{r['other_cpu_share']:.2f}" if r["other_cpu_share"] is not None else "n/a")
                   + " |")
    return "\n".join(out)



def vs_physics_table(rows: list[dict]) -> str:
    out = ["| N | other code | step | KE pdem [J] | KE other [J] | KE other/pdem | pair contacts "
           "pdem | pair contacts other | difference | wall contacts pdem / other |",
           "|---:|---|---:|---:|---:|---:|---:|---:|---:|---|"]
    for r in rows:
        for when in ("warmup", "last"):
            kp, ko = r[f"pdem_ke_{when}"], r[f"other_ke_{when}"]
            cp, co = r[f"pdem_contacts_{when}"], r[f"other_contacts_{when}"]
            wall = (f"{r['pdem_wall_last']} / {r['other_dump']['wall_contacts']}"
                    if when == "last" else "")
            out.append(f"| {r['size']} | {r['code']} | {r[f'{when}_step']} | {kp:.3e} | {ko:.3e} | "
                       f"{ko / kp:.2f} | {cp:.0f} | {co:.0f} | {100.0 * (co - cp) / cp:+.2f} % | {wall} |")
    return "\n".join(out)



def render_vs(rows, phys, bad, info, versions, command, args) -> str:
    date = _dt.datetime.now().astimezone().strftime("%Y-%m-%d %H:%M %Z")
    k = model_constants()
    lines = [VS_BEGIN, "", f"Produced by `{command}` on {date}.", "",
             f"Machine: {info['cpu']}, {info['cores']} cores (shared; load average at start "
             f"{info['loadavg'][0]:.2f}); pdem at git {info['git']}"
             + (" with uncommitted changes in pdem/ or decomposition/" if info["dirty"] else "")
             + f" (sources sha1 {info['source_sha1']}), Python {info['python']}, Numba "
             f"{info['numba']}; " + ", ".join(f"{c} {v} (Debian package `{VS_PACKAGES[c]}`)"
                                              for c, v in versions.items()) + ".", "",
             f"Each row: {max(r['pairs'] for r in rows) if rows else 0} interleaved pairs of "
             "launches (pdem, then the other code(s), repeated); per launch the median of its "
             "timed windows; the ratio is taken per pair and its median reported. pdem: "
             "`run_simulation` windows (diagnostics every 100 steps); LIGGGHTS/LAMMPS: their "
             "`Loop time` per `run` (thermo with KE, rotational KE and contact count every 100 "
             "steps). Same bed, zero initial velocities, same warm-up "
             f"({args.warmup} steps) and window lengths, dt = {args.dt_vs:g} s, skin {SKIN:g} m.", "",
             vs_table(rows), "",
             "CPU share: CPU seconds / wall seconds of a timed window per rank (median; pdem from "
             "`time.process_time`, LAMMPS from its `% CPU use` line, LIGGGHTS prints none): "
             "below 1 means the window shared its core with other processes.", "",
             "Physics check (the first pair of each row on the smallest rank count; KE includes "
             "rotation; pair contacts: pdem `sim.diagnostics()` vs the other code's "
             "`compute contact/atom` sum / 2; wall contacts of the other code recounted from its "
             "final dump, distance to a plane < R):", "",
             vs_physics_table(phys), "",
             f"Stated tolerance: pair contacts within {100 * args.contact_tol:g} % of pdem's, "
             f"wall contacts within {100 * args.wall_tol:g} %, and the rms speed sqrt(2 KE / "
             f"(N m)) within {100 * args.speed_tol:g} % + {args.speed_floor:g} m/s of pdem's, "
             "at both steps: "
             + ("**met**." if not bad else "**not met**: " + "; ".join(bad) + "."), "",
             "LAMMPS coefficients (`pair_style gran/hertz/history Kn Kt gamma_n gamma_t xmu 1 "
             "limit_damping`, `fix wall/gran hertz/history ...`): Kn = 4/3 E*, Kt = 8 G* (exact "
             "Hertz/Mindlin stiffness at every overlap); gamma_n, gamma_t matched to pdem's dashpot "
             f"(zeta = {k['zeta']:.4f}) at the bed's median pair overlap "
             + ", ".join(f"{d:.3g} m (N = {n})" for n, d in args.delta_ref.items()) + ".", ""]
    lines.append(VS_END)
    return "\n".join(lines)


def update_vs_section(section: str) -> None:
    text = BENCHMARKS_MD.read_text() if BENCHMARKS_MD.exists() else "# pdem benchmarks\n"
    replaced = _replace_block(text, VS_BEGIN, VS_END, section)
    if replaced is not None:
        BENCHMARKS_MD.write_text(replaced)
        return
    block = f"{VS_HEADING}\n\n{section}\n\n"
    anchor = "## Notes and caveats"
    if anchor in text:
        pre, post = text.split(anchor, 1)
        BENCHMARKS_MD.write_text(pre + block + anchor + post)
    else:
        BENCHMARKS_MD.write_text(text.rstrip() + "\n\n" + block)

