"""``--vs liggghts,lammps``: pdem and the other codes timed on the same bed, interleaved, and
their physics compared (kinetic energy as an rms speed, pair and wall contacts) against stated
tolerances.
"""
from __future__ import annotations

import json
import math
import statistics
import subprocess
import sys
from pathlib import Path

from bench.beds import BEDS, DEFAULT_STEPS, RADIUS, bed_path
from bench.other_codes import (VS_BINARIES, VS_CODES, VS_PACKAGES, bed_contacts, ensure_codes,
                               model_constants, package_version, vs_run)
from bench.report import (BENCHMARKS_MD, command_line, machine_info, render_vs,
                          update_vs_section, vs_physics_table, vs_table)
from bench.workers import launch_worker, time_worker_args


def vs_ratio_rows(series: dict) -> list[dict]:
    """Per (code, N, ranks): median particle-steps/s of pdem and of the code over their
    launches (each launch: median of its windows), and the pdem/code ratio per interleaved pair
    (round), with its median."""
    rows = []
    for (code, n, ranks), rounds in series.items():
        used = [r for r in rounds if r.get("pdem") and r["pdem"]["windows"] and r.get("other")]
        pd_launch = [statistics.median(w["particle_steps_per_s"] for w in r["pdem"]["windows"])
                     for r in used]
        ot_launch = [statistics.median(w["particle_steps_per_s"] for w in r["other"]["windows"])
                     for r in used]
        if not pd_launch:
            continue
        ratios = [a / b for a, b in zip(pd_launch, ot_launch)]
        pd_cpu = statistics.median(statistics.mean(p["cpu"] for p in w["phases_per_rank"]) / w["wall_s"]
                                   for r in used for w in r["pdem"]["windows"])
        ot = [w["cpu_share"] for r in used for w in r["other"]["windows"] if w.get("cpu_share") is not None]
        rows.append({"code": code, "size": n, "ranks": ranks, "pairs": len(ratios),
                     "pdem_launch_pps": pd_launch, "other_launch_pps": ot_launch,
                     "pdem_median": statistics.median(pd_launch),
                     "other_median": statistics.median(ot_launch),
                     "ratios": ratios, "ratio_median": statistics.median(ratios),
                     "pdem_cpu_share": pd_cpu, "other_cpu_share": statistics.median(ot) if ot else None})
    return rows



def vs_physics_rows(series: dict) -> list[dict]:
    """Physics check per (code, N): pdem's diagnostics vs the other code's thermo (KE incl.
    rotation, contacts from contact/atom / 2) and the recount of its final dump, at the end of
    the warm-up and at the last step; from the first round on the smallest rank count."""
    rows = []
    seen = set()
    for (code, n, ranks), rounds in sorted(series.items(), key=lambda kv: kv[0][2]):
        if (code, n) in seen:
            continue
        r = next((x for x in rounds if x.get("pdem") and x.get("other")), None)
        if r is None:
            continue
        seen.add((code, n))
        p, o = r["pdem"], r["other"]
        w_end = p["warmup"]
        last = p["warmup"] + p["repeats"] * p["steps"]
        pd_last = p["windows"][-1]
        th = o["thermo"]
        rows.append({
            "code": code, "size": n, "ranks": ranks, "warmup_step": w_end, "last_step": last,
            "pdem_ke_warmup": p["after_warmup"]["total_kinetic_energy"],
            "pdem_contacts_warmup": p["after_warmup"]["contacts"],
            "pdem_wall_warmup": p["after_warmup"]["wall_contacts"],
            "pdem_ke_last": pd_last["total_kinetic_energy"], "pdem_contacts_last": pd_last["contacts"],
            "pdem_wall_last": pd_last["wall_contacts"],
            "other_ke_warmup": th[str(w_end)]["ke"] + th[str(w_end)]["rke"],
            "other_contacts_warmup": th[str(w_end)]["cns"] / 2.0,
            "other_ke_last": th[str(last)]["ke"] + th[str(last)]["rke"],
            "other_contacts_last": th[str(last)]["cns"] / 2.0,
            "other_dump": o["final"],
            "initial_contacts": th["0"]["cns"] / 2.0 if "0" in th else float("nan")})
    return rows



def rms_speed(ke: float, n: int, mass: float) -> float:
    """Energy-equivalent rms speed sqrt(2 KE / (N m)) [m/s] of N spheres of mass m [kg] with
    total kinetic energy KE [J] (translation plus rotation)."""
    return math.sqrt(max(ke, 0.0) * 2.0 / (n * mass))


def vs_check(rows: list[dict], contact_tol: float, speed_tol: float, speed_floor: float,
             wall_tol: float, mass: float) -> list[str]:
    """The stated tolerances, at both compared steps; returns the failures.

    Pair contacts within ``contact_tol`` (fraction) of pdem's, and wall contacts of the final
    dump within ``wall_tol``: a wrong contact law, radius or wall position moves thousands of
    contacts, while the codes' round-off and neighbour-list differences in a bed at rest move a
    few (measured: pairs within 0.07 %, walls within 7 of 1436). Kinetic energy as the bed's
    rms speed sqrt(2 KE / (N m)) (``rms_speed``): within ``speed_tol`` (fraction) of pdem's
    plus ``speed_floor`` [m/s]. A bed in motion must agree in speed to a few per cent; a bed at
    rest carries only a residual jiggle (rms speeds 0.02-0.35 mm/s in the beds benchmarked)
    that the codes' different dashpots damp differently (the total KE of the N = 4000 bed
    differs by up to 5x, i.e. 0.07 mm/s), which the floor absorbs. A factor on the KE itself
    cannot tell the two apart."""
    bad = []
    for r in rows:
        n = r["size"]
        for when in ("warmup", "last"):
            where = f"N = {n} {r['code']} step {r[f'{when}_step']}"
            cp, co = r[f"pdem_contacts_{when}"], r[f"other_contacts_{when}"]
            if abs(co - cp) > contact_tol * cp:
                bad.append(f"{where}: pair contacts {co:.0f} vs pdem {cp:.0f} "
                           f"(> {100 * contact_tol:g} %)")
            vp, vo = (rms_speed(r[f"{c}_ke_{when}"], n, mass) for c in ("pdem", "other"))
            if abs(vo - vp) > speed_tol * vp + speed_floor:
                bad.append(f"{where}: rms speed {vo:.3g} vs pdem {vp:.3g} m/s (KE "
                           f"{r[f'other_ke_{when}']:.3e} vs {r[f'pdem_ke_{when}']:.3e} J; more "
                           f"than {100 * speed_tol:g} % + {speed_floor:g} m/s apart)")
        wp, wo = r["pdem_wall_last"], r["other_dump"]["wall_contacts"]
        if abs(wo - wp) > wall_tol * wp:
            bad.append(f"N = {n} {r['code']} step {r['last_step']}: wall contacts {wo} vs pdem "
                       f"{wp} (> {100 * wall_tol:g} %)")
    return bad


def _launch_logged(name: str, n: int, ranks: int, k: int, errors: tuple, launch):
    """``launch()``, its median particle-steps/s printed for round k; None (and the error
    printed) when it raises one of ``errors``."""
    try:
        result = launch()
    except errors as exc:
        print(f"{name} N = {n} ranks {ranks}: failed: {exc}", flush=True)
        return None
    print(f"N = {n} ranks {ranks} round {k + 1}: {name} "
          f"{statistics.median(w['particle_steps_per_s'] for w in result['windows']):,.0f}"
          " particle-steps/s", flush=True)
    return result


def driver_vs(args) -> int:
    import numpy as np
    codes = [c.strip() for c in args.vs.split(",") if c.strip()]
    for c in codes:
        if c not in VS_CODES:
            raise SystemExit(f"--vs: {c!r} is not one of {VS_CODES}")
    sizes = [int(s) for s in args.sizes.split(",")]
    ranks_list = [int(r) for r in args.ranks.split(",")]
    for n in sizes:
        if not bed_path(n).exists():
            raise SystemExit(f"{bed_path(n)} missing: pour it first (--settle-only)")
    args.dt_vs = float(args.dt.split(",")[0])
    ask = input if sys.stdin.isatty() else None
    still = ensure_codes(codes, args.install, ask)
    if still:
        raise SystemExit("--vs: " + ", ".join(VS_BINARIES[c] for c in still) + " not found; install "
                         "with `apt-get install -y " + " ".join(VS_PACKAGES[c] for c in still)
                         + "` (Debian/Ubuntu) or rerun with --install")
    # reference overlap for the LAMMPS dashpot match: the median pair overlap of the settled bed
    args.delta_ref = {n: bed_contacts(np.load(bed_path(n))["position"], RADIUS, *BEDS[n])["median_overlap"]
                      for n in sizes}
    info = machine_info()
    versions = {c: package_version(VS_PACKAGES[c]) for c in codes}
    series: dict = {}
    for n in sizes:
        steps = args.steps or DEFAULT_STEPS[n]
        wargs = time_worker_args(n, steps, args.repeats, args.warmup, args.dt_vs, "sorted")
        for ranks in ranks_list:
            for k in range(args.rounds):
                # A B (C) A B (C) ...: pdem, then each other code, in every round
                pd = _launch_logged("pdem", n, ranks, k, (RuntimeError, subprocess.TimeoutExpired),
                                    lambda: launch_worker(ranks, wargs, timeout=args.timeout))
                for code in codes:
                    other = _launch_logged(
                        code, n, ranks, k, (RuntimeError, subprocess.TimeoutExpired, OSError),
                        lambda: vs_run(code, n, ranks, args, tag=str(k + 1)))
                    series.setdefault((code, n, ranks), []).append({"pdem": pd, "other": other})
    rows = vs_ratio_rows(series)
    phys = vs_physics_rows(series)
    bad = vs_check(phys, args.contact_tol, args.speed_tol, args.speed_floor, args.wall_tol,
                   model_constants()["mass"])
    command = command_line()
    print()
    print(vs_table(rows))
    print()
    print(vs_physics_table(phys))
    print("\nphysics check: " + ("all within tolerance" if not bad else "; ".join(bad)))
    if args.json:
        Path(args.json).write_text(json.dumps({
            "command": command, "machine": info, "versions": versions,
            "delta_ref": args.delta_ref, "rows": rows, "physics": phys, "failures": bad,
            "series": [{"code": c, "size": n, "ranks": r, "rounds": v}
                       for (c, n, r), v in series.items()]}, indent=1))
    if args.update_benchmarks:
        update_vs_section(render_vs(rows, phys, bad, info, versions, command, args))
        print(f"updated {BENCHMARKS_MD}")
    return 0 if rows else 1

