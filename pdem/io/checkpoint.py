"""Checkpoint files: everything a run needs to continue bit for bit, in one HDF5 file.

Layout of ``checkpoint.h5`` (layout version :data:`LAYOUT_VERSION`)::

    /                       attrs: format = "pdem-checkpoint", layout_version (int),
                                   pdem_version (str), ranks (int, ranks that wrote it),
                                   step (int64), time [s], dt [s], n_total_initial, removed,
                                   removed_energy [J], rebuilds, skin [m],
                                   ghost_width [m], last_overlap_ratio,
                                   last_contacts, last_wall_contacts, digest (sha256 hex)
    /particles/<name>       id (n,) int64 sorted, position (n,3) [m], v (n,3) [m/s],
                            omega (n,3) [rad/s], radius [m], mass [kg], type (int32),
                            f (n,3) [N], torque (n,3) [N m]  -- of the last completed step;
                            position_at_build (n,3) [m]: where each particle was at the last
                            neighbour-list build (with skin, this decides when the next
                            build, and so the removal of escaped particles, happens);
                            fixed (n,) bool, only when the scene has fixed particles
    /contacts/<name>        pair_ids (k,2) int64 (id_lo, id_hi) sorted, pair_springs (k,H),
                            wall_springs (n, n_walls, H) by particle (row order of /particles):
                            the H floats of contact history of the contact model (tangential
                            spring [m], walton_braun's largest overlap [m], epsd rolling spring
                            [N m], those the model has, in that order)
                            (the group is empty for contact models without history)
    /bookkeeping/<name>     removed_ids (int64, sorted), removed_energies (float64 [J], the
                            kinetic + gravitational energy each of them carried out, same
                            order), energy_reference (float64, 0 or 2 values),
                            decomposition_grid (int64 (3,): bricks along x, y, z),
                            decomposition_cuts (float64 [m]: the px + 1 cuts along x, then the
                            py + 1 along y, then the pz + 1 along z; a restart on the same grid
                            takes them up); a checkpoint written before bricks has slab_cuts
                            instead (float64 [m], ranks + 1 cuts along the slab axis), which is
                            still read; wall_loads (float64 (n_named, 6), only for a scene
                            with named walls): the force [N] and torque [N m] on each named
                            wall at this step (pdem.engine.loads), which a continuation's first
                            diagnostics row cannot recompute
    /random                 empty group: the only random numbers drawn during a run are those
                            of particle insertion, whose generator states are in /insertion
    /insertion              state: JSON of ``pdem.engine.insertion.Inserter.state()`` (progress and
                            random-generator state of every inlet); empty group without inlets
    /scene                  toml: the scene file text as given; resolved: the parsed scene as
                            JSON; attrs name, source, text_sha256, physics_sha256

``digest`` is a SHA-256 over every dataset (path, dtype, shape, bytes) and the scalar
attributes, checked on reading, so damage that HDF5 itself does not notice (flipped bytes in
raw data) is found. The file is written to a temporary name next to the target, flushed,
fsync'ed and renamed over it (:func:`os.replace`): a reader sees the old checkpoint or the new
one, never a half-written file.

Nothing here imports MPI: :func:`write_checkpoint` takes the global state gathered on rank 0
and :func:`read_checkpoint` returns it as plain numpy arrays (what
``pdem.engine.simulation.Simulation(restart=...)`` takes).
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pdem.io._common import atomic_replace

__all__ = ["LAYOUT_VERSION", "FORMAT_NAME", "CheckpointError", "Checkpoint", "write_checkpoint",
           "read_checkpoint", "resolved_scene", "physics_digest", "scene_differences",
           "PARTICLE_FIELDS", "CONTACT_FIELDS"]

LAYOUT_VERSION = 2
FORMAT_NAME = "pdem-checkpoint"

PARTICLE_FIELDS = ("id", "position", "v", "omega", "radius", "mass", "type", "f", "torque",
                   "position_at_build")
CONTACT_FIELDS = ("pair_ids", "pair_springs", "wall_springs")
OPTIONAL_PARTICLE_FIELDS = ("fixed",)   # bool (n,): present when the scene has fixed particles
BOOKKEEPING_FIELDS = ("removed_ids", "removed_energies", "energy_reference", "decomposition_grid",
                      "decomposition_cuts")
# written when the state has them, read when the file has them
OPTIONAL_BOOKKEEPING = ("wall_loads",)
_INTEGER_BOOKKEEPING = ("removed_ids", "decomposition_grid")
# scalar bookkeeping: name -> type
SCALARS = {"step": int, "time": float, "dt": float, "n_total_initial": int, "removed": int,
           "removed_energy": float, "rebuilds": int, "skin": float, "ghost_width": float,
           "last_overlap_ratio": float,
           "last_contacts": int, "last_wall_contacts": int}
# parts of a resolved scene that may change between a run and its continuation: they do not
# enter the physics (where output goes, how long to run, what the scene is called, which
# --set items produced the values, which are themselves compared, and how space is split over
# the ranks, which leaves every result bit for bit the same)
NON_PHYSICS_KEYS = ("name", "source", "description", "output", "simulation.duration",
                    "overrides", "decomposition")


class CheckpointError(ValueError):
    """A checkpoint that cannot be used (missing, truncated, corrupt, other layout or scene)."""


@dataclass
class Checkpoint:
    """A checkpoint read back: ``state`` is the ``Simulation(restart=...)`` dict."""
    path: Path
    state: dict
    pdem_version: str
    layout_version: int
    ranks: int
    scene_name: str
    scene_source: str
    scene_toml: str
    scene_resolved: dict
    physics_sha256: str
    text_sha256: str
    extra: dict = field(default_factory=dict)


# ------------------------------------------------------------------------------ scene identity
# Scene keys added after checkpoint layout 2 was introduced, with the value a scene written
# before them has: a checkpoint's resolved scene that lacks one gets it on reading, so that its
# physics compares equal to the same scene read by this pdem (and its walls match in a stage).
LATER_KEYS = {
    "domain": {"periodic": [False, False, False]},
    "walls": {"end1": [0.0, 0.0, 0.0], "end2": [0.0, 0.0, 0.0], "radius": 0.0, "side": "inner",
              "motion": None, "rotation": None, "remove_at": None, "file": "", "scale": 1.0,
              "rotate": [0.0, 0.0, 0.0], "translate": [0.0, 0.0, 0.0]},
    "particles": {"radius_distribution": None, "fixed": False},
    "inlets": {"radius_distribution": None},
}


def with_later_keys(resolved: dict) -> dict:
    """``resolved`` (a checkpoint's resolved scene) with every key of :data:`LATER_KEYS` it
    lacks set to its value before the key existed."""
    for section, keys in LATER_KEYS.items():
        part = resolved.get(section)
        for table in (part if isinstance(part, list) else [part] if isinstance(part, dict) else []):
            for key, value in keys.items():
                table.setdefault(key, json.loads(json.dumps(value)))
    return resolved


def resolved_scene(scene) -> dict:
    """The parsed scene (a dataclass) as a JSON-compatible dict (tuples become lists)."""
    return json.loads(json.dumps(dataclasses.asdict(scene)))


def _physics_part(resolved: dict) -> dict:
    d = json.loads(json.dumps(resolved))
    for key in NON_PHYSICS_KEYS:
        parts = key.split(".")
        t = d
        for p in parts[:-1]:
            t = t.get(p, {})
        t.pop(parts[-1], None)
    return d


def physics_digest(resolved: dict) -> str:
    """SHA-256 of the resolved scene without :data:`NON_PHYSICS_KEYS` (canonical JSON)."""
    text = json.dumps(_physics_part(resolved), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


def _flatten(d, prefix=""):
    if isinstance(d, dict):
        for k, v in d.items():
            yield from _flatten(v, f"{prefix}.{k}" if prefix else str(k))
    elif isinstance(d, list) and d and any(isinstance(x, (dict, list)) for x in d):
        for i, v in enumerate(d):
            yield from _flatten(v, f"{prefix}[{i}]")
    else:
        yield prefix, d


def scene_differences(a: dict, b: dict, limit: int = 3) -> list[str]:
    """Up to ``limit`` ``"key (A vs B)"`` strings where the physics of resolved scenes differ."""
    fa, fb = dict(_flatten(_physics_part(a))), dict(_flatten(_physics_part(b)))
    out = []
    for k in sorted(set(fa) | set(fb)):
        if fa.get(k, "<none>") != fb.get(k, "<none>"):
            out.append(f"{k} ({json.dumps(fa.get(k, '<none>'))} vs {json.dumps(fb.get(k, '<none>'))})")
    more = len(out) - limit
    return out[:limit] + ([f"{more} more"] if more > 0 else [])


# ------------------------------------------------------------------------------------ digest
def _digest(datasets: dict[str, np.ndarray], scalars: dict) -> str:
    h = hashlib.sha256()
    for name in sorted(datasets):
        a = np.ascontiguousarray(datasets[name])
        h.update(f"{name}|{a.dtype.str}|{a.shape}|".encode())
        h.update(a.tobytes())
    h.update(json.dumps({k: (repr(v) if isinstance(v, float) else v) for k, v in
                         sorted(scalars.items())}, sort_keys=True).encode())
    return h.hexdigest()


def _h5py():
    import h5py
    return h5py


# ------------------------------------------------------------------------------------- write
def write_checkpoint(path: Path, state: dict, *, scene_toml: str, scene_resolved: dict,
                     scene_name: str, scene_source: str, pdem_version: str, ranks: int = 1) -> Path:
    """Write ``state`` (``global_state()`` merged with ``restart_metadata()``) atomically to ``path``.

    ``state`` must hold every name of :data:`PARTICLE_FIELDS` and :data:`SCALARS`, optionally
    those of :data:`CONTACT_FIELDS` and :data:`BOOKKEEPING_FIELDS`. Returns ``path``.
    """
    h5py = _h5py()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    missing = [k for k in PARTICLE_FIELDS + tuple(SCALARS) if k not in state]
    if missing:
        raise KeyError(f"checkpoint state lacks {missing}")
    datasets: dict[str, np.ndarray] = {}
    for k in PARTICLE_FIELDS:
        datasets[f"particles/{k}"] = np.ascontiguousarray(state[k])
    for k in OPTIONAL_PARTICLE_FIELDS:
        if state.get(k) is not None:
            datasets[f"particles/{k}"] = np.ascontiguousarray(state[k])
    for k in CONTACT_FIELDS:
        if k in state and state[k] is not None:
            datasets[f"contacts/{k}"] = np.ascontiguousarray(state[k])
    for k in BOOKKEEPING_FIELDS:
        v = state.get(k)
        datasets[f"bookkeeping/{k}"] = np.ascontiguousarray(
            np.asarray(v if v is not None else [],
                       np.int64 if k in _INTEGER_BOOKKEEPING else float))
    for k in OPTIONAL_BOOKKEEPING:
        if state.get(k) is not None:
            datasets[f"bookkeeping/{k}"] = np.ascontiguousarray(np.asarray(state[k], float))
    toml_bytes = scene_toml.encode("utf-8")
    resolved_text = json.dumps(scene_resolved, sort_keys=True)
    scalars = {k: typ(state[k]) for k, typ in SCALARS.items()}
    scalars.update(layout_version=LAYOUT_VERSION, pdem_version=str(pdem_version),
                   ranks=int(ranks), scene_name=str(scene_name), scene_source=str(scene_source),
                   text_sha256=hashlib.sha256(toml_bytes).hexdigest(),
                   physics_sha256=physics_digest(scene_resolved))
    insertion = state.get("insertion_state")
    if insertion is not None:
        datasets["insertion/state"] = np.frombuffer(str(insertion).encode("utf-8"), np.uint8)
    datasets["scene/toml"] = np.frombuffer(toml_bytes, np.uint8)
    datasets["scene/resolved"] = np.frombuffer(resolved_text.encode("utf-8"), np.uint8)
    digest = _digest(datasets, scalars)

    with atomic_replace(path, fsync=True) as tmp:
        with h5py.File(tmp, "w") as h5:
            h5.attrs["format"] = FORMAT_NAME
            for k in ("layout_version", "pdem_version", "ranks"):
                h5.attrs[k] = scalars[k]
            for k, typ in SCALARS.items():
                h5.attrs[k] = np.int64(scalars[k]) if typ is int else np.float64(scalars[k])
            for g in ("particles", "contacts", "bookkeeping", "random", "insertion", "scene"):
                h5.create_group(g)
            h5["random"].attrs["note"] = ("the only random numbers drawn during a run are "
                                          "those of insertion: see /insertion/state")
            if insertion is None:
                h5["insertion"].attrs["note"] = "the scene has no inlet"
            else:
                h5["insertion"].create_dataset("state", data=str(insertion),
                                               dtype=h5py.string_dtype("utf-8"))
            for name, a in datasets.items():
                if name.startswith(("scene/", "insertion/")):
                    continue
                h5.create_dataset(name, data=a)
            # the scene as text (scalar string datasets: no 64 KiB attribute limit)
            h5["scene"].create_dataset("toml", data=scene_toml, dtype=h5py.string_dtype("utf-8"))
            h5["scene"].create_dataset("resolved", data=resolved_text,
                                       dtype=h5py.string_dtype("utf-8"))
            for k in ("scene_name", "scene_source", "text_sha256", "physics_sha256"):
                h5["scene"].attrs[k.replace("scene_", "")] = scalars[k]
            h5.attrs["digest"] = digest
            h5.flush()
    try:  # make the rename itself durable
        dfd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)
    except OSError:
        pass
    return path


# -------------------------------------------------------------------------------------- read
def _summary(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
    return text if len(text) < 300 else text[:300] + "..."


def read_checkpoint(path: Path) -> Checkpoint:
    """Read and verify a checkpoint; raise :class:`CheckpointError` with a one-line reason.

    Checks: the file exists and HDF5 can open it (a truncated file fails here), it is a pdem
    checkpoint of layout :data:`LAYOUT_VERSION`, every required dataset is present with
    consistent shapes, and the stored digest matches the content.
    """
    h5py = _h5py()
    path = Path(path)
    where = str(path)
    if not path.is_file():
        raise CheckpointError(f"{where}: no such checkpoint file")
    try:
        h5 = h5py.File(path, "r")
    except Exception as exc:  # noqa: BLE001 - h5py raises OSError, sometimes others
        raise CheckpointError(f"{where}: not a readable HDF5 file (truncated or corrupt?): "
                              f"{_summary(exc)}") from None
    try:
        with h5:
            return _read_open(h5, path)
    except CheckpointError:
        raise
    except Exception as exc:  # noqa: BLE001 - damaged metadata or data inside a valid superblock
        raise CheckpointError(f"{where}: damaged checkpoint (truncated or corrupt?): "
                              f"{type(exc).__name__}: {_summary(exc)}") from None


def _attr_str(v) -> str:
    return v.decode() if isinstance(v, bytes) else str(v)


def _read_open(h5, path: Path) -> Checkpoint:
    where = str(path)
    fmt = _attr_str(h5.attrs.get("format", ""))
    if fmt != FORMAT_NAME:
        raise CheckpointError(f"{where}: not a pdem checkpoint (no format = {FORMAT_NAME!r} "
                              "attribute)")
    layout = int(h5.attrs.get("layout_version", -1))
    version = _attr_str(h5.attrs.get("pdem_version", "?"))
    if layout != LAYOUT_VERSION:
        raise CheckpointError(f"{where}: checkpoint layout version {layout} (written by pdem "
                              f"{version}); this pdem reads layout version {LAYOUT_VERSION} only")
    datasets: dict[str, np.ndarray] = {}
    for k in PARTICLE_FIELDS:
        name = f"particles/{k}"
        if name not in h5:
            raise CheckpointError(f"{where}: incomplete checkpoint: no /{name}")
        datasets[name] = h5[name][()]
    for k in OPTIONAL_PARTICLE_FIELDS:
        if f"particles/{k}" in h5:
            datasets[f"particles/{k}"] = h5[f"particles/{k}"][()]
    for k in CONTACT_FIELDS:
        if f"contacts/{k}" in h5:
            datasets[f"contacts/{k}"] = h5[f"contacts/{k}"][()]
    bookkeeping = list(BOOKKEEPING_FIELDS)
    if "bookkeeping/decomposition_grid" not in h5 and "bookkeeping/slab_cuts" in h5:
        # written before the brick decomposition: the cuts of the slab axis
        bookkeeping = [k for k in bookkeeping if not k.startswith("decomposition_")]
        bookkeeping.append("slab_cuts")
    for k in bookkeeping:
        name = f"bookkeeping/{k}"
        if name not in h5:
            raise CheckpointError(f"{where}: incomplete checkpoint: no /{name}")
        datasets[name] = h5[name][()]
    for k in OPTIONAL_BOOKKEEPING:
        if f"bookkeeping/{k}" in h5:
            datasets[f"bookkeeping/{k}"] = h5[f"bookkeeping/{k}"][()]
    for name in ("scene/toml", "scene/resolved"):
        if name not in h5:
            raise CheckpointError(f"{where}: incomplete checkpoint: no /{name}")
    toml = h5["scene/toml"].asstr()[()]
    insertion = h5["insertion/state"].asstr()[()] if "insertion/state" in h5 else None
    resolved_text = h5["scene/resolved"].asstr()[()]
    scalars = {}
    for k, typ in SCALARS.items():
        if k not in h5.attrs:
            raise CheckpointError(f"{where}: incomplete checkpoint: no attribute {k!r}")
        scalars[k] = typ(h5.attrs[k])
    sattrs = h5["scene"].attrs
    scalars.update(layout_version=layout, pdem_version=version, ranks=int(h5.attrs.get("ranks", 0)),
                   scene_name=_attr_str(sattrs.get("name", "")),
                   scene_source=_attr_str(sattrs.get("source", "")),
                   text_sha256=_attr_str(sattrs.get("text_sha256", "")),
                   physics_sha256=_attr_str(sattrs.get("physics_sha256", "")))
    check = dict(datasets)
    check["scene/toml"] = np.frombuffer(toml.encode("utf-8"), np.uint8)
    check["scene/resolved"] = np.frombuffer(resolved_text.encode("utf-8"), np.uint8)
    if insertion is not None:
        check["insertion/state"] = np.frombuffer(insertion.encode("utf-8"), np.uint8)
    stored = _attr_str(h5.attrs.get("digest", ""))
    if stored != _digest(check, scalars):
        raise CheckpointError(f"{where}: corrupt checkpoint: the content does not match its "
                              "stored SHA-256 digest")
    n = len(datasets["particles/id"])
    for k in PARTICLE_FIELDS:
        a = datasets[f"particles/{k}"]
        if a.shape[:1] != (n,):
            raise CheckpointError(f"{where}: inconsistent checkpoint: /particles/{k} has shape "
                                  f"{a.shape}, expected {n} rows")
    try:
        resolved = with_later_keys(json.loads(resolved_text))
    except ValueError as exc:
        raise CheckpointError(f"{where}: corrupt checkpoint: /scene/resolved: {exc}") from None
    state = {k.split("/", 1)[1]: v for k, v in datasets.items()}
    state.update({k: scalars[k] for k in SCALARS})
    state["insertion_state"] = insertion
    return Checkpoint(path=path, state=state, pdem_version=version, layout_version=layout,
                      ranks=scalars["ranks"], scene_name=scalars["scene_name"],
                      scene_source=scalars["scene_source"], scene_toml=toml,
                      scene_resolved=resolved, physics_sha256=scalars["physics_sha256"],
                      text_sha256=scalars["text_sha256"])
