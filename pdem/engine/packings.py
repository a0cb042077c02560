"""Particles of ``[[particles]] file = ...`` blocks: the file read (:mod:`pdem.io.packing`),
its types mapped to the scene's materials and every value checked against the scene.

``load_file_blocks(scene) -> {block index: arrays}`` gives, per file block, ``position``,
``velocity``, ``angular_velocity`` (N, 3) f8, ``radius`` (N,) f8 and ``material`` (N,) i4
(index into ``scene.materials``), in the order of the file's reader (ascending file id, or
CSV row order without an id column). :func:`pdem.engine.generate.build_particles` places them
in declaration order with the other blocks. ``kind_counts(scene)`` counts the
(material, radius) kinds of all blocks, the start-up impact check's input.

Checks (``SceneError`` naming the scene file, ``particles[i].file``, the packing file and the
line or particle): every type in the file is mapped by ``types``; the radius comes from the
file or, for a CSV without a radius column, from the block (exactly one of them) and lies in
[MIN_RADIUS, MAX_LENGTH]; a LAMMPS density or a pdem frame's mass equals that of the mapped
material to 1e-6 relative (pdem's masses come from the materials); centres lie strictly inside
the domain; speeds and spins are finite and within MAX_SPEED / MAX_SPIN; the file holds at
least one and at most MAX_COUNT particles.
"""
from __future__ import annotations

import math
import os

import numpy as np

from pdem.io.packing import (PackingError, read_csv_packing, read_lammps_data,
                             read_pdem_frame)
from pdem.scene import MAX_COUNT, MAX_LENGTH, MAX_SPEED, MAX_SPIN, MIN_RADIUS, SceneError
from pdem.scene.parse_files import resolve_packing_path

DENSITY_TOLERANCE = 1e-6     # relative: a file's density (or mass) against its material's

_cache: dict = {}            # (path, format, step, time, mtime, size) -> packing, newest only


def _read(block, where):
    f = block.file
    st = os.stat(where / "particles.h5" if f.format == "pdem" and where.is_dir() else where)
    key = (str(where), f.format, f.step, f.time, st.st_mtime_ns, st.st_size)
    if key not in _cache:
        if f.format == "lammps-data":
            p = read_lammps_data(where)
        elif f.format == "csv":
            p = read_csv_packing(where)
        else:
            p = read_pdem_frame(where, step=f.step, time=f.time)
        _cache.clear()
        _cache[key] = p
    return _cache[key]


def _where(p: dict, k: int) -> str:
    line = int(p["line"][k])
    return f"line {line} (id {int(p['id'][k])})" if line else f"particle id {int(p['id'][k])}"


def load_file_block(scene, b: int, block) -> dict:
    """The particle arrays of file block ``b`` of ``scene`` (module docstring)."""
    f = block.file
    where = resolve_packing_path(scene.source, f.path)
    label = f'{scene.source}: particles[{b}].file = "{f.path}": '

    def fail(msg):
        return SceneError(label + msg)

    try:
        p = _read(block, where)
    except (PackingError, OSError) as err:
        raise fail(str(err)) from None
    n = len(p["id"])
    if n == 0:
        raise fail(f"{where}: holds no particles")
    if n > MAX_COUNT:
        raise fail(f"{where}: holds {n} particles; at most {MAX_COUNT} per block")
    index = {m.name: k for k, m in enumerate(scene.materials)}
    if block.material:
        mat = np.full(n, index[block.material], np.int32)
    else:
        if "type" not in p:
            raise fail(f"{where}: has no type column for types = {{ ... }} to map; add one, "
                       'or give material = "NAME" for every particle')
        mapping = dict(block.file.types)
        mat = np.zeros(n, np.int32)
        for t in np.unique(p["type"]):
            if int(t) not in mapping:
                k = int(np.flatnonzero(p["type"] == t)[0])
                raise fail(f"{where}: {_where(p, k)}: type {int(t)} has no material; types "
                           "maps " + ", ".join(str(x) for x in sorted(mapping))
                           + f'; add {int(t)} = "NAME" to types')
            mat[p["type"] == t] = index[mapping[int(t)]]
    if "radius" in p:
        if block.radius:
            raise fail(f"{where}: the file has a radius column and the block gives radius = "
                       f"{block.radius:g}; give one of them")
        rad = np.asarray(p["radius"], float)
    elif block.radius:
        rad = np.full(n, float(block.radius))
    else:
        raise fail(f"{where}: has no radius column; give the block radius = R [m]")
    bad = np.flatnonzero(~((rad >= MIN_RADIUS) & (rad <= MAX_LENGTH)))
    if bad.size:
        raise fail(f"{where}: {_where(p, bad[0])}: radius {float(rad[bad[0]])!r}: must be in "
                   f"[{MIN_RADIUS:g}, {MAX_LENGTH:g}] [m]")
    dens = np.array([m.density for m in scene.materials])[mat]
    for key, expected, unit in (("density", dens, "kg/m^3"),
                                ("mass", dens * (4.0 / 3.0) * math.pi * rad ** 3, "kg")):
        if key in p:
            off = np.flatnonzero(~(np.abs(p[key] - expected) <= DENSITY_TOLERANCE * expected))
            if off.size:
                k = int(off[0])
                m = scene.materials[mat[k]]
                raise fail(f"{where}: {_where(p, k)}: {key} {float(p[key][k])!r} {unit} differs "
                           f"from {float(expected[k])!r} {unit}, that of its material {m.name!r} (density "
                           f"{m.density:g}); pdem's masses come from the materials: set "
                           f"materials.{m.name}.density or map the type to another material")
    pos = np.asarray(p["position"], float)
    lo, hi = np.asarray(scene.domain.lo, float), np.asarray(scene.domain.hi, float)
    out = np.flatnonzero(~np.all((pos > lo) & (pos < hi), axis=1))
    if out.size:
        k = int(out[0])
        raise fail(f"{where}: {_where(p, k)}: centre {pos[k].tolist()} must lie strictly "
                   f"inside the domain lo = {list(scene.domain.lo)}, hi = "
                   f"{list(scene.domain.hi)}")
    for key, limit, unit in (("velocity", MAX_SPEED, "m/s"), ("omega", MAX_SPIN, "rad/s")):
        v = np.asarray(p[key], float)
        bad = np.flatnonzero(~np.all(np.abs(v) <= limit, axis=1))
        if bad.size:
            k = int(bad[0])
            raise fail(f"{where}: {_where(p, k)}: {key} {v[k].tolist()}: components must be "
                       f"finite and in [-{limit:g}, {limit:g}] [{unit}]")
    return {"position": pos.copy(), "velocity": np.asarray(p["velocity"], float).copy(),
            "angular_velocity": np.asarray(p["omega"], float).copy(), "radius": rad.copy(),
            "material": mat}


def load_file_blocks(scene) -> dict:
    """``{block index: arrays}`` of every file block of ``scene``."""
    return {b: load_file_block(scene, b, blk) for b, blk in enumerate(scene.particles)
            if blk.file is not None}


def kind_counts(scene) -> dict:
    """``{(material name, radius): count}`` over the scene's blocks and inlets. A file block
    counts as its smallest and its largest sphere per material (the extremes of the contact
    durations a start-up impact check must cover), each with the material's count; so does a
    block or inlet with a radius distribution (the smallest and largest radius it allows)."""
    counts: dict = {}

    def add(key, n):
        counts[key] = counts.get(key, 0) + n

    files = load_file_blocks(scene) if any(b.file is not None for b in scene.particles) else {}
    for b, blk in enumerate(scene.particles):
        if b in files:
            arr = files[b]
            for m in np.unique(arr["material"]):
                r = arr["radius"][arr["material"] == m]
                name = scene.materials[int(m)].name
                for radius in sorted({float(r.min()), float(r.max())}):
                    add((name, radius), len(r))
            continue
        n = len(blk.positions) if blk.positions is not None else blk.count
        for radius in sorted(set(blk.radius_range)):
            add((blk.material, float(radius)), n)
    for i in getattr(scene, "inlets", ()):
        for radius in sorted(set(i.radius_range)):
            add((i.material, float(radius)), i.count)
    return counts
