"""The report of ``python -m pdem study paper`` (:mod:`pdem.app.study`): pictures, tables, text.

From the summaries of the cases (:func:`pdem.app.study.summarize_case`) this writes the max
kinetic energy chart (:func:`write_chart`), the side-view snapshots (:func:`write_snapshots`,
:func:`render_snapshot`), ``study.csv`` (:func:`write_csv`) and the text of ``report.md``
(:func:`write_report`).
"""
from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import Optional

import numpy as np

from pdem.analysis.piles import nearest_frame, particle_speeds, pile_geometry, read_frame
from pdem.app.text import duration, number

SNAPSHOT_TIMES = (0.5, 1.0, 5.0)     # s: the paper's snapshots
SETTLED_SPEED = 0.05                 # m/s: 95th-percentile speed below which a state is "settled"
SETTLED_COORDINATION = 2.0           # contacts per particle (walls included) needed as well


def _legend(r: dict) -> str:
    """A case's label with its stiffness and time step, for legends and panel titles."""
    dt = r.get("dt")
    red = r.get("stiffness_reduction")
    parts = [r["label"]]
    if red is not None:
        parts.append("E" if red == 1 else f"E/{red:g}")
    if dt:
        parts.append(f"dt {dt:.0e} s")
    return f"{parts[0]} ({', '.join(parts[1:])})" if len(parts) > 1 else parts[0]


def _main_measurement(r: dict):
    """The measurement of the compartment holding the most particles (the pile itself)."""
    comps = r.get("angle_of_repose", {}).get("compartments", {})
    best = None
    for e in comps.values():
        m = e.get("_measurement")
        if m is not None and (best is None or m.n_particles > best.n_particles):
            best = m
    return best


# ------------------------------------------------------------------------------------------
# pictures
# ------------------------------------------------------------------------------------------

def write_chart(out_dir: Path, results: list) -> dict:
    """``max_kinetic_energy.png``: every case's curves on one chart (the paper's Figure 2).
    Returns ``{"chart": file name}``, ``{"chart_error": why}``, or ``{}`` without diagnostics."""
    from pdem.io import plot_kinetic_energy

    files = {}
    runs = [(_legend(r), Path(r["run_dir"]) / "diagnostics.csv") for r in results
            if (Path(r["run_dir"]) / "diagnostics.csv").exists()]
    if runs:
        try:
            plot_kinetic_energy(runs, out_dir / "max_kinetic_energy.png", max_col="max_kinetic_energy",
                                total_col="total_kinetic_energy",
                                title="Maximum particle kinetic energy (the paper's Figure 2)")
            files["chart"] = "max_kinetic_energy.png"
        except Exception as exc:  # noqa: BLE001 - reported, not fatal
            files["chart_error"] = str(exc)
    return files


def write_snapshots(out_dir: Path, results: list, scene) -> list:
    """A side view of every case at each of :data:`SNAPSHOT_TIMES` within the simulated span
    (``snapshot_t0.50.png`` ...) and of every case's last frame with its pile measurement
    (``snapshot_final.png``). Returns ``[{"time": t or "final", "file": name}]``."""
    snapshots = []
    end = max((r.get("simulated_time", 0.0) for r in results), default=0.0)
    targets = [t for t in SNAPSHOT_TIMES if t <= end + 0.5 * scene.output.interval]
    for t in targets:
        panels = []
        for r in results:
            fr_info = nearest_frame(r["frames"], t)
            if fr_info is None or (r.get("simulated_time", 0) < t - 0.5 * scene.output.interval):
                msg = (f"stopped at t = {r.get('simulated_time', 0):.3f} s ({r['status']})"
                       if r["status"] != "completed" else "not simulated this far")
                panels.append((_legend(r), None, msg, None))
            else:
                panels.append((_legend(r), read_frame(Path(r["run_dir"]) / "particles.h5", fr_info[0]),
                               "", None))
        name = f"snapshot_t{t:.2f}.png"
        render_snapshot(out_dir / name, panels, scene, f"Snapshot at t = {t:g} s (side view)")
        snapshots.append({"time": t, "file": name})
    panels = []
    for r in results:
        if not r["frames"]:
            panels.append((_legend(r), None, "no frames", None))
            continue
        fr = read_frame(Path(r["run_dir"]) / "particles.h5", r["frames"][-1][0])
        tag = r["status"] if r["status"] != "completed" else ""
        panels.append((_legend(r), fr, tag, _main_measurement(r)))
    render_snapshot(out_dir / "snapshot_final.png", panels, scene,
                    "Final state of every case (red: free surface and fitted flanks)")
    snapshots.append({"time": "final", "file": "snapshot_final.png"})
    return snapshots


def _figure(w, h):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    fig = Figure(figsize=(w, h), layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _draw_walls(ax, scene, long_axis, up_axis, zlim):
    for w in scene.walls:
        if w.kind == "plane":
            n = np.asarray(w.normal, float)
            if abs(abs(n[long_axis]) - 1) < 1e-9:
                ax.plot([w.point[long_axis]] * 2, zlim, color="0.3", lw=2)
            elif abs(abs(n[up_axis]) - 1) < 1e-9:
                ax.axhline(w.point[up_axis], color="0.3", lw=2)
        elif w.kind == "rectangle":
            c, e1, e2 = (np.asarray(v, float) for v in (w.corner, w.edge1, w.edge2))
            pts = np.array([c, c + e1, c + e1 + e2, c + e2, c])
            ax.plot(pts[:, long_axis], pts[:, up_axis], color="0.3", lw=3)


def render_snapshot(path: Path, panels: list, scene, title: str, vmax: Optional[float] = None) -> Path:
    """Side view: one panel per case, spheres drawn to scale (radius in data units), coloured by
    speed; front-most spheres (smallest coordinate across the thickness) drawn last.

    ``panels``: ``[(label, frame dict or None, message, measurement or None)]``; a panel without a
    frame shows ``message``; a measurement overlays the surface points and the fitted flanks."""
    from matplotlib.collections import EllipseCollection
    from matplotlib.colors import Normalize

    geo = pile_geometry(scene)
    la, ua = geo["long_axis"], geo["up_axis"]
    depth = [k for k in range(3) if k not in (la, ua)][0]
    lo, hi = np.asarray(scene.domain.lo, float), np.asarray(scene.domain.hi, float)
    tops = [float(np.max(f["position"][:, ua] + f["radius"])) for _, f, _, _ in panels
            if f is not None and len(f["position"])]
    zmax = min(hi[ua], max(tops) + 0.02) if tops else hi[ua]
    zlim = (lo[ua], zmax)
    xlim = (lo[la], hi[la])
    aspect = (zlim[1] - zlim[0]) / (xlim[1] - xlim[0])
    n = len(panels)
    # tall scenes (feed still in the air) side by side, flat ones (a settled pile) stacked
    if aspect > 0.8:
        pw = min(4.5, 13.0 / n)
        fig = _figure(pw * n, pw * aspect + 1.6)
        axes = fig.subplots(1, n, squeeze=False)[0, :]
    else:
        pw = 9.0
        fig = _figure(pw, (pw * aspect + 0.6) * n + 1.4)
        axes = fig.subplots(n, 1, squeeze=False)[:, 0]
    speeds = [particle_speeds(f) for _, f, _, _ in panels if f is not None]
    if vmax is None:
        allv = np.concatenate(speeds) if speeds else np.zeros(1)
        vmax = max(float(np.percentile(allv, 99)) if allv.size else 0.0, 1e-3)
    norm = Normalize(0.0, vmax)
    coll = None
    for ax, (label, fr, msg, meas) in zip(axes, panels):
        ax.set_xlim(*xlim)
        ax.set_ylim(*zlim)
        ax.set_aspect("equal")
        _draw_walls(ax, scene, la, ua, zlim)
        if fr is None or not len(fr["position"]):
            ax.text(0.5, 0.5, msg or "no frame", transform=ax.transAxes, ha="center", va="center")
            ax.set_title(label, fontsize=9)
            continue
        p, r, s = fr["position"], fr["radius"], particle_speeds(fr)
        order = np.argsort(-p[:, depth], kind="stable")
        coll = EllipseCollection(2 * r[order], 2 * r[order], np.zeros(len(order)), units="xy",
                                 offsets=np.stack([p[order, la], p[order, ua]], 1),
                                 offset_transform=ax.transData, cmap="viridis", norm=norm,
                                 edgecolors="k", linewidths=0.15)
        coll.set_array(s[order] if len(s) else np.zeros(len(order)))
        ax.add_collection(coll)
        if meas is not None:
            ax.plot(meas.surface[:, 0], meas.surface[:, 1], ".", color="tab:red", ms=3)
            for f in (meas.left, meas.right):
                if f is None:
                    continue
                xs = np.array([f.points[:, 0].min(), f.points[:, 0].max()])
                ax.plot(xs, f.intercept + f.slope * xs, "-", color="tab:red", lw=1.5)
                ax.text(xs.mean(), f.intercept + f.slope * xs.mean() + 0.01,
                        f"{f.angle_deg:.1f}°", color="tab:red", fontsize=8, ha="center")
        ax.set_title(f"{label}\nt = {fr['time']:.3f} s, {len(p)} particles" + (f" ({msg})" if msg else ""),
                     fontsize=9)
        ax.set_ylabel("z [m]" if ua == 2 else f"axis {ua} [m]")
        ax.set_xlabel("x [m]" if la == 0 else f"axis {la} [m]")
    fig.suptitle(title, fontsize=10)
    if coll is not None:
        cb = fig.colorbar(coll, ax=list(axes), orientation="horizontal", shrink=0.5, aspect=40)
        cb.set_label("speed [m/s]")
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=130)
    return path


# ------------------------------------------------------------------------------------------
# study.csv
# ------------------------------------------------------------------------------------------

CSV_COLUMNS = ["key", "scene", "stiffness_reduction", "dt", "dt_over_rayleigh", "status",
               "stopped_at", "simulated_time", "steps", "wall_seconds", "process_seconds",
               "steps_per_second", "wall_per_simulated_second", "estimated_full_seconds",
               "max_ke_peak", "max_ke_peak_time", "max_ke_final", "total_ke_final", "removed",
               "settled", "p95_speed", "angle_left_compartment_mean_deg",
               "angle_left_compartment_left_deg", "angle_left_compartment_right_deg",
               "angle_right_compartment_mean_deg"]


def write_csv(path: Path, results: list) -> None:
    with open(path, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(CSV_COLUMNS)
        for r in results:
            comps = r.get("angle_of_repose", {}).get("compartments", {})
            first = next(iter(comps.values()), {}) if comps else {}
            second = list(comps.values())[1] if len(comps) > 1 else {}
            fs = r.get("final_state", {})
            row = dict(r, settled=fs.get("settled"), p95_speed=fs.get("p95_speed"),
                       angle_left_compartment_mean_deg=first.get("mean_angle_deg"),
                       angle_left_compartment_left_deg=first.get("left_angle_deg"),
                       angle_left_compartment_right_deg=first.get("right_angle_deg"),
                       angle_right_compartment_mean_deg=second.get("mean_angle_deg"))
            w.writerow(["" if row.get(c) is None else row.get(c) for c in CSV_COLUMNS])


# ------------------------------------------------------------------------------------------
# report.md
# ------------------------------------------------------------------------------------------

def write_report(record: dict, results: list) -> str:
    by_key = {r["key"]: r for r in results}
    comp = record["comparison"]
    L = []
    L.append("# pdem study: the paper's sandpile, initial vs reduction 1\n")
    L.append(f"pdem {record['pdem_version']}, {record['date']}; `{record['command']}`; "
             f"{record['ranks']} rank(s) per case on a machine with {record['cpu_count']} CPU(s); "
             f"the whole study took {duration(record['study_seconds'])}.\n")
    dur = record["duration"]
    scene_dur = next((r.get("scene_duration") for r in results if r.get("scene_duration")), None)
    if dur is not None and scene_dur and dur < scene_dur:
        landing = record.get("first_landing_time")
        when = (f"the first spheres poured from the inlet land at about t = {landing:.2f} s"
                if landing is not None else "the first spheres land some time after the start")
        L.append(f"**Short look**: {dur:g} s of simulated time per case instead of the paper's "
                 f"{scene_dur:g} s. The pile builds up while the inlet pours: {when}, so a run "
                 "shorter than that shows free fall only (identical in all cases, no contacts, no "
                 "pile), and a run that stops while the pour goes on measures a growing heap, not "
                 "the settled pile's angle of repose.\n")

    L.append("## Setup\n")
    L.append("Reference: Gemeli, Casarin & Trentin (2023): 4000 alumina spheres (6 mm) settle in a "
             "glass box with a baffle (the sandpile of Zhou et al. 1999). Each case is a "
             "`pdem run` subprocess; its folder holds diagnostics.csv, particles.h5/.xmf and run.log.\n")
    L.append("| case | paper's configuration | scene | E, G divided by | dt [s] | dt / t_Rayleigh | note |")
    L.append("|---|---|---|---|---|---|---|")
    for r in results:
        L.append(f"| {r['key']} | {r['paper']} | {r['scene']} | {number(r.get('stiffness_reduction'), 'g')} | "
                 f"{number(r.get('dt'), '.0e')} | {number(r.get('dt_over_rayleigh'), '.2f')} | {r['note']} |")
    L.append("")

    L.append("## Stability\n")
    L.append("| case | status | simulated [s] | steps | max overlap / radius at the end | removed particles |")
    L.append("|---|---|---|---|---|---|")
    for r in results:
        st = r["status"] + (f" at t = {number(r.get('stopped_at'), '.4g')} s" if r["status"] == "unstable" else "")
        L.append(f"| {r['key']} | {st} | {number(r.get('simulated_time'), '.4g')} | {number(r.get('steps'), 'd')} | "
                 f"{number(r.get('max_overlap_ratio_final'), '.3g')} | {number(r.get('removed'), 'd')} |")
    L.append("")
    pd = by_key.get("reduction1-paper-dt")
    if pd is not None:
        if pd["status"] == "unstable":
            L.append(f"**Finding: \"reduction 1\" at the paper's dt ({number(pd.get('dt'), '.0e')} s = "
                     f"{number(pd.get('dt_over_rayleigh'), '.2f')} t_Rayleigh) is unstable.** pdem's "
                     f"stability monitor stopped it at t = {number(pd.get('stopped_at'), '.4g')} s: "
                     f"{pd['reason']}\n")
        elif pd["status"] == "completed":
            end = pd.get("simulated_time") or 0.0
            L.append(f"\"reduction 1\" at the paper's dt ({number(pd.get('dt'), '.0e')} s) ran to t = "
                     f"{end:.4g} s without being stopped."
                     + (" That is too short to judge: the particles are still in free fall, "
                        "there have been no contacts yet. pdem's scene notes (pdem/scene/"
                        "embedded/sandpile.toml) record that at this dt head-on impacts gain energy and "
                        "that the stability monitor stops the run at about t = 0.14 s, just after "
                        "the first spheres land; run with `--duration 0.2` or more to see it."
                        if end < 0.14 else
                        " At this dt the paper's choice held up over the simulated span.") + "\n")
        else:
            L.append(f"\"reduction 1\" at the paper's dt did not run: {pd['reason']}\n")
    for r in results:
        if r["status"] == "failed":
            L.append(f"**{r['key']} FAILED** (exit status {r['exit_code']}): {r['reason']} "
                     f"(see {r['key']}/run.log)\n")
        elif r["status"] == "unstable" and r["key"] != "reduction1-paper-dt":
            L.append(f"**{r['key']} was stopped as unstable** at t = {number(r.get('stopped_at'), '.4g')} s: "
                     f"{r['reason']}\n")

    L.append("## Cost: wall time and speed-up\n")
    L.append("Wall time of the time loop (from the run's own clock; the process time adds start-up, "
             "Numba cache loading and particle placement). The estimate for the scene's full "
             "duration extrapolates this run's step rate; the early free fall (no contacts) is "
             "faster than the settled pile, so the estimate is a lower bound.\n")
    L.append("| case | steps | loop wall time | process time | steps/s | wall s per simulated s | "
             f"estimated for {number(scene_dur, 'g')} s |")
    L.append("|---|---|---|---|---|---|---|")
    for r in results:
        L.append(f"| {r['key']} | {number(r.get('steps'), 'd')} | {duration(r.get('wall_seconds'))} | "
                 f"{duration(r.get('process_seconds'))} | {number(r.get('steps_per_second'), ',.0f')} | "
                 f"{number(r.get('wall_per_simulated_second'), '.3g')} | "
                 f"{duration(r.get('estimated_full_seconds'))} |")
    L.append("")
    for key, c in comp.items():
        s = c.get("speedup_wall_per_simulated_second")
        if s is not None:
            L.append(f"- Speed-up of {key} over initial (wall time per simulated second): "
                     f"**{s:.2f}x**" + (f" ({c['step_ratio']:.1f}x fewer steps)" if c.get("step_ratio") else "")
                     + (f"; whole process: {c['speedup_process']:.2f}x" if c.get("speedup_process") else "")
                     + ".")
    if "initial" not in by_key:
        L.append("- (no \"initial\" case in this study: no speed-up)")
    L.append("")

    L.append("## Maximum kinetic energy (the paper's Figure 2)\n")
    if record["files"].get("chart"):
        L.append(f"![max kinetic energy]({record['files']['chart']})\n")
    else:
        L.append(f"(chart not written: {record['files'].get('chart_error', 'no diagnostics')})\n")
    times = [f"{t:g}" for t in SNAPSHOT_TIMES]
    L.append("| case | peak max KE [J] | at t [s] | final max KE [J] | final total KE [J] | "
             + " | ".join(f"max KE at {t} s [J]" for t in times) + " |")
    L.append("|---|---|---|---|---|" + "---|" * len(times))
    for r in results:
        at = r.get("max_ke_at", {})
        L.append(f"| {r['key']} | {number(r.get('max_ke_peak'))} | {number(r.get('max_ke_peak_time'), '.4g')} | "
                 f"{number(r.get('max_ke_final'))} | {number(r.get('total_ke_final'))} | "
                 + " | ".join(number(at[t]["max_ke"]) if t in at else "-" for t in times) + " |")
    L.append("")
    for key, c in comp.items():
        if c.get("max_ke_ratio_at") or c.get("max_ke_final_ratio"):
            parts = [f"{v:.3g} at {t} s" for t, v in c.get("max_ke_ratio_at", {}).items()]
            if c.get("max_ke_final_ratio") is not None:
                parts.append(f"{c['max_ke_final_ratio']:.3g} at the end")
            L.append(f"- max KE of {key} / initial: " + ", ".join(parts) + ".")
    L.append("")

    L.append("## Snapshots\n")
    L.append("Side views (x-z), every sphere drawn to scale, coloured by speed; the frame nearest "
             "to each time is used (frames every output.interval of the scene). Grey: the walls "
             "and the baffle. The paper shows 0.5, 1.0 and 5.0 s; those beyond the simulated "
             "duration are left out.\n")
    for s in record["snapshots"]:
        label = f"t = {s['time']:g} s" if s["time"] != "final" else "final state"
        L.append(f"### {label}\n\n![{label}]({s['file']})\n")

    L.append("## Angle of repose\n")
    L.append("Measured on the last frame of every case with `pdem.analysis.pile.angle_of_repose` in each "
             "compartment of the box (split by the baffle): free surface = highest particle top in "
             "columns of 2 particle diameters along x; peak = highest 3-column mean; each flank "
             "fitted by least squares between 15 % and 85 % of its toe-to-peak height (crest and toe "
             "excluded). A flank missing (-) means the pile leans on a wall or the baffle on that "
             "side. +- is the standard error of the fitted slope. \"settled\": 95 % of the particles "
             f"slower than {SETTLED_SPEED} m/s and at least {SETTLED_COORDINATION:g} contacts per "
             "particle (walls included); an unsettled state gives the shape of a moving heap (or of "
             "spheres still in flight from the inlet), not an angle of repose.\n")
    L.append("| case | t [s] | settled (95th pct speed, contacts) | compartment | left flank [deg] | right flank [deg] | "
             "mean [deg] | peak x, height [m] | note |")
    L.append("|---|---|---|---|---|---|---|---|---|")
    for r in results:
        aor = r.get("angle_of_repose", {})
        fs = r.get("final_state", {})
        settled = (("yes" if fs.get("settled") else "**no**")
                   + f" ({number(fs.get('p95_speed'), '.2g')} m/s, {number(fs.get('coordination'), '.2g')} contacts/particle)"
                   if fs else "-")
        if "compartments" not in aor:
            L.append(f"| {r['key']} | - | {settled} | - | - | - | - | - | {aor.get('error', '')} |")
            continue
        for ck, e in aor["compartments"].items():
            if "error" in e:
                L.append(f"| {r['key']} | {number(aor['time'], '.4g')} | {settled} | {e['name']} | - | - | - | - | "
                         f"not measurable: {e['error']} |")
                continue

            def ang(side):
                a = e.get(f"{side}_angle_deg")
                sd = e.get(f"{side}_stderr_deg")
                return "-" if a is None else f"{a:.1f}" + (f" +- {sd:.1f}" if sd is not None and math.isfinite(sd) else "")
            L.append(f"| {r['key']} | {number(aor['time'], '.4g')} | {settled} | {e['name']} | {ang('left')} | "
                     f"{ang('right')} | {number(e.get('mean_angle_deg'), '.1f')} | "
                     f"{number(e.get('peak_position'), '.3f')}, {number(e.get('peak_height'), '.3f')} | "
                     f"{'; '.join(e.get('notes', []))} |")
    L.append("")
    for key, c in comp.items():
        for ck, d in c.get("angle_difference_deg", {}).items():
            parts = [f"{side} {v:+.1f} deg" for side, v in d.items()]
            L.append(f"- angle of repose, {key} minus initial, compartment {ck}: " + ", ".join(parts) + ".")
    L.append("")

    L.append("## What the paper did not have\n")
    bullets = []
    for key, c in comp.items():
        if c.get("speedup_wall_per_simulated_second"):
            bullets.append(f"Speed-up of {key}: {c['speedup_wall_per_simulated_second']:.2f}x wall time "
                           "per simulated second against initial (the paper gives none).")
        for ck, d in c.get("angle_difference_deg", {}).items():
            if "mean" in d:
                bullets.append(f"Angle of repose difference {key} - initial ({ck} compartment): "
                               f"{d['mean']:+.1f} deg.")
    if pd is not None:
        bullets.append("Stability of the paper's own dt for reduction 1: "
                       + (f"unstable, stopped at t = {number(pd.get('stopped_at'), '.4g')} s."
                          if pd["status"] == "unstable" else
                          f"{pd['status']} over {number(pd.get('simulated_time'), '.4g')} s."))
    bullets.append("Max kinetic energy curves of all cases as numbers (study.csv, study.json) and "
                   "on one chart.")
    init = by_key.get("initial")
    if init and init.get("estimated_full_seconds"):
        bullets.append(f"Cost of the initial case for the full {number(scene_dur, 'g')} s on "
                       f"{record['ranks']} rank(s): about {duration(init['estimated_full_seconds'])} "
                       "(extrapolated).")
    L.extend(f"- {b}" for b in bullets)
    L.append("")
    L.append("## Files\n")
    L.append("- `study.json`: every number above; `study.csv`: one row per case")
    L.append(f"- `{record['files'].get('chart', 'max_kinetic_energy.png')}`; "
             + ", ".join(f"`{s['file']}`" for s in record["snapshots"]))
    L.append("- `<case>/`: diagnostics.csv, particles.h5 + particles.xmf (ParaView), run.log, "
             "pile-<compartment>.json (surface points, fits, residuals)")
    L.append("")
    return "\n".join(L)
