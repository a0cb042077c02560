"""The report of ``--scene``: per-phase times of pdem and LIGGGHTS, their ratios per
interleaved pair, pdem's breakdown by ``Simulation.timers`` (and the rest, the Python between
the kernels), LIGGGHTS' own breakdown, the physics at the phase ends; as markdown
(``scene.md``, the BENCHMARKS.md block), CSV (``scene.csv``, one row per launch and phase) and
JSON (``scene.json``, everything)."""
from __future__ import annotations

import csv
import datetime as _dt
import json
import statistics

from bench.report import BENCHMARKS_MD, _replace_block
from bench.scene_bench import PDEM_TIMERS

SCENE_BEGIN, SCENE_END = "<!-- bench:scene:begin -->", "<!-- bench:scene:end -->"
SCENE_HEADING = "## Whole scene: the sandpile against LIGGGHTS"
LIGGGHTS_PARTS = ("Pair", "Neigh", "Comm", "Outpt", "Modify", "Other")
WHOLE = "whole run"


def _pairs(runs: list[dict], code: str = "liggghts") -> list[dict]:
    return [r for r in runs if r.get("pdem") and r.get(code)]


def _phase(r: dict, name: str) -> dict | None:
    """The phase ``name`` of launch ``r``, or the sum of its phases for WHOLE."""
    if name != WHOLE:
        return next((p for p in r["phases"] if p["name"] == name), None)
    return {"name": WHOLE, "wall_s": sum(p["wall_s"] for p in r["phases"]),
            "start": r["phases"][0]["start"], "end": r["phases"][-1]["end"]}


def _names(series: dict) -> list[str]:
    for runs in series.values():
        for r in runs:
            if r.get("pdem"):
                return [p["name"] for p in r["pdem"]["phases"]] + [WHOLE]
    return []


def ratio_rows(series: dict) -> list[dict]:
    """Per (ranks, phase): pdem's and LIGGGHTS' seconds per launch, the speed ratio
    pdem / LIGGGHTS (= LIGGGHTS seconds / pdem seconds) per interleaved pair and its median."""
    rows = []
    for ranks, runs in series.items():
        used = _pairs(runs)
        for name in _names(series):
            pd = [_phase(r["pdem"], name) for r in used]
            lg = [_phase(r["liggghts"], name) for r in used]
            ok = [(a, b) for a, b in zip(pd, lg) if a and b]
            if not ok:
                continue
            ratios = [b["wall_s"] / a["wall_s"] for a, b in ok]
            rows.append({"ranks": ranks, "phase": name, "start": ok[0][0]["start"],
                         "end": ok[0][0]["end"], "pdem_s": [a["wall_s"] for a, _ in ok],
                         "liggghts_s": [b["wall_s"] for _, b in ok], "ratios": ratios,
                         "ratio_median": statistics.median(ratios)})
    return rows


def breakdown_rows(series: dict) -> list[dict]:
    """Per (ranks, phase): pdem's median wall time and, per timer (``rebuild`` without the
    insertion it holds) and for the rest (``python``: wall minus the timers, i.e. the Python
    between the kernels), the median share of the phase's wall time; steps/s, particle-steps/s
    (from the diagnostics rows), rebuilds per 1000 steps, LIGGGHTS' neighbour builds."""
    rows = []
    for ranks, runs in series.items():
        pds = [r["pdem"] for r in runs if r.get("pdem")]
        for name in _names(series)[:-1]:
            ph = [p for r in pds for p in r["phases"] if p["name"] == name]
            if not ph:
                continue
            steps = ph[0]["end"] - ph[0]["start"]
            share = {}
            for t in PDEM_TIMERS:
                sec = [p["timers"][t] - (p["timers"]["insertion"] if t == "rebuild" else 0.0)
                       for p in ph]
                share[t] = statistics.median(s / p["wall_s"] for s, p in zip(sec, ph))
            share["python"] = statistics.median(p["python_s"] / p["wall_s"] for p in ph)
            wall = statistics.median(p["wall_s"] for p in ph)
            lg = [p for r in runs if r.get("liggghts") for p in r["liggghts"]["phases"]
                  if p["name"] == name]
            builds = [p["neighbour_builds"] for p in lg if p.get("neighbour_builds") is not None]
            rows.append({"ranks": ranks, "phase": name, "steps": steps, "wall_s": wall,
                         "steps_per_s": steps / wall,
                         "particle_steps_per_s": statistics.median(
                             p["particle_steps_rows"] / p["wall_s"] for p in ph),
                         "particles_end": ph[0]["row_end"]["particles"] if ph[0]["row_end"] else None,
                         "rebuilds_per_1000": 1000.0 * ph[0]["rebuilds"] / steps,
                         "liggghts_builds_per_1000": (1000.0 * statistics.median(builds) / steps
                                                      if builds else None),
                         "share": share, "launches": len(ph)})
    return rows


def _fmt_list(xs, f=".1f"):
    return ", ".join(format(x, f) for x in xs)


def speed_table(rows: list[dict], dt: float) -> str:
    out = ["| ranks | phase | steps (t [s]) | pdem [s] | LIGGGHTS [s] | pdem / LIGGGHTS speed per pair "
           "| median |", "|---:|---|---|---|---|---|---:|"]
    for r in rows:
        out.append(f"| {r['ranks']} | {r['phase']} | {r['start']}-{r['end']} "
                   f"({r['start'] * dt:.3g}-{r['end'] * dt:.3g}) | {_fmt_list(r['pdem_s'])} | "
                   f"{_fmt_list(r['liggghts_s'])} | {_fmt_list(r['ratios'], '.2f')} | "
                   f"**{r['ratio_median']:.2f}** |")
    return "\n".join(out)


def breakdown_table(rows: list[dict]) -> str:
    cols = PDEM_TIMERS + ("python",)   # every timer the pdem worker reads, then the rest
    names = {"python": "Python between kernels", "steps": "compiled steps"}
    head = ("| ranks | phase | pdem wall [s] | steps/s | particle-steps/s | particles at end | "
            "rebuilds / 1000 steps (pdem / LIGGGHTS) | "
            + " | ".join(names.get(c, c) for c in cols) + " |")
    out = [head, "|---:|---|---:|---:|---:|---:|---|" + "---:|" * len(cols)]
    for r in rows:
        lg = r["liggghts_builds_per_1000"]
        out.append(f"| {r['ranks']} | {r['phase']} | {r['wall_s']:.1f} | {r['steps_per_s']:,.0f} | "
                   f"{r['particle_steps_per_s']:,.0f} | {r['particles_end']} | "
                   f"{r['rebuilds_per_1000']:.1f} / {'-' if lg is None else format(lg, '.1f')} | "
                   + " | ".join(f"{100 * r['share'][c]:.1f}" for c in cols) + " |")
    return "\n".join(out)


def liggghts_table(series: dict) -> str:
    out = ["| ranks | phase | Loop time [s] (median) | " + " | ".join(LIGGGHTS_PARTS) + " |",
           "|---:|---|---:|" + "---:|" * len(LIGGGHTS_PARTS)]
    for ranks, runs in series.items():
        lgs = [r["liggghts"] for r in runs if r.get("liggghts")]
        for name in _names(series)[:-1]:
            ph = [p for r in lgs for p in r["phases"] if p["name"] == name]
            if not ph:
                continue
            cells = []
            for part in LIGGGHTS_PARTS:
                v = [p["breakdown"][part] / p["wall_s"] for p in ph if part in p["breakdown"]]
                cells.append(f"{100 * statistics.median(v):.1f}" if v else "-")
            out.append(f"| {ranks} | {name} | {statistics.median(p['wall_s'] for p in ph):.1f} | "
                       + " | ".join(cells) + " |")
    return "\n".join(out)


def physics_table(series: dict) -> str:
    """At each phase end of the first pair on the smallest rank count: particles, total KE
    (with rotation) and pair contacts of pdem's row and LIGGGHTS' thermo row."""
    ranks = min(series) if series else None
    pair = next(iter(_pairs(series.get(ranks, []))), None)
    out = ["| phase end (step) | particles pdem / LIGGGHTS | KE pdem / LIGGGHTS [J] | "
           "pair contacts pdem / LIGGGHTS |", "|---|---|---|---|"]
    if pair is None:
        return "\n".join(out)
    for p, q in zip(pair["pdem"]["phases"], pair["liggghts"]["phases"]):
        row, th = p["row_end"] or {}, q["thermo_end"] or {}
        ke = th.get("ke", float("nan")) + th.get("rke", float("nan"))
        out.append(f"| {p['name']} ({p['end']}) | {row.get('particles')} / {int(th.get('atoms', -1))} "
                   f"| {row.get('total_kinetic_energy', float('nan')):.4g} / {ke:.4g} | "
                   f"{row.get('contacts')} / {th.get('cns', float('nan')) / 2:.0f} |")
    return "\n".join(out)


def render_scene(series, scene, dt, steps, phases, args, info, versions, command, notes) -> str:
    date = _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    rows = ratio_rows(series)
    lines = [SCENE_BEGIN, "", f"Produced by `{command}` on {date}.", "",
             f"Machine: {info['cpu']}, {info['cores']} cores (load average at start "
             f"{info['loadavg'][0]:.2f}); pdem at git {info['git']} (sources sha1 "
             f"{info['source_sha1']}), Python {info['python']}, Numba {info['numba']}"
             + (f"; liggghts {versions['liggghts']} (Debian package)" if versions else "") + ".",
             "", f"Scene `{scene.name}` ({scene.source}), {steps} steps of dt = {dt:g} s; phases "
             + ", ".join(f"{n} {a}-{b}" for n, a, b in phases)
             + f" (at rest: max particle KE < {args.rest_ke:g} J in pdem). Interleaved "
             f"pdem / LIGGGHTS pairs per rank count: {args.rounds}.", ""]
    if rows:
        lines += ["Seconds per phase (pdem: wall time of `run_simulation` between the phase "
                  "boundaries, rank 0; LIGGGHTS: `Loop time` of the phase's `run`), and the speed "
                  "ratio of each interleaved pair:", "", speed_table(rows, dt), ""]
    lines += ["pdem's time per phase: share of the phase's wall time [%] per `Simulation.timers` "
              "entry (mean over ranks, median over launches; `rebuild` without `insertion`, "
              "which it holds; `ghosts` holds the per-step allreduce and the wait for the slower "
              "rank; Python between kernels = wall time minus the timers):", "",
              breakdown_table(breakdown_rows(series)), ""]
    if rows:
        lines += ["LIGGGHTS' own breakdown [% of Loop time]:", "", liggghts_table(series), "",
                  "Physics at the phase ends (first pair, fewest ranks; a pour is chaotic, so "
                  "only particle counts are expected to agree closely):", "",
                  physics_table(series), "", "What still differs between the two inputs: "
                  + "; ".join(notes) + ".", ""]
    lines.append(SCENE_END)
    return "\n".join(lines)


def write_outputs(out, series: dict, text: str, meta: dict) -> None:
    """``scene.md`` (the block), ``scene.csv`` (one row per launch and phase: seconds, pdem's
    timers [s] and rebuilds, LIGGGHTS' breakdown [s] and neighbour builds, the pair's ratio),
    ``scene.json`` (``meta`` and every launch)."""
    (out / "scene.md").write_text(text + "\n")
    cols = (["ranks", "round", "code", "phase", "start", "end", "wall_s", "ratio_pdem_over_liggghts",
             "particles_end", "rebuilds"] + [f"pdem_{t}_s" for t in PDEM_TIMERS]
            + ["pdem_python_s"] + [f"liggghts_{p}_s" for p in LIGGGHTS_PARTS]
            + ["liggghts_neighbour_builds"])
    with open(out / "scene.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, cols, restval="")
        w.writeheader()
        for ranks, runs in series.items():
            for k, r in enumerate(runs):
                for code in ("pdem", "liggghts"):
                    if not r.get(code):
                        continue
                    for p in r[code]["phases"]:
                        row = {"ranks": ranks, "round": k + 1, "code": code, "phase": p["name"],
                               "start": p["start"], "end": p["end"], "wall_s": p["wall_s"]}
                        other = r.get("liggghts" if code == "pdem" else "pdem")
                        q = _phase(other, p["name"]) if other else None
                        if q:
                            pd, lg = (p, q) if code == "pdem" else (q, p)
                            row["ratio_pdem_over_liggghts"] = lg["wall_s"] / pd["wall_s"]
                        if code == "pdem":
                            row["particles_end"] = (p["row_end"] or {}).get("particles", "")
                            row["rebuilds"] = p["rebuilds"]
                            row.update({f"pdem_{t}_s": p["timers"][t] for t in PDEM_TIMERS})
                            row["pdem_python_s"] = p["python_s"]
                        else:
                            row["particles_end"] = p["atoms"]
                            row.update({f"liggghts_{x}_s": v for x, v in p["breakdown"].items()
                                        if x in LIGGGHTS_PARTS})
                            row["liggghts_neighbour_builds"] = p["neighbour_builds"]
                        w.writerow(row)
    (out / "scene.json").write_text(json.dumps(
        {**meta, "series": [{"ranks": k, "rounds": v} for k, v in series.items()]}, indent=1))


def update_scene_section(section: str) -> None:
    """Replace the ``--scene`` block of BENCHMARKS.md (appended under SCENE_HEADING if absent)."""
    text = BENCHMARKS_MD.read_text() if BENCHMARKS_MD.exists() else "# pdem benchmarks\n"
    replaced = _replace_block(text, SCENE_BEGIN, SCENE_END, section)
    BENCHMARKS_MD.write_text(replaced if replaced is not None else
                             text.rstrip() + f"\n\n{SCENE_HEADING}\n\n{section}\n")
