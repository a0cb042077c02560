"""Slab domain decomposition: migration of owned rows, ghost rows, and load rebalancing.

``SlabDecomposition`` owns a ``SlabLayout`` and a communicator.  It moves rows
of named numpy arrays between ranks; one array (the coordinate array) decides
which rank owns each row, all other arrays are payload.  Which ranks are
neighbours and which rows go to each of them is delegated to a neighbourhood
object (``SlabNeighbourhood``), so that a 3-D brick decomposition can later
provide the same interface.
"""

from __future__ import annotations

import weakref

import numpy as np

from .errors import DecompositionError, MigrationError
from .pack import RowSchema
from .slab import SlabLayout, _width_ok, balanced_cuts, imbalance, max_ranks

__all__ = ["SlabDecomposition", "SlabNeighbourhood"]

_TAG_MIGRATE = 21
_TAG_GHOST_BUILD = 22
_TAG_GHOST_REFRESH = 23


class SlabNeighbourhood:
    """Which ranks are neighbours of ``rank`` in a slab layout, and which rows go to each.

    ``peers``: sorted neighbour ranks (``rank-1`` and/or ``rank+1``).
    ``ghost_rows(x)`` returns, per peer, the indices (increasing) of rows
    whose axis coordinate ``x`` lies within ``ghost_width`` of the cut shared
    with that peer: ``x - cuts[rank] <= ghost_width`` for the lower peer and
    ``cuts[rank+1] - x <= ghost_width`` for the upper peer.
    """

    def __init__(self, layout: SlabLayout, rank: int, ghost_width: float):
        self.layout = layout
        self.rank = int(rank)
        self.ghost_width = float(ghost_width)
        self.peers = [p for p in (self.rank - 1, self.rank + 1) if 0 <= p < layout.size]

    def is_peer_or_self(self, ranks: np.ndarray) -> np.ndarray:
        """Boolean mask: ``ranks[i]`` is this rank or a direct neighbour."""
        return np.abs(ranks - self.rank) <= 1

    def ghost_rows(self, x: np.ndarray) -> dict[int, np.ndarray]:
        """Row indices to send as ghosts to each peer, given axis coordinates ``x`` of owned rows."""
        lo, hi = self.layout.bounds(self.rank)
        gw = self.ghost_width
        out = {}
        for p in self.peers:
            if p < self.rank:
                mask = (x - lo) <= gw
            else:
                mask = (hi - x) <= gw
            out[p] = np.flatnonzero(mask).astype(np.int64)
        return out


def _close_exchanges(exchanges: list) -> None:
    for exchange in exchanges:
        exchange.close()
    exchanges.clear()


class _GhostPlan:
    """Remembered ghost send/receive plan plus preallocated refresh buffers."""

    def __init__(self, schema, send_rows, recv_counts, n_owned):
        self.schema = schema
        self.send_rows = send_rows  # peer -> int64 row indices (owned order)
        self.recv_counts = recv_counts  # peer -> rows received from peer
        self.peers = sorted(send_rows)
        self.n_owned = n_owned
        self.recv_offsets = {}
        off = 0
        for p in self.peers:  # lower rank first, then upper
            self.recv_offsets[p] = off
            off += recv_counts[p]
        self.n_ghost = off
        # Preallocated byte buffers sized for all build fields; subsets use prefixes.
        self.send_bufs = {p: np.empty(schema.nbytes(len(send_rows[p]), header=False), np.uint8) for p in self.peers}
        self.recv_bufs = {p: np.empty(schema.nbytes(recv_counts[p], header=False), np.uint8) for p in self.peers}
        self._cache = {}
        self._bound = {}
        # prepared exchanges hold MPI persistent requests, which must be freed while MPI is up:
        # when the plan is replaced (close()), when it is garbage-collected with its
        # decomposition, or at interpreter exit, whichever comes first (weakref.finalize runs
        # at exit before mpi4py finalizes MPI, which happens after the atexit handlers)
        self._exchanges = []
        weakref.finalize(self, _close_exchanges, self._exchanges)

    def bind(self, comm, fields: tuple[str, ...], arrays: dict, out: dict):
        """(packs, exchange, unpacks) for refreshing ``fields`` from ``arrays`` into ``out``,
        validated once and cached while the caller passes the same array objects (the cache
        holds them, so an identity match cannot be a recycled id): the per-step refresh then
        costs a take per field, one prepared exchange and a copy per field. Measured on 2 ranks
        (N = 4000): 18 us per refresh before, of which 8 us were the take, the exchange and the
        copies."""
        hit = self._bound.get(fields)
        if hit is not None:
            for f, a, o in hit[3]:
                if arrays[f] is not a or out[f] is not o:
                    break
            else:
                return hit[0], hit[1], hit[2]
            if hit[1] is not None:
                hit[1].close()
                self._exchanges.remove(hit[1])
        sub, sends, recvs, sviews, rviews = self.for_fields(fields)
        sub.check(arrays, self.n_owned)
        for s in sub.specs:
            o = out[s.name]
            if o.shape != (self.n_ghost, *s.trailing) or o.dtype != s.dtype:
                raise ValueError(
                    f"out[{s.name!r}] must have shape {(self.n_ghost, *s.trailing)} and dtype "
                    f"{s.dtype}, got {o.shape} {o.dtype}"
                )
        packs = [(arrays[s.name], self.send_rows[p], view)
                 for p in self.peers for s, view in zip(sub.specs, sviews[p])]
        unpacks = []
        for p in self.peers:
            off, m = self.recv_offsets[p], self.recv_counts[p]
            if m:
                unpacks += [(view, out[s.name][off: off + m]) for s, view in zip(sub.specs, rviews[p])]
        exchange = comm.persistent_exchange(sends, recvs, tag=_TAG_GHOST_REFRESH) if self.peers else None
        if exchange is not None:
            self._exchanges.append(exchange)
        self._bound[fields] = (packs, exchange, unpacks,
                               [(f, arrays[f], out[f]) for f in fields])
        return packs, exchange, unpacks

    def close(self) -> None:
        """Free the prepared exchanges (the plan is being replaced)."""
        _close_exchanges(self._exchanges)
        self._bound.clear()

    def for_fields(self, fields: tuple[str, ...]):
        """Cached (subschema, send buffers, recv buffers, send views, recv views) for ``fields``."""
        hit = self._cache.get(fields)
        if hit is not None:
            return hit
        sub = self.schema.subset(fields)
        sends, recvs, sviews, rviews = {}, {}, {}, {}
        for p in self.peers:
            ms, mr = len(self.send_rows[p]), self.recv_counts[p]
            sends[p] = self.send_bufs[p][: sub.nbytes(ms, header=False)]
            recvs[p] = self.recv_bufs[p][: sub.nbytes(mr, header=False)]
            sviews[p] = sub.views(sends[p], ms, header=False)
            rviews[p] = sub.views(recvs[p], mr, header=False)
        hit = (sub, sends, recvs, sviews, rviews)
        self._cache[fields] = hit
        return hit


class SlabDecomposition:
    """Slab decomposition of a domain along one axis over the ranks of ``comm``.

    ``comm``: a ``SelfComm`` or ``MpiComm``.  ``layout``: a ``SlabLayout`` with
    ``comm.size`` slabs.  ``ghost_width``: width of the ghost layer on each
    side of a cut (length units, pdem: m); every slab must be at least this
    wide so that ghosts only come from direct neighbours.
    ``rebalance_bins``: histogram resolution used by ``rebalance``.

    Raises ``DecompositionError`` if the layout does not match the
    communicator or a slab is narrower than ``ghost_width``.
    """

    def __init__(self, comm, layout: SlabLayout, ghost_width: float, rebalance_bins: int = 4096):
        self.comm = comm
        self.rank = int(comm.rank)
        self.size = int(comm.size)
        self.ghost_width = float(ghost_width)
        self.rebalance_bins = int(rebalance_bins)
        if not self.ghost_width >= 0:
            raise DecompositionError(f"ghost_width must be >= 0, got {ghost_width}")
        if layout.size != self.size:
            raise DecompositionError(
                f"layout has {layout.size} slabs but the communicator has {self.size} ranks"
            )
        self._check_layout(layout)
        self._set_layout(layout)
        self._ghost_plan: _GhostPlan | None = None
        self._n_owned: int | None = None
        self._needs_global_migration = False

    # -- layout ---------------------------------------------------------------
    def _check_layout(self, layout: SlabLayout) -> None:
        if layout.size == 1:
            return  # a single slab has no cut, hence no ghosts: any width will do
        widths = layout.widths()
        bad = np.flatnonzero(~_width_ok(widths, self.ghost_width, max(abs(layout.lo), abs(layout.hi))))
        if bad.size:
            r = int(bad[0])
            fit = max_ranks(layout.lo, layout.hi, self.ghost_width)
            raise DecompositionError(
                f"slab of rank {r} is {widths[r]:.6g} wide along axis {layout.axis}, narrower than "
                f"the ghost width {self.ghost_width:.6g}: domain [{layout.lo:.6g}, {layout.hi:.6g}] "
                f"fits at most {fit} rank(s) of width >= ghost width, but {layout.size} were requested "
                f"(run with <= {fit} ranks, or use a smaller ghost width / larger domain)"
            )

    def _set_layout(self, layout: SlabLayout) -> None:
        self.layout = layout
        self.neighbourhood = SlabNeighbourhood(layout, self.rank, self.ghost_width)

    @property
    def neighbours(self) -> list[int]:
        """Sorted ranks of the direct neighbours of this rank."""
        return list(self.neighbourhood.peers)

    @property
    def bounds(self) -> tuple[float, float]:
        """``(lo, hi)`` of this rank's slab along the axis."""
        return self.layout.bounds(self.rank)

    @property
    def n_ghost(self) -> int:
        """Number of ghost rows from the last ``build_ghosts`` (0 before the first)."""
        return 0 if self._ghost_plan is None else self._ghost_plan.n_ghost

    # -- migration ------------------------------------------------------------
    def migrate(
        self,
        arrays: dict[str, np.ndarray],
        coordinate_key: str,
        id_key: str,
        global_exchange: bool | None = None,
    ) -> dict[str, np.ndarray]:
        """Send rows that left this rank's slab to their owners; return the owned rows.

        ``arrays``: name -> array with a common first dimension n (any dtype
        except object, any trailing shape); every rank must pass the same
        names, dtypes and trailing shapes.  ``arrays[coordinate_key]``: shape
        (n,) or (n, d); its ``layout.axis`` component decides the owner.
        ``arrays[id_key]``: particle ids, used in error messages.

        Returns a new dict of arrays: the rows kept (original order) followed
        by the rows received, ordered by source rank, each in the sender's
        order.  When nothing moves on this rank, the input arrays themselves
        are returned in the new dict (no copy).

        ``global_exchange``: ``None`` (default) uses the neighbour-only
        exchange, except for the first migrate after ``rebalance`` changed
        the cuts, which may move rows anywhere and uses an all-to-all.
        ``True`` forces the all-to-all (e.g. for the initial distribution).

        Raises ``MigrationError`` on every rank if any rank has a row whose
        owner is not a direct neighbour (neighbour-only mode).  The
        agreement step is one small ``Allreduce`` per call, which also checks
        that all ranks use the same field schema.
        """
        schema = RowSchema.from_arrays(arrays)
        n = schema.check(arrays)
        owners = self.layout.owner(arrays[coordinate_key])
        if global_exchange is None:
            global_exchange = self._needs_global_migration

        if global_exchange:
            bad = np.zeros(0, dtype=np.int64)
        else:
            bad = np.flatnonzero(~self.neighbourhood.is_peer_or_self(owners))
        fail = 1 if bad.size else 0
        flags = np.array(
            [fail, schema.checksum, -schema.checksum, -(self.rank if fail else self.size)],
            dtype=np.int64,
        )
        agreed = self.comm.allreduce_array(flags, "max")
        if agreed[1] != -agreed[2]:
            raise MigrationError(
                "migration failed: ranks passed arrays with different names/dtypes/trailing shapes "
                f"(this rank: {[(s.name, s.dtype.str, s.trailing) for s in schema.specs]})"
            )
        if agreed[0]:
            failed_rank = int(-agreed[3])
            if fail:
                i = int(bad[0])
                pid = arrays[id_key][i] if id_key in arrays else i
                x = self.layout.axis_coords(arrays[coordinate_key])[i]
                lo, hi = self.bounds
                raise MigrationError(
                    f"migration failed on rank {self.rank}: particle id {pid} at axis-{self.layout.axis} "
                    f"coordinate {x:.9g} moved from rank {self.rank} (slab [{lo:.6g}, {hi:.6g})) to rank "
                    f"{int(owners[i])}, which is not a direct neighbour (it moved more than a slab "
                    f"width in one step; {bad.size} such row(s) on this rank)"
                )
            raise MigrationError(f"migration failed on rank {failed_rank} (see that rank's message)")

        if global_exchange:
            out = self._migrate_global(arrays, schema, owners, n)
            self._needs_global_migration = False
        else:
            out = self._migrate_neighbours(arrays, schema, owners, n)
        self._n_owned = schema.check(out) if out else 0
        return out

    def _assemble(self, arrays, schema, keep_mask, received):
        if not received and keep_mask.all():
            return dict(arrays)
        keep = np.flatnonzero(keep_mask)
        n_keep = keep.size
        n_total = n_keep + sum(int(views[0].shape[0]) for _, views in received) if schema.specs else n_keep
        out = {}
        for k, s in enumerate(schema.specs):
            dst = np.empty((n_total, *s.trailing), dtype=s.dtype)
            if n_keep == keep_mask.size:
                dst[:n_keep] = arrays[s.name]
            else:
                np.take(arrays[s.name], keep, axis=0, out=dst[:n_keep], mode="clip")
            off = n_keep
            for _, views in received:
                m = views[k].shape[0]
                dst[off : off + m] = views[k]
                off += m
            out[s.name] = dst
        return out

    def _migrate_neighbours(self, arrays, schema, owners, n):
        peers = self.neighbourhood.peers
        sends = {}
        for p in peers:
            sends[p] = schema.pack(arrays, np.flatnonzero(owners == p))
        recv = self.comm.exchange(sends, np.uint8, (), tag=_TAG_MIGRATE) if peers else {}
        received = []
        for p in sorted(recv):
            m, views = schema.unpack(recv[p])
            if m:
                received.append((p, views))
        return self._assemble(arrays, schema, owners == self.rank, received)

    def _migrate_global(self, arrays, schema, owners, n):
        order = np.argsort(owners, kind="stable")
        bounds = np.searchsorted(owners[order], np.arange(self.size + 1), side="left")
        msgs = []
        counts = np.zeros(self.size, dtype=np.int64)
        for r in range(self.size):
            rows = order[bounds[r] : bounds[r + 1]]
            if r == self.rank or rows.size == 0:
                continue
            buf = schema.pack(arrays, rows)
            msgs.append(buf)
            counts[r] = buf.nbytes
        sendbuf = np.concatenate(msgs) if msgs else np.zeros(0, dtype=np.uint8)
        recvbuf, recvcounts = self.comm.alltoallv(sendbuf, counts)
        received = []
        off = 0
        for r in range(self.size):
            c = int(recvcounts[r])
            if c:
                m, views = schema.unpack(recvbuf[off : off + c])
                if m:
                    received.append((r, views))
            off += c
        return self._assemble(arrays, schema, owners == self.rank, received)

    def close(self) -> None:
        """Release the communication resources of the current ghost plan (idempotent)."""
        if self._ghost_plan is not None:
            self._ghost_plan.close()

    # -- ghosts ---------------------------------------------------------------
    def build_ghosts(self, arrays: dict[str, np.ndarray], coordinate_key: str, fields: list[str]) -> dict[str, np.ndarray]:
        """Exchange ghost rows with the neighbours and remember the plan for ``refresh_ghosts``.

        ``arrays``: the owned rows (after ``migrate``).  Rows whose axis
        coordinate is within ``ghost_width`` of a cut shared with a neighbour
        are sent to that neighbour (only the named ``fields``).  Returns
        name -> ghost array of shape (n_ghost, *trailing): rows from the
        lower neighbour first, then the upper, each in the sender's
        owned-row order.  One message per neighbour.
        """
        fields = list(fields)
        schema = RowSchema.from_arrays(arrays, fields)
        n = schema.check(arrays, np.asarray(arrays[coordinate_key]).shape[0])
        x = self.layout.axis_coords(arrays[coordinate_key])
        send_rows = self.neighbourhood.ghost_rows(x)
        sends = {p: schema.pack(arrays, rows) for p, rows in send_rows.items()}
        recv = self.comm.exchange(sends, np.uint8, (), tag=_TAG_GHOST_BUILD) if sends else {}
        recv_counts, parts = {}, {}
        for p in sorted(recv):
            m, views = schema.unpack(recv[p])
            recv_counts[p] = m
            parts[p] = views
        plan = _GhostPlan(schema, send_rows, recv_counts, n)
        if self._ghost_plan is not None:
            self._ghost_plan.close()
        self._ghost_plan = plan
        self._n_owned = n
        out = {}
        for k, s in enumerate(schema.specs):
            pieces = [parts[p][k] for p in plan.peers]
            if pieces:
                out[s.name] = np.concatenate(pieces, axis=0)
            else:
                out[s.name] = np.empty((0, *s.trailing), dtype=s.dtype)
        return out

    def refresh_ghosts(self, arrays: dict[str, np.ndarray], fields: list[str], out: dict[str, np.ndarray]) -> None:
        """Re-send the current values of ``fields`` along the last ghost plan; write them into ``out``.

        ``fields`` must be a subset of the fields given to ``build_ghosts``;
        ``arrays`` must still hold the same owned rows (same count and order)
        and ``out[f]`` must have shape (n_ghost, *trailing).  Values are
        packed into preallocated byte buffers (one message per neighbour,
        all fields together) and unpacked in place into ``out``.
        """
        plan = self._ghost_plan
        if plan is None:
            raise RuntimeError("refresh_ghosts called before build_ghosts (or after rebalance)")
        packs, exchange, unpacks = plan.bind(self.comm, tuple(fields), arrays, out)
        for src, rows, view in packs:
            np.take(src, rows, axis=0, out=view, mode="clip")
        if exchange is not None:
            exchange.run()
        for view, dst in unpacks:
            dst[...] = view

    # -- load balance ---------------------------------------------------------
    def loads(self, coords, weights=None) -> np.ndarray:
        """Per-rank load (owned row count, or sum of ``weights``), identical on all ranks; shape (size,)."""
        n = np.asarray(coords).shape[0]
        local = float(n) if weights is None else float(np.sum(weights))
        vec = np.zeros(self.size, dtype=np.float64)
        vec[self.rank] = local
        return self.comm.allreduce_array(vec, "sum")

    def rebalance(self, coords, weights=None, threshold: float = 1.1) -> bool:
        """Move the cuts to even out the load if the imbalance exceeds ``threshold``.

        ``coords``: owned coordinates, shape (n,) (axis component) or (n, d).
        ``weights``: optional per-row load, shape (n,); default 1 per row.
        Imbalance = max / mean of the per-rank loads.  If it is above
        ``threshold``, a global histogram of the load over ``[lo, hi]``
        (``rebalance_bins`` bins, one ``Allreduce``) is split with
        ``balanced_cuts`` keeping every slab >= ``ghost_width``; rank 0's
        cuts are broadcast so that all ranks agree bit for bit.  Returns True
        if the cuts changed; the caller must then ``migrate`` (the next
        migrate automatically uses an all-to-all, since rows may move several
        slabs) and ``build_ghosts`` again.  The cuts are left alone (False)
        when the histogram predicts no lower maximum load for the new cuts
        (possible when the ghost-width constraint binds).
        """
        loads = self.loads(coords, weights)
        if imbalance(loads) <= threshold:
            return False
        lo, hi = self.layout.lo, self.layout.hi
        nb = self.rebalance_bins
        x = np.asarray(self.layout.axis_coords(coords), dtype=np.float64)
        b = np.floor((x - lo) * (nb / (hi - lo)))
        b = np.clip(np.nan_to_num(b, nan=nb - 1), 0, nb - 1).astype(np.int64)
        w = None if weights is None else np.asarray(weights, dtype=np.float64)
        hist = np.bincount(b, weights=w, minlength=nb).astype(np.float64)
        hist = self.comm.allreduce_array(hist, "sum")
        edges = lo + (hi - lo) * (np.arange(nb + 1, dtype=np.float64) / nb)
        edges[-1] = hi
        cuts = None
        if self.rank == 0:
            try:
                cuts = balanced_cuts(edges, hist, self.size, self.ghost_width)
            except Exception as exc:  # broadcast so that no rank is left waiting
                cuts = exc
        cuts = self.comm.bcast(cuts, root=0)
        if isinstance(cuts, Exception):
            raise cuts
        if np.array_equal(cuts, self.layout.cuts):
            return False
        # Never move the cuts to a layout that the histogram says is not better.
        cum = np.concatenate(([0.0], np.cumsum(hist)))
        est_new = float(np.max(np.diff(np.interp(cuts, edges, cum))))
        est_old = float(np.max(np.diff(np.interp(self.layout.cuts, edges, cum))))
        if not est_new < est_old:
            return False
        layout = SlabLayout(self.layout.axis, cuts)
        self._check_layout(layout)
        self._set_layout(layout)
        if self._ghost_plan is not None:
            self._ghost_plan.close()
        self._ghost_plan = None
        self._needs_global_migration = True
        return True

    def counts(self, n_owned: int | None = None) -> np.ndarray:
        """Per-rank owned row counts (allgather), shape (size,), int64.

        ``n_owned`` defaults to the count after the last ``migrate`` /
        ``build_ghosts`` on this rank.
        """
        if n_owned is None:
            if self._n_owned is None:
                raise ValueError("counts(): no migrate/build_ghosts yet; pass n_owned")
            n_owned = self._n_owned
        return np.asarray(self.comm.allgather(int(n_owned)), dtype=np.int64)

    def __repr__(self) -> str:
        return (
            f"SlabDecomposition(rank={self.rank}/{self.size}, axis={self.layout.axis}, "
            f"bounds={self.bounds}, ghost_width={self.ghost_width})"
        )
