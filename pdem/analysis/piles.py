"""Piles from a run's frames: the angle of repose per compartment, the settled state, the free fall.

Reads the frames of ``particles.h5`` (:func:`frame_index`, :func:`read_frame`), splits the box
into compartments from the scene's walls (:func:`pile_geometry`: a baffle splits the box) and
fits the angle of repose in each (:func:`pdem.analysis.pile.angle_of_repose`).
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Optional

import numpy as np

from pdem.analysis.pile import angle_of_repose, write_pile_json
from pdem.io import list_frames, open_h5
from pdem.model import pile_axes

__all__ = ["frame_index", "read_frame", "nearest_frame", "particle_speeds", "final_state_summary",
           "first_landing_time", "pile_geometry", "measure_piles"]


# ------------------------------------------------------------------------------------------
# frames
# ------------------------------------------------------------------------------------------

def frame_index(h5_path: Path) -> list:
    """``[(group, time, n)]`` of the frames in ``particles.h5``, in step order (empty if none)."""
    if not Path(h5_path).exists():
        return []
    with open_h5(h5_path) as h5:
        return [(f["group"], f["time"], f["n"]) for f in list_frames(h5)]


def read_frame(h5_path: Path, group: str) -> dict:
    with open_h5(h5_path) as h5:
        g = h5[group]
        d = {k: np.asarray(g[k]) for k in g.keys()}
        d["time"] = float(g.attrs["time"])
    return d


def nearest_frame(frames: list, t: float) -> Optional[tuple]:
    if not frames:
        return None
    return min(frames, key=lambda f: abs(f[1] - t))


def particle_speeds(frame: dict) -> np.ndarray:
    v = frame.get("v")
    if v is None or len(v) == 0:
        return np.zeros(0)
    return np.linalg.norm(v, axis=1)


def final_state_summary(h5_path: Path, frames: list) -> dict:
    if not frames:
        return {}
    fr = read_frame(h5_path, frames[-1][0])
    s = particle_speeds(fr)
    d = {"time": fr["time"], "particles": int(len(fr["position"]))}
    if len(s):
        p95 = float(np.percentile(s, 95))
        d.update(median_speed=float(np.median(s)), p95_speed=p95, max_speed=float(s.max()))
    return d


# ------------------------------------------------------------------------------------------
# angle of repose
# ------------------------------------------------------------------------------------------

def first_landing_time(scene) -> Optional[float]:
    """Earliest time [s] a sphere of an inlet or a generated block can touch the floor.

    Free fall from rest height h (lowest centre of the insertion region above the floor, minus
    the radius) with initial speed v0 towards the floor: h = v0 t + g t^2 / 2, so
    t = (sqrt(v0^2 + 2 g h) - v0) / g, plus the inlet's start time. The floor is the plane wall
    facing up (normal against gravity) with the highest point along the up axis. None without
    gravity or without such a floor."""
    g = np.asarray(scene.simulation.gravity, float)
    g_mag = float(np.linalg.norm(g))
    if g_mag == 0.0:
        return None
    down = g / g_mag
    floors = [float(-np.dot(w.point, down)) for w in scene.walls
              if w.kind == "plane" and float(np.dot(w.normal, down)) < -0.999]
    if not floors:
        return None
    floor = max(floors)
    sources = [(b.region_lo, b.region_hi, b.velocity, 0.0)
               for b in scene.particles if b.region_lo is not None]
    sources += [(i.region_lo, i.region_hi, i.velocity, i.start) for i in scene.inlets]
    times = []
    for lo, hi, velocity, start in sources:
        corners = np.array([[a, b, c] for a in (lo[0], hi[0]) for b in (lo[1], hi[1])
                            for c in (lo[2], hi[2])], float)
        # centres lie at least one radius inside the region, so the lowest sphere bottom is at
        # the region's lowest point
        h = max(float(np.min(-corners @ down)) - floor, 0.0)
        v0 = float(np.dot(velocity, down))
        times.append(start + (math.sqrt(max(v0 * v0 + 2.0 * g_mag * h, 0.0)) - v0) / g_mag)
    return min(times) if times else None


def pile_geometry(scene) -> dict:
    """Long and up axes and the compartments along the long axis, from the scene's walls.

    Up = against gravity; long = the longer horizontal extent of the domain. The box ends are
    the plane walls whose normal is along the long axis; a rectangle wall lying in a plane
    normal to the long axis (a baffle) splits the box into compartments. For the sandpile:
    x in [0, 0.2] (left of the baffle, where the feed falls) and [0.2, 0.3]."""
    lo, hi = np.asarray(scene.domain.lo, float), np.asarray(scene.domain.hi, float)
    up, long_axis = pile_axes(scene.simulation.gravity, lo, hi)
    ends, splits = [], []
    for w in scene.walls:
        if w.kind == "plane":
            n = np.asarray(w.normal, float)
            if abs(abs(n[long_axis]) - 1.0) < 1e-9:
                ends.append(float(w.point[long_axis]))
        elif w.kind == "rectangle":
            e1, e2 = np.asarray(w.edge1, float), np.asarray(w.edge2, float)
            if abs(e1[long_axis]) < 1e-12 and abs(e2[long_axis]) < 1e-12:
                splits.append((float(w.corner[long_axis]), w.name or "plate"))
    a = min(ends) if ends else float(lo[long_axis])
    b = max(ends) if len(ends) > 1 else float(hi[long_axis])
    cuts = sorted(s for s in splits if a < s[0] < b)
    edges = [a] + [c[0] for c in cuts] + [b]
    comps = []
    for i in range(len(edges) - 1):
        if cuts:
            name = cuts[0][1]
            where = f"left of the {name}" if i == 0 else (
                f"right of the {name}" if len(cuts) == 1 else f"compartment {i + 1}")
            key = "left" if i == 0 and len(cuts) == 1 else ("right" if len(cuts) == 1 else f"c{i + 1}")
        else:
            where, key = "whole box", "box"
        comps.append({"key": key, "name": where, "bounds": (edges[i], edges[i + 1])})
    return {"long_axis": long_axis, "up_axis": up, "compartments": comps}


def measure_piles(run_dir: Path, scene, frames: list) -> dict:
    """Angle of repose of the last frame in every compartment; writes ``pile-<key>.json``."""
    if scene is None or not frames:
        return {"error": "no frames" if scene is not None else "scene not loaded"}
    geo = pile_geometry(scene)
    fr = read_frame(run_dir / "particles.h5", frames[-1][0])
    out = {"time": fr["time"], "long_axis": geo["long_axis"], "up_axis": geo["up_axis"],
           "compartments": {}}
    for comp in geo["compartments"]:
        entry = {"name": comp["name"], "bounds": list(comp["bounds"])}
        try:
            m = angle_of_repose(fr["position"], fr["radius"], geo["long_axis"], geo["up_axis"],
                                bounds=comp["bounds"])
            path = write_pile_json(run_dir / f"pile-{comp['key']}.json", m)
            entry.update(left_angle_deg=m.left_angle_deg, right_angle_deg=m.right_angle_deg,
                         mean_angle_deg=m.mean_angle_deg, peak_position=m.peak_position,
                         peak_height=m.peak_height, n_particles=m.n_particles,
                         left_stderr_deg=m.left.angle_stderr_deg if m.left else None,
                         right_stderr_deg=m.right.angle_stderr_deg if m.right else None,
                         notes=m.notes, json=str(path.name))
            entry["_measurement"] = m
        except ValueError as exc:
            entry["error"] = str(exc)
        out["compartments"][comp["key"]] = entry
    return out
