"""Brick domain decomposition: migration of owned rows, ghost rows, and load balancing by cuts.

``BrickDecomposition`` owns a :class:`~decomposition.brick.BrickLayout` (a tensor grid of
px x py x pz bricks) and a communicator. It moves rows of named numpy arrays between ranks;
one array (the coordinate array, shape (n, 3)) decides which rank owns each row, all other
arrays are payload. Migration sends each row straight to its new owner, which must be one of
the up to 26 bricks touching the old one (face, edge or corner); ghosts travel axis by axis
in up to three stages (:mod:`decomposition.ghosts`); the load balancer moves the cuts of each
axis. A slab decomposition is the grid with all ranks along one axis
(:class:`~decomposition.slabs.SlabDecomposition` gives it a 1-D interface).
"""

from __future__ import annotations

import numpy as np

from .brick import BrickLayout, check_widths
from .errors import DecompositionError, MigrationError
from .ghosts import GhostPlan, build_stages
from .pack import RowSchema
from .slab import balanced_cuts, imbalance

__all__ = ["BrickDecomposition"]

_TAG_MIGRATE = 21
_IMAGE_KEY = "__periodic_image__"


class BrickDecomposition:
    """Brick decomposition of a box over the ranks of ``comm``.

    ``comm``: a ``SelfComm`` or ``MpiComm``. ``layout``: a ``BrickLayout`` with ``comm.size``
    bricks (rank r owns brick ``layout.index(r)``). ``ghost_width``: width of the ghost layer
    on each side of a cut (length units, pdem: m); along every cut axis each brick must be at
    least this wide, so that ghosts come only from the touching bricks.
    ``rebalance_bins``: histogram resolution per axis used by ``rebalance``.

    Raises ``DecompositionError`` if the layout does not match the communicator or a brick
    is narrower than ``ghost_width`` along a cut axis.
    """

    _what = "brick"

    def __init__(self, comm, layout: BrickLayout, ghost_width: float, rebalance_bins: int = 4096):
        self.comm = comm
        self.rank = int(comm.rank)
        self.size = int(comm.size)
        self.ghost_width = float(ghost_width)
        self.rebalance_bins = int(rebalance_bins)
        if not self.ghost_width >= 0:
            raise DecompositionError(f"ghost_width must be >= 0, got {ghost_width}")
        if layout.size != self.size:
            raise DecompositionError(
                f"layout has {layout.size} {self._what}s but the communicator has {self.size} "
                "ranks")
        check_widths(layout, self.ghost_width, self._what)
        self._set_layout(layout)
        self._ghost_plan: GhostPlan | None = None
        self._ghost_images = None
        self._n_owned: int | None = None
        self._needs_global_migration = False

    # -- layout ---------------------------------------------------------------
    def _set_layout(self, layout: BrickLayout) -> None:
        self._bricks = layout
        self._index = np.array(layout.index(self.rank), dtype=np.int64)
        self._peers = layout.neighbourhood(self.rank)
        self._stages = [(a, layout.neighbour(self.rank, a, -1), layout.neighbour(self.rank, a, 1),
                         layout.wraps(self.rank, a, -1), layout.wraps(self.rank, a, 1))
                        for a in layout.ghost_axes]
        self._periodic = any(layout.periodic)

    @property
    def layout(self) -> BrickLayout:
        """The current brick layout (replaced by ``rebalance``)."""
        return self._bricks

    def _column(self, coords, axis: int) -> np.ndarray:
        """One axis of a coordinate array (n, 3)."""
        return np.asarray(coords)[:, axis]

    def _owner(self, coords) -> np.ndarray:
        return self._bricks.owner(coords)

    @property
    def neighbours(self) -> list[int]:
        """Sorted ranks of the bricks touching this rank's brick."""
        return list(self._peers)

    @property
    def bounds(self):
        """``(lo, hi)`` corners of this rank's brick, each shape (3,)."""
        return self._bricks.bounds(self.rank)

    @property
    def n_ghost(self) -> int:
        """Number of ghost rows from the last ``build_ghosts`` (0 before the first)."""
        return 0 if self._ghost_plan is None else self._ghost_plan.n_ghost

    # -- migration ------------------------------------------------------------
    def migrate(self, arrays: dict, coordinate_key: str, id_key: str,
                global_exchange: bool | None = None) -> dict:
        """Send rows that left this rank's brick to their owners; return the owned rows.

        ``arrays``: name -> array with a common first dimension n (any dtype except object,
        any trailing shape); every rank must pass the same names, dtypes and trailing shapes.
        ``arrays[coordinate_key]`` decides the owner. ``arrays[id_key]``: row ids, used in
        error messages.

        Returns a new dict of arrays: the rows kept (original order) followed by the rows
        received, ordered by source rank, each in the sender's order. When nothing moves on
        this rank, the input arrays themselves are returned in the new dict (no copy).

        ``global_exchange``: ``None`` (default) uses the neighbour-only exchange (one message
        to each touching brick), except for the first migrate after ``rebalance`` changed the
        cuts, which may move rows anywhere and uses an all-to-all. ``True`` forces the
        all-to-all (e.g. for the initial distribution).

        Raises ``MigrationError`` on every rank if any rank has a row whose owner does not
        touch its brick (neighbour-only mode). The agreement step is one small ``Allreduce``
        per call, which also checks that all ranks use the same field schema.
        """
        schema = RowSchema.from_arrays(arrays)
        n = schema.check(arrays)
        if self.size == 1:
            # one brick owns all space (rows outside the box are the caller's to remove, and
            # periodic axes wrap before this): nothing moves and no rank can disagree
            self._needs_global_migration = False
            self._n_owned = n
            return dict(arrays)
        coords = arrays[coordinate_key]
        owners = self._owner(coords)
        if global_exchange is None:
            global_exchange = self._needs_global_migration

        if global_exchange:
            bad = np.zeros(0, dtype=np.int64)
        else:
            _, py, pz = self._bricks.grid
            ijk = np.stack([owners // (py * pz), (owners // pz) % py, owners % pz], axis=1)
            if self._periodic:
                far = self._bricks.index_distance(ijk, self._index) > 1
            else:
                far = np.abs(ijk - self._index) > 1
            bad = np.flatnonzero(np.any(far, axis=1))
        fail = 1 if bad.size else 0
        flags = np.array(
            [fail, schema.checksum, -schema.checksum, -(self.rank if fail else self.size)],
            dtype=np.int64)
        agreed = self.comm.allreduce_array(flags, "max")
        if agreed[1] != -agreed[2]:
            raise MigrationError(
                "migration failed: ranks passed arrays with different names/dtypes/trailing shapes "
                f"(this rank: {[(s.name, s.dtype.str, s.trailing) for s in schema.specs]})")
        if agreed[0]:
            if fail:
                raise MigrationError(self._far_message(arrays, coordinate_key, id_key, owners, bad))
            raise MigrationError(f"migration failed on rank {int(-agreed[3])} (see that rank's message)")

        if global_exchange:
            out = self._migrate_global(arrays, schema, owners)
            self._needs_global_migration = False
        else:
            out = self._migrate_neighbours(arrays, schema, owners)
        self._n_owned = schema.check(out) if out else 0
        return out

    def _far_message(self, arrays, coordinate_key, id_key, owners, bad) -> str:
        i = int(bad[0])
        pid = arrays[id_key][i] if id_key in arrays else i
        x = ", ".join(f"{v:.9g}" for v in np.atleast_1d(np.asarray(arrays[coordinate_key])[i]))
        lo, hi = (np.atleast_1d(b) for b in self.bounds)
        box = " x ".join(f"[{a:.6g}, {b:.6g})" for a, b in zip(lo, hi))
        return (f"migration failed on rank {self.rank}: particle id {pid} at ({x}) moved from "
                f"rank {self.rank} ({self._what} {box}) to rank {int(owners[i])}, which is not "
                f"a direct neighbour (it moved more than a {self._what} width in one step; "
                f"{bad.size} such row(s) on this rank)")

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
                dst[off: off + m] = views[k]
                off += m
            out[s.name] = dst
        return out

    def _migrate_neighbours(self, arrays, schema, owners):
        sends = {p: schema.pack(arrays, np.flatnonzero(owners == p)) for p in self._peers}
        recv = self.comm.exchange(sends, np.uint8, (), tag=_TAG_MIGRATE) if sends else {}
        received = []
        for p in sorted(recv):
            m, views = schema.unpack(recv[p])
            if m:
                received.append((p, views))
        return self._assemble(arrays, schema, owners == self.rank, received)

    def _migrate_global(self, arrays, schema, owners):
        order = np.argsort(owners, kind="stable")
        bounds = np.searchsorted(owners[order], np.arange(self.size + 1), side="left")
        msgs = []
        counts = np.zeros(self.size, dtype=np.int64)
        for r in range(self.size):
            rows = order[bounds[r]: bounds[r + 1]]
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
                m, views = schema.unpack(recvbuf[off: off + c])
                if m:
                    received.append((r, views))
            off += c
        return self._assemble(arrays, schema, owners == self.rank, received)

    def close(self) -> None:
        """Release the communication resources of the current ghost plan (idempotent)."""
        if self._ghost_plan is not None:
            self._ghost_plan.close()

    # -- ghosts ---------------------------------------------------------------
    def build_ghosts(self, arrays: dict, coordinate_key: str, fields: list) -> dict:
        """Exchange ghost rows with the neighbours and remember the plan for ``refresh_ghosts``.

        ``arrays``: the owned rows (after ``migrate``). Every row whose coordinates lie in the
        ghost box of another rank (its brick grown by ``ghost_width`` along every cut axis)
        reaches that rank once, through up to three stages of one message per face neighbour
        (see :mod:`decomposition.ghosts`), carrying only the named ``fields`` (and the
        coordinates, needed to forward rows in later stages). Returns name -> ghost array of
        shape (n_ghost, *trailing) for each of ``fields``, laid out stage by stage, lower
        neighbour first.
        """
        fields = list(fields)
        carried = fields if coordinate_key in fields else fields + [coordinate_key]
        image_key = None
        if self._periodic:
            # the image counts travel with the rows (forwarded ghosts keep theirs), never in
            # a refresh: they change only when the ghosts are built again
            image_key = _IMAGE_KEY
            n_rows = np.asarray(arrays[coordinate_key]).shape[0]
            arrays = dict(arrays, **{image_key: np.zeros((n_rows, 3), np.int8)})
            carried = carried + [image_key]
        schema = RowSchema.from_arrays(arrays, carried)
        n = schema.check(arrays, np.asarray(arrays[coordinate_key]).shape[0])
        lo, hi = self._bricks.bounds(self.rank)
        ghosts, stages = build_stages(self.comm, schema, arrays, coordinate_key, self._column,
                                      self._stages, lo, hi, self.ghost_width, image_key)
        plan = GhostPlan(schema, stages, n, len(ghosts[coordinate_key]))
        if self._ghost_plan is not None:
            self._ghost_plan.close()
        self._ghost_plan = plan
        self._n_owned = n
        self._ghost_images = ghosts[image_key] if image_key is not None else None
        return {f: ghosts[f] for f in fields}

    @property
    def ghost_images(self) -> np.ndarray | None:
        """Periods crossed by each ghost row of the last ``build_ghosts``, int8 (n_ghost, 3),
        when an axis is periodic (else None): the row's image, in this rank's frame, is its
        coordinates plus ``ghost_images * period`` (``layout.period(a)`` per axis); 0 along
        non-periodic axes."""
        return self._ghost_images

    def refresh_ghosts(self, arrays: dict, fields: list, out: dict) -> None:
        """Re-send the current values of ``fields`` along the last ghost plan; write them into ``out``.

        ``fields`` must be a subset of the fields given to ``build_ghosts``; ``arrays`` must
        still hold the same owned rows (same count and order) and ``out[f]`` must have shape
        (n_ghost, *trailing). Stage by stage, values are packed into preallocated byte
        buffers (one message per face neighbour, all fields together) and unpacked in place
        into ``out``; rows forwarded in a later stage are read from ``out``.
        """
        plan = self._ghost_plan
        if plan is None:
            raise RuntimeError("refresh_ghosts called before build_ghosts (or after rebalance)")
        for packs, exchange, unpacks in plan.bind(self.comm, tuple(fields), arrays, out):
            for src, rows, view in packs:
                np.take(src, rows, axis=0, out=view, mode="clip")
            if exchange is not None:
                exchange.run()
            for view, dst in unpacks:
                dst[...] = view

    def ghost_tables(self):
        """The last ghost plan as flat arrays for a compiled refresh (``GhostPlan.tables``;
        :func:`decomposition.compiled.refresh_ghost_rows` puts the values ``refresh_ghosts``
        puts)."""
        if self._ghost_plan is None:
            raise RuntimeError("ghost_tables called before build_ghosts (or after rebalance)")
        return self._ghost_plan.tables()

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

        ``coords``: owned coordinates (n, 3). ``weights``: optional per-row load, shape (n,);
        default 1 per row. Imbalance = max / mean of the per-rank loads. If it is above
        ``threshold``, the load along each cut axis (a histogram of ``rebalance_bins`` bins
        over that axis's extent, all axes in one ``Allreduce``) is split by ``balanced_cuts``
        into as many layers as the axis has bricks, each >= ``ghost_width`` wide; rank 0's
        cuts are broadcast so that all ranks agree bit for bit. An axis keeps its cuts when
        its histogram predicts no lower maximum layer load for the new ones (possible when the
        ghost-width constraint binds). Balancing layers per axis is what a tensor grid allows:
        a load concentrated in one corner of a 2 x 2 grid is split evenly along x and along y,
        yet the bricks can stay uneven.

        Returns True if any cuts changed; the caller must then ``migrate`` (the next migrate
        automatically uses an all-to-all, since rows may move several bricks) and
        ``build_ghosts`` again.
        """
        loads = self.loads(coords, weights)
        if imbalance(loads) <= threshold:
            return False
        layout = self._bricks
        axes = layout.cut_axes
        nb = self.rebalance_bins
        w = None if weights is None else np.asarray(weights, dtype=np.float64)
        hists = []
        for a in axes:
            lo, hi = float(layout.cuts[a][0]), float(layout.cuts[a][-1])
            x = np.asarray(self._column(coords, a), dtype=np.float64)
            b = np.floor((x - lo) * (nb / (hi - lo)))
            b = np.clip(np.nan_to_num(b, nan=nb - 1), 0, nb - 1).astype(np.int64)
            hists.append(np.bincount(b, weights=w, minlength=nb).astype(np.float64))
        total = self.comm.allreduce_array(np.concatenate(hists) if hists else np.zeros(0), "sum")
        hists = [total[k * nb: (k + 1) * nb] for k in range(len(axes))]
        edges = []
        for a in axes:
            lo, hi = float(layout.cuts[a][0]), float(layout.cuts[a][-1])
            e = lo + (hi - lo) * (np.arange(nb + 1, dtype=np.float64) / nb)
            e[-1] = hi
            edges.append(e)
        new = None
        if self.rank == 0:
            try:
                new = [balanced_cuts(e, h, layout.grid[a], self.ghost_width)
                       for a, e, h in zip(axes, edges, hists)]
            except Exception as exc:  # broadcast so that no rank is left waiting
                new = exc
        new = self.comm.bcast(new, root=0)
        if isinstance(new, Exception):
            raise new
        changed = layout
        for a, e, h, cuts in zip(axes, edges, hists, new):
            if np.array_equal(cuts, layout.cuts[a]):
                continue
            # never move the cuts to a layout that the histogram says is not better
            cum = np.concatenate(([0.0], np.cumsum(h)))
            est_new = float(np.max(np.diff(np.interp(cuts, e, cum))))
            est_old = float(np.max(np.diff(np.interp(layout.cuts[a], e, cum))))
            if est_new < est_old:
                changed = changed.with_cuts(a, cuts)
        if changed is layout:
            return False
        check_widths(changed, self.ghost_width, self._what)
        self._set_layout(changed)
        if self._ghost_plan is not None:
            self._ghost_plan.close()
        self._ghost_plan = None
        self._needs_global_migration = True
        return True

    def counts(self, n_owned: int | None = None) -> np.ndarray:
        """Per-rank owned row counts (allgather), shape (size,), int64.

        ``n_owned`` defaults to the count after the last ``migrate`` / ``build_ghosts`` on
        this rank.
        """
        if n_owned is None:
            if self._n_owned is None:
                raise ValueError("counts(): no migrate/build_ghosts yet; pass n_owned")
            n_owned = self._n_owned
        return np.asarray(self.comm.allgather(int(n_owned)), dtype=np.int64)

    def __repr__(self) -> str:
        return (f"{type(self).__name__}(rank={self.rank}/{self.size}, grid={self._bricks.grid}, "
                f"index={tuple(int(i) for i in self._index)}, ghost_width={self.ghost_width})")
