"""Ghost rows of a brick grid, exchanged axis by axis in up to three stages.

Stage ``s`` handles one cut axis ``a``: every rank sends to its lower neighbour along ``a`` the
rows whose ``a`` coordinate lies within the ghost width of its lower face, and to its upper
neighbour those within it of its upper face, choosing among its owned rows **and the ghost
rows received in the earlier stages**. So a row crosses a face in one stage, an edge in two
and a corner in three, and reaches each rank whose ghost box (its brick grown by the ghost
width on every side, axis by axis) holds it, exactly once: the stages follow the axes in
order, so there is one path from the owner to each such rank. A slab decomposition has one
stage.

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

__all__ = ["GhostPlan", "Stage", "build_stages"]

_TAG_GHOST_BUILD = 22
_TAG_GHOST_REFRESH = 30  # + stage number


@dataclass
class Stage:
    """One stage: its axis and, per peer (lower neighbour first), the rows sent to it
    (``own``: indices of owned rows, ``fwd``: indices of ghost rows of earlier stages) and the
    count and the offset in the ghost arrays of the rows received from it."""

    axis: int
    peers: list
    own: dict
    fwd: dict
    recv_count: dict
    recv_offset: dict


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
                 lo, hi, ghost_width: float):
    """Exchange the ghosts stage by stage; return (ghost arrays by field name, [Stage]).

    ``schema``: the fields to send, ``coordinate_key`` among them. ``column(coords, axis)``:
    one axis of a coordinate array. ``spec``: (axis, lower neighbour or None, upper neighbour
    or None) per stage. ``lo``, ``hi``: the corners of this rank's brick, (3,) each. A row is
    sent to the lower neighbour when ``x - lo[axis] <= ghost_width``, to the upper one when
    ``hi[axis] - x <= ghost_width``.
    """
    gw = float(ghost_width)
    ghosts = {s.name: np.empty((0, *s.trailing), dtype=s.dtype) for s in schema.specs}
    stages = []
    for number, (axis, lower, upper) in enumerate(spec):
        xo = column(owned[coordinate_key], axis)
        xg = column(ghosts[coordinate_key], axis)
        peers = [p for p in (lower, upper) if p is not None]
        own, fwd, sends = {}, {}, {}
        for p, side in ((lower, -1), (upper, 1)):
            if p is None:
                continue
            if side < 0:
                mo, mg = (xo - lo[axis]) <= gw, (xg - lo[axis]) <= gw
            else:
                mo, mg = (hi[axis] - xo) <= gw, (hi[axis] - xg) <= gw
            own[p] = np.flatnonzero(mo).astype(np.int64)
            fwd[p] = np.flatnonzero(mg).astype(np.int64)
            sends[p] = _pack(schema, owned, own[p], ghosts, fwd[p])
        recv = comm.exchange(sends, np.uint8, (), tag=_TAG_GHOST_BUILD + number) if peers else {}
        counts, offsets, parts = {}, {}, []
        off = len(ghosts[coordinate_key])
        for p in peers:
            m, views = schema.unpack(recv[p])
            counts[p], offsets[p] = m, off
            off += m
            parts.append(views)
        if parts:
            ghosts = {s.name: np.concatenate([ghosts[s.name]] + [v[k] for v in parts], axis=0)
                      for k, s in enumerate(schema.specs)}
        stages.append(Stage(axis, peers, own, fwd, counts, offsets))
    return ghosts, stages


class GhostPlan:
    """The remembered stages of the last ghost build, with preallocated refresh buffers."""

    def __init__(self, schema: RowSchema, stages: list, n_owned: int, n_ghost: int):
        self.schema = schema
        self.stages = stages
        self.n_owned = n_owned
        self.n_ghost = n_ghost
        # byte buffers sized for all build fields, per (stage, peer); subsets use prefixes
        self.send_bufs, self.recv_bufs = {}, {}
        for k, st in enumerate(stages):
            for p in st.peers:
                m = len(st.own[p]) + len(st.fwd[p])
                self.send_bufs[k, p] = np.empty(schema.nbytes(m, header=False), np.uint8)
                self.recv_bufs[k, p] = np.empty(schema.nbytes(st.recv_count[p], header=False),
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
            for p in st.peers:
                a, b = len(st.own[p]), len(st.fwd[p])
                for s, view in zip(sub.specs, sviews[k, p]):
                    if a:
                        packs.append((arrays[s.name], st.own[p], view[:a]))
                    if b:
                        packs.append((out[s.name], st.fwd[p], view[a:]))
                off, m = st.recv_offset[p], st.recv_count[p]
                if m:
                    unpacks += [(view, out[s.name][off: off + m])
                                for s, view in zip(sub.specs, rviews[k, p])]
            exchange = None
            if st.peers:
                exchange = comm.persistent_exchange({p: sends[k, p] for p in st.peers},
                                                    {p: recvs[k, p] for p in st.peers},
                                                    tag=_TAG_GHOST_REFRESH + k)
                self._exchanges.append(exchange)
            bound.append((packs, exchange, unpacks))
        self._bound[fields] = (bound, [(f, arrays[f], out[f]) for f in fields])
        return bound

    def close(self) -> None:
        """Free the prepared exchanges (the plan is being replaced)."""
        _close_exchanges(self._exchanges)
        self._bound.clear()

    def for_fields(self, fields: tuple):
        """Cached (subschema, send buffers, recv buffers, send views, recv views) for
        ``fields``, each keyed by (stage, peer)."""
        hit = self._cache.get(fields)
        if hit is not None:
            return hit
        sub = self.schema.subset(fields)
        sends, recvs, sviews, rviews = {}, {}, {}, {}
        for k, st in enumerate(self.stages):
            for p in st.peers:
                ms, mr = len(st.own[p]) + len(st.fwd[p]), st.recv_count[p]
                sends[k, p] = self.send_bufs[k, p][: sub.nbytes(ms, header=False)]
                recvs[k, p] = self.recv_bufs[k, p][: sub.nbytes(mr, header=False)]
                sviews[k, p] = sub.views(sends[k, p], ms, header=False)
                rviews[k, p] = sub.views(recvs[k, p], mr, header=False)
        hit = (sub, sends, recvs, sviews, rviews)
        self._cache[fields] = hit
        return hit
