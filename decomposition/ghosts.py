"""Ghost rows of a brick grid, exchanged axis by axis in up to three stages.

Stage ``s`` handles one cut axis ``a``: every rank sends to its lower neighbour along ``a`` the
rows whose ``a`` coordinate lies within the ghost width of its lower face, and to its upper
neighbour those within it of its upper face, choosing among its owned rows **and the ghost
rows received in the earlier stages**. So a row crosses a face in one stage, an edge in two
and a corner in three, and reaches each rank whose ghost box (its brick grown by the ghost
width on every side, axis by axis) holds it, exactly once: the stages follow the axes in
order, so there is one path from the owner to each such rank. A slab decomposition has one
stage.

Along a periodic axis every rank has both neighbours, the grid wrapping round (with two bricks
both are the same rank, with one the rank itself): a row near the lower face of the first
brick goes to the last one, and so on. Coordinates travel unchanged; what crossed the
periodic boundary is recorded per ghost row as an image count (``build_stages``), from which
the receiver forms the row's image, coordinates plus image times the period. Messages are
keyed by side and direction (tags), not by peer, so the same peer, or the rank itself, may be
on both sides.

Ghost rows are laid out stage after stage; in each stage the rows from the lower neighbour
come first, then those from the upper one, each in the sender's order (its owned rows in owned
order, then the ghost rows it forwards in ghost order). :class:`GhostPlan` remembers who sends
which rows, so that a refresh re-sends the current values along the same paths, stage by stage
(a forwarded row is taken from the ghost values the earlier stage has just refreshed), through
preallocated buffers and MPI persistent requests.
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass

import numpy as np

from .pack import HEADER_BYTES, RowSchema

__all__ = ["GhostPlan", "Side", "Stage", "build_stages", "SIDE_COLUMNS"]

_TAG_GHOST_BUILD = 40    # + 2 stage + direction (Side.send_offset)
_TAG_GHOST_REFRESH = 50  # + 2 stage + direction

#: Columns of ``GhostPlan.tables``'s side table, one row per (stage, side), stages in order
#: and the lower side first: the peer, the tag offsets (Side.send_offset, recv_offset_tag),
#: where the side's ``own`` and ``fwd`` rows start in the row table and how many, and the
#: offset and count of the ghost rows received from it.
SIDE_COLUMNS = ("peer", "send_tag", "recv_tag", "own_start", "own_count", "fwd_start",
                "fwd_count", "recv_offset", "recv_count")


@dataclass
class Side:
    """One side of a stage: the neighbour there, the rows sent to it (``own``: indices of
    owned rows, ``fwd``: indices of ghost rows of earlier stages), the count and the offset in
    the ghost arrays of the rows received from it, and whether it lies across the periodic
    boundary (``wrap``)."""

    side: int
    peer: int
    own: np.ndarray
    fwd: np.ndarray
    recv_count: int
    recv_offset: int
    wrap: bool

    def send_offset(self, number: int) -> int:
        """Tag offset of what this rank sends to this side in stage ``number``: a message
        travels down (to a lower neighbour) or up, and the receiver takes it from the opposite
        side, so two messages to one peer (two bricks along a periodic axis) or to this rank
        itself (one brick) are told apart."""
        return 2 * number + (0 if self.side < 0 else 1)

    def recv_offset_tag(self, number: int) -> int:
        """Tag offset of what this rank receives from this side in stage ``number``."""
        return 2 * number + (1 if self.side < 0 else 0)


@dataclass
class Stage:
    """One stage: its axis and its sides (lower first)."""

    axis: int
    sides: list


def _close_exchanges(exchanges: list) -> None:
    for exchange in exchanges:
        exchange.close()
    exchanges.clear()


def _pack(schema: RowSchema, owned: dict, own_rows, ghosts: dict, fwd_rows) -> np.ndarray:
    """One message (with header): ``owned[f][own_rows]`` followed by ``ghosts[f][fwd_rows]``."""
    a, b = len(own_rows), len(fwd_rows)
    buf = np.empty(schema.nbytes(a + b), dtype=np.uint8)
    buf[:HEADER_BYTES].view(np.int64)[:] = (a + b, schema.checksum)
    for s, view in zip(schema.specs, schema.views(buf, a + b)):
        np.take(owned[s.name], own_rows, axis=0, out=view[:a], mode="clip")
        if b:
            np.take(ghosts[s.name], fwd_rows, axis=0, out=view[a:], mode="clip")
    return buf


def build_stages(comm, schema: RowSchema, owned: dict, coordinate_key: str, column, spec,
                 lo, hi, ghost_width: float, image_key: str | None = None):
    """Exchange the ghosts stage by stage; return (ghost arrays by field name, [Stage]).

    ``schema``: the fields to send, ``coordinate_key`` among them. ``column(coords, axis)``:
    one axis of a coordinate array. ``spec``: (axis, lower neighbour or None, upper neighbour
    or None, lower side wraps, upper side wraps) per stage. ``lo``, ``hi``: the corners of
    this rank's brick, (3,) each. A row is sent to the lower neighbour when ``x - lo[axis] <=
    ghost_width``, to the upper one when ``hi[axis] - x <= ghost_width``.

    Coordinates travel unchanged. ``image_key``: a field of ``schema`` (int8, shape (3,),
    zero for the owned rows) counting periods: a row received across the periodic boundary
    of an axis gets -1 (from below: its image lies one period lower) or +1 there, and keeps
    what earlier stages gave it, so the image of a ghost is ``coordinates + image * period``.
    Deciding what to send along ``axis`` reads only that coordinate, whose image is still 0
    (an axis has one stage), so the raw coordinates serve.
    """
    gw = float(ghost_width)
    ghosts = {s.name: np.empty((0, *s.trailing), dtype=s.dtype) for s in schema.specs}
    stages = []
    for number, (axis, lower, upper, wrap_lower, wrap_upper) in enumerate(spec):
        xo = column(owned[coordinate_key], axis)
        xg = column(ghosts[coordinate_key], axis)
        sides = []
        for p, side, wrap in ((lower, -1, wrap_lower), (upper, 1, wrap_upper)):
            if p is None:
                continue
            if side < 0:
                mo, mg = (xo - lo[axis]) <= gw, (xg - lo[axis]) <= gw
            else:
                mo, mg = (hi[axis] - xo) <= gw, (hi[axis] - xg) <= gw
            sides.append(Side(side, int(p), np.flatnonzero(mo).astype(np.int64),
                              np.flatnonzero(mg).astype(np.int64), 0, 0, bool(wrap)))
        sends = [(sd.peer, sd.send_offset(number), _pack(schema, owned, sd.own, ghosts, sd.fwd))
                 for sd in sides]
        recv = (comm.exchange_routes(sends, [(sd.peer, sd.recv_offset_tag(number))
                                             for sd in sides], tag=_TAG_GHOST_BUILD)
                if sides else [])
        parts = []
        off = len(ghosts[coordinate_key])
        for sd, raw in zip(sides, recv):
            m, views = schema.unpack(raw)
            sd.recv_count, sd.recv_offset = m, off
            off += m
            parts.append(views)
        if parts:
            ghosts = {s.name: np.concatenate([ghosts[s.name]] + [v[k] for v in parts], axis=0)
                      for k, s in enumerate(schema.specs)}
        if image_key is not None:
            for sd in sides:
                if sd.wrap and sd.recv_count:
                    rows = slice(sd.recv_offset, sd.recv_offset + sd.recv_count)
                    ghosts[image_key][rows, axis] += np.int8(sd.side)
        stages.append(Stage(axis, sides))
    return ghosts, stages


class GhostPlan:
    """The remembered stages of the last ghost build, with preallocated refresh buffers."""

    def __init__(self, schema: RowSchema, stages: list, n_owned: int, n_ghost: int):
        self.schema = schema
        self.stages = stages
        self.n_owned = n_owned
        self.n_ghost = n_ghost
        # byte buffers sized for all build fields, per (stage, side); subsets use prefixes
        self.send_bufs, self.recv_bufs = {}, {}
        for k, st in enumerate(stages):
            for sd in st.sides:
                m = len(sd.own) + len(sd.fwd)
                self.send_bufs[k, sd.side] = np.empty(schema.nbytes(m, header=False), np.uint8)
                self.recv_bufs[k, sd.side] = np.empty(schema.nbytes(sd.recv_count, header=False),
                                                      np.uint8)
        self._cache = {}
        self._bound = {}
        # prepared exchanges hold MPI persistent requests, which must be freed while MPI is up:
        # when the plan is replaced (close()), when it is garbage-collected with its
        # decomposition, or at interpreter exit, whichever comes first (weakref.finalize runs
        # at exit before mpi4py finalizes MPI, which happens after the atexit handlers)
        self._exchanges = []
        weakref.finalize(self, _close_exchanges, self._exchanges)

    def bind(self, comm, fields: tuple, arrays: dict, out: dict) -> list:
        """Per stage (packs, exchange, unpacks) for refreshing ``fields`` from ``arrays`` into
        ``out``, validated once and cached while the caller passes the same array objects
        (the cache holds them, so an identity match cannot be a recycled id): a refresh then
        costs a take per field and peer, one prepared exchange per stage and a copy per
        field and peer."""
        hit = self._bound.get(fields)
        if hit is not None:
            for f, a, o in hit[1]:
                if arrays[f] is not a or out[f] is not o:
                    break
            else:
                return hit[0]
            for _, exchange, _ in hit[0]:
                if exchange is not None:
                    exchange.close()
                    self._exchanges.remove(exchange)
        sub, sends, recvs, sviews, rviews = self.for_fields(fields)
        sub.check(arrays, self.n_owned)
        for s in sub.specs:
            o = out[s.name]
            if o.shape != (self.n_ghost, *s.trailing) or o.dtype != s.dtype:
                raise ValueError(
                    f"out[{s.name!r}] must have shape {(self.n_ghost, *s.trailing)} and dtype "
                    f"{s.dtype}, got {o.shape} {o.dtype}")
        bound = []
        for k, st in enumerate(self.stages):
            packs, unpacks = [], []
            for sd in st.sides:
                a, b = len(sd.own), len(sd.fwd)
                for s, view in zip(sub.specs, sviews[k, sd.side]):
                    if a:
                        packs.append((arrays[s.name], sd.own, view[:a]))
                    if b:
                        packs.append((out[s.name], sd.fwd, view[a:]))
                off, m = sd.recv_offset, sd.recv_count
                if m:
                    unpacks += [(view, out[s.name][off: off + m])
                                for s, view in zip(sub.specs, rviews[k, sd.side])]
            exchange = None
            if st.sides:
                exchange = comm.persistent_routes(
                    [(sd.peer, sd.send_offset(k), sends[k, sd.side]) for sd in st.sides],
                    [(sd.peer, sd.recv_offset_tag(k), recvs[k, sd.side]) for sd in st.sides],
                    tag=_TAG_GHOST_REFRESH)
                self._exchanges.append(exchange)
            bound.append((packs, exchange, unpacks))
        self._bound[fields] = (bound, [(f, arrays[f], out[f]) for f in fields])
        return bound

    def tables(self):
        """The plan as flat arrays for a compiled refresh (decomposition.compiled): (sides
        int64 (n_sides, len(SIDE_COLUMNS)), the columns of ``SIDE_COLUMNS``; stage_sides int64
        (n_stages + 1,), stage k's sides are rows stage_sides[k]:stage_sides[k + 1]; rows
        int64, the ``own`` and ``fwd`` row indices of every side back to back)."""
        sides, rows, stage_sides = [], [], [0]
        start = 0
        for k, st in enumerate(self.stages):
            for sd in st.sides:
                a, b = len(sd.own), len(sd.fwd)
                sides.append((sd.peer, sd.send_offset(k), sd.recv_offset_tag(k), start, a,
                              start + a, b, sd.recv_offset, sd.recv_count))
                rows += [sd.own, sd.fwd]
                start += a + b
            stage_sides.append(len(sides))
        table = np.array(sides, np.int64).reshape(len(sides), len(SIDE_COLUMNS))
        flat = np.concatenate(rows).astype(np.int64) if rows else np.zeros(0, np.int64)
        return table, np.array(stage_sides, np.int64), flat

    def close(self) -> None:
        """Free the prepared exchanges (the plan is being replaced)."""
        _close_exchanges(self._exchanges)
        self._bound.clear()

    def for_fields(self, fields: tuple):
        """Cached (subschema, send buffers, recv buffers, send views, recv views) for
        ``fields``, each keyed by (stage, side)."""
        hit = self._cache.get(fields)
        if hit is not None:
            return hit
        sub = self.schema.subset(fields)
        sends, recvs, sviews, rviews = {}, {}, {}, {}
        for k, st in enumerate(self.stages):
            for sd in st.sides:
                key = k, sd.side
                ms, mr = len(sd.own) + len(sd.fwd), sd.recv_count
                sends[key] = self.send_bufs[key][: sub.nbytes(ms, header=False)]
                recvs[key] = self.recv_bufs[key][: sub.nbytes(mr, header=False)]
                sviews[key] = sub.views(sends[key], ms, header=False)
                rviews[key] = sub.views(recvs[key], mr, header=False)
        hit = (sub, sends, recvs, sviews, rviews)
        self._cache[fields] = hit
        return hit
