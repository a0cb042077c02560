"""Particle packings in and out: LAMMPS/LIGGGHTS data files, CSV with named columns, and
frames of a pdem run (``particles.h5``). Plain numpy in and out; nothing here knows scenes.

A *packing* is a dict of arrays over N particles, in the order described per reader:

============  ===========  ==================================================================
``id``        (N,) i8      the file's particle id
``type``      (N,) i8      the file's type (LAMMPS atom type, 1-based; pdem material index)
``radius``    (N,) f8      [m] (absent from a CSV without a ``radius`` column)
``density``   (N,) f8      [kg/m^3] (LAMMPS data)
``mass``      (N,) f8      [kg] (pdem frames)
``position``  (N, 3) f8    centre [m]
``velocity``  (N, 3) f8    [m/s] (zero where the file has none)
``omega``     (N, 3) f8    angular velocity [rad/s] (zero where the file has none)
``line``      (N,) i8      line of the file the particle is on (0 for pdem frames)
============  ===========  ==================================================================

Readers raise :class:`PackingError` (a ValueError) whose message starts with the file and,
where there is one, the line. Numbers are written with ``repr(float)``, which reads back as
the same IEEE double, so a packing written and read back is the same packing.

LAMMPS data (``read_data``; ``atom_style sphere`` of LAMMPS, ``granular`` of LIGGGHTS)
    The first line is a title. Header lines (``N atoms``, ``N atom types``, ``xlo xhi``,
    ``ylo yhi``, ``zlo zhi``; a triclinic ``xy xz yz`` is refused; other header lines are
    skipped) come before the first section. A section starts with its keyword on a line of its
    own (``Atoms`` may carry ``# sphere`` / ``# granular``; another style is refused); sections
    other than ``Atoms`` and ``Velocities`` are skipped. ``Atoms`` lines:
    ``atom-ID atom-type diameter density x y z`` and optionally the image flags ``nx ny nz``,
    which unwrap the position by whole box lengths; ``Velocities`` lines:
    ``atom-ID vx vy vz wx wy wz``. Comments run from ``#`` to the end of the line. Particles
    are returned in ascending id order. The file must use SI units (``units si``).
CSV
    A header row of column names, then one row per particle; blank lines and lines starting
    with ``#`` are skipped. Columns: ``x, y, z`` (required), ``radius``, ``vx, vy, vz``,
    ``wx, wy, wz`` (each triple all or none), ``id``, ``type``; in any order, no others.
    Particles are returned in ascending id order when there is an ``id`` column, else in row
    order (ids 0..N-1).
pdem frame
    ``particles.h5`` of a run folder (the folder or the file itself): the frame of a given
    step, or the one nearest a given time (the earlier on a tie), or else the last frame, via
    :func:`pdem.io.list_frames`. Particles in ascending id order.
"""
from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np

from pdem.io._common import open_h5
from pdem.io.xdmf import list_frames

__all__ = ["PackingError", "read_lammps_data", "write_lammps_data", "read_csv_packing",
           "write_csv_packing", "read_pdem_frame", "CSV_COLUMNS"]

CSV_COLUMNS = ("id", "type", "x", "y", "z", "radius", "vx", "vy", "vz", "wx", "wy", "wz")
_LAMMPS_STYLES = ("sphere", "granular")
_AXES = (("xlo", "xhi"), ("ylo", "yhi"), ("zlo", "zhi"))


class PackingError(ValueError):
    """A packing file that cannot be read; the message names the file (and the line)."""


def _sorted_by_id(p: dict, path) -> dict:
    ids = p["id"]
    order = np.argsort(ids, kind="stable")
    ids = ids[order]
    dup = np.flatnonzero(ids[1:] == ids[:-1])
    if dup.size:
        k = order[dup[0] + 1]
        raise PackingError(f"{path}: line {int(p['line'][k])}: id {int(ids[dup[0]])} appears "
                           "twice; particle ids must be unique")
    return {k: (v[order] if isinstance(v, np.ndarray) and v.shape[:1] == ids.shape else v)
            for k, v in p.items()}


def _numbers(fields, path, lineno, what, kinds):
    try:
        return [int(f) if k == "i" else float(f) for f, k in zip(fields, kinds)]
    except ValueError:
        raise PackingError(f"{path}: line {lineno}: {what} must be numbers: "
                           + " ".join(fields)) from None


# ------------------------------------------------------------------------------ LAMMPS data
def read_lammps_data(path) -> dict:
    """Read a LAMMPS/LIGGGHTS data file of atom style sphere/granular (module docstring).

    Returns the packing (``id``, ``type``, ``radius`` = diameter / 2, ``density``, ``position``,
    ``velocity``, ``omega``, ``line``) plus ``lo``, ``hi`` (box bounds, (3,)) and ``atom_types``.
    """
    try:
        lines = Path(path).read_text(encoding="utf-8").splitlines()
    except (OSError, UnicodeDecodeError) as err:
        raise PackingError(f"{path}: cannot read: {err}") from None
    natoms, ntypes = None, None
    lo, hi = [None] * 3, [None] * 3
    section, seen = None, set()
    atoms, vels = [], []
    for lineno, raw in enumerate(lines[1:], start=2):
        text, _, comment = raw.partition("#")
        f = text.split()
        if not f:
            continue
        if f[0][0].isalpha():                      # a section keyword
            section = " ".join(f)
            if section in seen:
                raise PackingError(f"{path}: line {lineno}: a second {section} section")
            seen.add(section)
            style = comment.split()[0] if comment.split() else ""
            if section == "Atoms" and style and style not in _LAMMPS_STYLES:
                raise PackingError(f"{path}: line {lineno}: Atoms # {style}: pdem reads atom "
                                   "styles sphere and granular (id type diameter density x y z)")
            continue
        if section is None:                        # header
            if f[-2:] == ["atom", "types"] and len(f) == 3:
                ntypes = _numbers(f[:1], path, lineno, "the number of atom types", "i")[0]
            elif f[-1] == "atoms" and len(f) == 2:
                natoms = _numbers(f[:1], path, lineno, "the number of atoms", "i")[0]
            elif f[-3:] == ["xy", "xz", "yz"]:
                raise PackingError(f"{path}: line {lineno}: a triclinic box (xy xz yz); pdem "
                                   "reads orthogonal boxes only")
            elif len(f) == 4 and tuple(f[2:]) in _AXES:
                a = _AXES.index(tuple(f[2:]))
                lo[a], hi[a] = _numbers(f[:2], path, lineno, "box bounds", "ff")
            continue
        if section == "Atoms":
            if len(f) not in (7, 10):
                raise PackingError(
                    f"{path}: line {lineno}: an Atoms line of atom style sphere/granular has 7 "
                    f"columns (id type diameter density x y z) or 10 (with image flags nx ny "
                    f"nz), this one has {len(f)}")
            atoms.append((lineno, _numbers(f, path, lineno, "Atoms columns",
                                           "iifffff" + "iii"[:len(f) - 7])))
        elif section == "Velocities":
            if len(f) != 7:
                raise PackingError(f"{path}: line {lineno}: a Velocities line of atom style "
                                   f"sphere/granular has 7 columns (id vx vy vz wx wy wz), this "
                                   f"one has {len(f)}")
            vels.append((lineno, _numbers(f, path, lineno, "Velocities columns", "iffffff")))
    if natoms is None:
        raise PackingError(f"{path}: no 'N atoms' line in the header")
    if "Atoms" not in seen:
        raise PackingError(f"{path}: no Atoms section")
    if len(atoms) != natoms:
        raise PackingError(f"{path}: the header says {natoms} atoms, the Atoms section has "
                           f"{len(atoms)} lines")
    missing = [ax for ax, v in zip("xyz", lo) if v is None]
    if missing:
        raise PackingError(f"{path}: the header lacks the box bounds of axis "
                           + ", ".join(missing) + " (e.g. '0.0 1.0 xlo xhi')")
    lo_a, hi_a = np.array(lo, float), np.array(hi, float)
    n = len(atoms)
    p = {"id": np.array([a[1][0] for a in atoms], np.int64).reshape(n),
         "type": np.array([a[1][1] for a in atoms], np.int64).reshape(n),
         "radius": 0.5 * np.array([a[1][2] for a in atoms], float).reshape(n),
         "density": np.array([a[1][3] for a in atoms], float).reshape(n),
         "position": np.array([a[1][4:7] for a in atoms], float).reshape(n, 3),
         "velocity": np.zeros((n, 3)), "omega": np.zeros((n, 3)),
         "line": np.array([a[0] for a in atoms], np.int64).reshape(n)}
    image = np.array([a[1][7:10] if len(a[1]) == 10 else [0, 0, 0] for a in atoms],
                     float).reshape(n, 3)
    p["position"] += image * (hi_a - lo_a)
    for k in range(n):
        if not p["radius"][k] > 0.0:
            raise PackingError(f"{path}: line {int(p['line'][k])}: diameter "
                               f"{2 * float(p['radius'][k])!r}: must be > 0 (pdem has no point "
                               "particles)")
        if ntypes is not None and not 1 <= p["type"][k] <= ntypes:
            raise PackingError(f"{path}: line {int(p['line'][k])}: atom type "
                               f"{int(p['type'][k])}: must be in [1, {ntypes}] (the header "
                               f"says {ntypes} atom types)")
    p = _sorted_by_id(p, path)
    if vels:
        if len(vels) != n:
            raise PackingError(f"{path}: the Velocities section has {len(vels)} lines, one per "
                               f"atom ({n}) is needed")
        row = {int(i): k for k, i in enumerate(p["id"])}
        for lineno, v in vels:
            k = row.get(v[0])
            if k is None:
                raise PackingError(f"{path}: line {lineno}: Velocities of atom {v[0]}, which "
                                   "the Atoms section does not have")
            p["velocity"][k] = v[1:4]
            p["omega"][k] = v[4:7]
    p.update(lo=lo_a, hi=hi_a, atom_types=ntypes if ntypes is not None else
             int(p["type"].max(initial=0)))
    return p


def write_lammps_data(path, packing: dict, lo, hi, atom_types: int | None = None,
                      title: str = "written by pdem") -> None:
    """Write a LAMMPS/LIGGGHTS data file (``read_data`` with ``atom_style sphere`` or
    ``granular``): header, ``Atoms # sphere`` (``id type diameter density x y z``) and, when
    the packing has ``velocity``, ``Velocities`` (``id vx vy vz wx wy wz``). ``packing`` needs
    ``type`` (LAMMPS types, >= 1), ``radius``, ``density`` and ``position``; ``id`` defaults
    to 1..N. The box is ``lo``..``hi``; ``atom_types`` defaults to the largest type."""
    pos = np.asarray(packing["position"], float).reshape(-1, 3)
    n = len(pos)
    ids = np.asarray(packing.get("id", np.arange(1, n + 1)), np.int64)
    types = np.asarray(packing["type"], np.int64)
    rad = np.asarray(packing["radius"], float)
    rho = np.asarray(packing["density"], float)
    ntypes = int(atom_types) if atom_types is not None else int(types.max(initial=1))
    r = repr
    out = [title.replace("\n", " "), "", f"{n} atoms", f"{ntypes} atom types", ""]
    out += [f"{r(float(lo[a]))} {r(float(hi[a]))} {x0} {x1}" for a, (x0, x1) in enumerate(_AXES)]
    out += ["", "Atoms # sphere", ""]
    for k in range(n):
        x, y, z = pos[k].tolist()
        out.append(f"{ids[k]} {types[k]} {r(2.0 * float(rad[k]))} {r(float(rho[k]))} "
                   f"{r(x)} {r(y)} {r(z)}")
    if "velocity" in packing:
        v = np.asarray(packing["velocity"], float).reshape(-1, 3)
        w = np.asarray(packing.get("omega", np.zeros((n, 3))), float).reshape(-1, 3)
        out += ["", "Velocities", ""]
        for k in range(n):
            out.append(f"{ids[k]} " + " ".join(r(c) for c in v[k].tolist() + w[k].tolist()))
    Path(path).write_text("\n".join(out) + "\n", encoding="utf-8")


# ------------------------------------------------------------------------------------- CSV
def read_csv_packing(path) -> dict:
    """Read a CSV packing with named columns (module docstring)."""
    try:
        with open(path, newline="", encoding="utf-8") as fh:
            rows = [(k, r) for k, r in enumerate(csv.reader(fh), start=1)
                    if r and any(c.strip() for c in r) and not r[0].lstrip().startswith("#")]
    except (OSError, UnicodeDecodeError, csv.Error) as err:
        raise PackingError(f"{path}: cannot read: {err}") from None
    if not rows:
        raise PackingError(f"{path}: empty; the first row names the columns (x, y, z, ...)")
    head_line, head = rows[0]
    names = [c.strip() for c in head]
    for c in names:
        if c not in CSV_COLUMNS:
            raise PackingError(f"{path}: line {head_line}: unknown column {c!r}; columns: "
                               + ", ".join(CSV_COLUMNS) + " (x, y, z required)")
    if len(set(names)) != len(names):
        raise PackingError(f"{path}: line {head_line}: a column is named twice: "
                           + ", ".join(names))
    for group in (("x", "y", "z"), ("vx", "vy", "vz"), ("wx", "wy", "wz")):
        present = [c for c in group if c in names]
        if present and len(present) != 3 or (group[0] == "x" and not present):
            raise PackingError(f"{path}: line {head_line}: columns {', '.join(group)} go "
                               "together" + (" and are required" if group[0] == "x" else "")
                               + "; the header has " + ", ".join(names))
    col = {c: i for i, c in enumerate(names)}
    data = np.zeros((len(rows) - 1, len(names)))
    for k, (lineno, r) in enumerate(rows[1:]):
        if len(r) != len(names):
            raise PackingError(f"{path}: line {lineno}: {len(r)} values, the header names "
                               f"{len(names)} columns")
        try:
            data[k] = [float(v) for v in r]
        except ValueError:
            raise PackingError(f"{path}: line {lineno}: values must be numbers: "
                               + ",".join(r)) from None
    n = len(data)
    line = np.array([lineno for lineno, _ in rows[1:]], np.int64).reshape(n)

    def ints(c):
        v = data[:, col[c]]
        bad = np.flatnonzero(v != np.round(v))
        if bad.size:
            raise PackingError(f"{path}: line {int(line[bad[0]])}: {c} = {float(v[bad[0]])!r}: must be "
                               "an integer")
        return v.astype(np.int64)

    def triple(names3):
        return (data[:, [col[c] for c in names3]] if names3[0] in col else np.zeros((n, 3)))

    p = {"id": ints("id") if "id" in col else np.arange(n, dtype=np.int64),
         "position": triple(("x", "y", "z")), "velocity": triple(("vx", "vy", "vz")),
         "omega": triple(("wx", "wy", "wz")), "line": line}
    if "type" in col:
        p["type"] = ints("type")
    if "radius" in col:
        p["radius"] = data[:, col["radius"]].copy()
    return _sorted_by_id(p, path) if "id" in col else p


def write_csv_packing(path, packing: dict) -> None:
    """Write a CSV packing: the columns of :data:`CSV_COLUMNS` the packing has (``id`` and
    ``type`` when given, ``x, y, z``, ``radius``, ``vx, vy, vz``, ``wx, wy, wz``)."""
    pos = np.asarray(packing["position"], float).reshape(-1, 3)
    cols, blocks = [], []
    for key, names in (("id", ("id",)), ("type", ("type",)), ("position", ("x", "y", "z")),
                       ("radius", ("radius",)), ("velocity", ("vx", "vy", "vz")),
                       ("omega", ("wx", "wy", "wz"))):
        if key in packing:
            cols += names
            blocks.append(np.asarray(packing[key]).reshape(len(pos), len(names)))
    out = [",".join(cols)]
    for k in range(len(pos)):
        vals = []
        for b in blocks:
            vals += [str(int(v)) if b.dtype.kind in "iu" else repr(float(v)) for v in b[k]]
        out.append(",".join(vals))
    Path(path).write_text("\n".join(out) + "\n", encoding="utf-8")


# ------------------------------------------------------------------------------- pdem frame
def read_pdem_frame(path, step: int | None = None, time: float | None = None) -> dict:
    """The frame of a run's ``particles.h5`` (``path``: the run folder or the file): the one of
    ``step``, else the one nearest ``time``, else the last. Returns the packing (``id``,
    ``type``, ``radius``, ``mass``, ``position``, ``velocity``, ``omega``) plus ``step`` and
    ``time`` of the frame."""
    path = Path(path)
    h5_path = path / "particles.h5" if path.is_dir() else path
    if not h5_path.is_file():
        raise PackingError(f"{path}: no particles.h5 (a pdem run folder written with the "
                           "\"xdmf\" output format, or its particles.h5)")
    try:
        with open_h5(h5_path, "r") as h5:
            frames = list_frames(h5)
            if not frames:
                raise PackingError(f"{h5_path}: holds no frames")
            span = (f"frames at steps {frames[0]['step']} to {frames[-1]['step']}, t = "
                    f"{frames[0]['time']:.6g} to {frames[-1]['time']:.6g} s")
            if step is not None:
                pick = [f for f in frames if f["step"] == step]
                if not pick:
                    raise PackingError(f"{h5_path}: no frame at step {step} ({len(frames)} "
                                       f"{span}; steps: "
                                       + ", ".join(str(f["step"]) for f in frames[:20])
                                       + (" ..." if len(frames) > 20 else "") + ")")
                frame = pick[0]
            elif time is not None:
                if not math.isfinite(time):
                    raise PackingError(f"{h5_path}: time {time!r}: must be finite")
                frame = min(frames, key=lambda f: (abs(f["time"] - time), f["step"]))
            else:
                frame = frames[-1]
            g = h5[frame["group"]]
            need = ("position", "radius", "id", "type", "mass", "v", "omega")
            missing = [k for k in need if k not in g]
            if missing:
                raise PackingError(f"{h5_path}: frame {frame['group']} lacks "
                                   + ", ".join(missing))
            p = {"position": np.asarray(g["position"][()], float).reshape(-1, 3),
                 "radius": np.asarray(g["radius"][()], float),
                 "id": np.asarray(g["id"][()], np.int64),
                 "type": np.asarray(g["type"][()], np.int64),
                 "mass": np.asarray(g["mass"][()], float),
                 "velocity": np.asarray(g["v"][()], float).reshape(-1, 3),
                 "omega": np.asarray(g["omega"][()], float).reshape(-1, 3)}
    except PackingError:
        raise
    except Exception as err:  # noqa: BLE001 - h5py raises OSError, KeyError, ValueError ...
        raise PackingError(f"{h5_path}: cannot read: {err}") from None
    p["line"] = np.zeros(len(p["id"]), np.int64)
    p = _sorted_by_id(p, h5_path)
    p.update(step=int(frame["step"]), time=float(frame["time"]))
    return p
