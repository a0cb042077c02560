"""Brick geometry: a tensor grid of px x py x pz bricks, owners, neighbours and the grid choice.

Pure numpy, no MPI.  A brick layout holds one strictly increasing array of cut positions per
axis, ``cuts[a]`` of shape (p_a + 1,); brick (i, j, k) is the box
``[cuts[0][i], cuts[0][i+1]) x [cuts[1][j], cuts[1][j+1]) x [cuts[2][k], cuts[2][k+1])``
and belongs to rank ``(i * py + j) * pz + k`` (C order, as ``MPI_Cart_create``).  Along each
axis the owner follows the rule of :class:`~decomposition.slab.SlabLayout`: half-open
intervals, coordinates below the first cut belong to the first brick and above the last cut
to the last one.  A slab decomposition along axis ``a`` over N ranks is the grid with N
bricks along ``a`` and one along the others; its ranks are numbered along ``a``.

Along a non-periodic axis a brick on the boundary has no neighbour beyond it, so the lower
and the upper neighbour are two different ranks, or one or none of them exists (one brick
along the axis: none; two: one).  Along a periodic axis (``periodic[a]``) the grid wraps: the
first and the last brick are neighbours, so the lower and the upper neighbour may be the same
rank (two bricks) or the rank itself (one brick); the outer cuts of a periodic axis must be
finite, their distance is the period.  An axis in one part may have infinite outer bounds
(nothing is ever cut or balanced along it).  Lengths are in the caller's units (pdem: m).
"""

from __future__ import annotations

import itertools
import math

import numpy as np

from .errors import DecompositionError
from .slab import _width_ok, max_ranks, uniform_cuts

__all__ = ["BrickLayout", "choose_grid", "grid_cost"]


def _axis_cuts(cuts, axis: int) -> np.ndarray:
    c = np.array(cuts, dtype=np.float64, copy=True).reshape(-1)
    if c.size < 2:
        raise ValueError(f"axis {axis}: a brick layout needs at least two cuts per axis")
    if np.any(np.diff(c) <= 0.0) or np.any(np.isnan(c)):
        raise ValueError(f"axis {axis}: cuts must be strictly increasing, got {c}")
    finite = c if c.size > 2 else c[1:-1]
    if not np.all(np.isfinite(finite)):
        raise ValueError(f"axis {axis}: cuts must be finite when the axis is cut, got {c}")
    c.flags.writeable = False
    return c


class BrickLayout:
    """Cut positions of a 3-D tensor grid of bricks (see the module docstring).

    ``cuts``: three arrays (x, y, z), each strictly increasing of shape (p_a + 1,).
    ``periodic``: three booleans, the axes along which the grid wraps (default none).
    """

    def __init__(self, cuts, periodic=(False, False, False)):
        cuts = list(cuts)
        if len(cuts) != 3:
            raise ValueError(f"a brick layout needs cuts for 3 axes, got {len(cuts)}")
        self.cuts = tuple(_axis_cuts(c, a) for a, c in enumerate(cuts))
        self.grid = tuple(int(c.size - 1) for c in self.cuts)
        periodic = tuple(bool(p) for p in periodic)
        if len(periodic) != 3:
            raise ValueError(f"periodic needs 3 flags, got {len(periodic)}")
        for a in range(3):
            if periodic[a] and not np.all(np.isfinite(self.cuts[a])):
                raise ValueError(f"axis {a}: a periodic axis needs finite outer cuts, "
                                 f"got {self.cuts[a]}")
        self.periodic = periodic

    @classmethod
    def uniform(cls, grid, lo, hi, periodic=(False, False, False)) -> "BrickLayout":
        """Bricks of equal size: ``grid`` = (px, py, pz) parts between ``lo`` and ``hi`` (3,)."""
        return cls([uniform_cuts(float(lo[a]), float(hi[a]), int(grid[a])) for a in range(3)],
                   periodic)

    @classmethod
    def slabs(cls, axis: int, cuts, lo=(-np.inf,) * 3, hi=(np.inf,) * 3) -> "BrickLayout":
        """The slab layout along ``axis`` with ``cuts`` as a brick layout (one part on the other
        axes, between ``lo`` and ``hi``; unbounded by default)."""
        return cls([cuts if a == axis else [lo[a], hi[a]] for a in range(3)])

    @property
    def size(self) -> int:
        """Number of bricks (ranks)."""
        px, py, pz = self.grid
        return px * py * pz

    @property
    def lo(self) -> np.ndarray:
        """Lower corner of the decomposed box, shape (3,)."""
        return np.array([c[0] for c in self.cuts])

    @property
    def hi(self) -> np.ndarray:
        """Upper corner of the decomposed box, shape (3,)."""
        return np.array([c[-1] for c in self.cuts])

    @property
    def cut_axes(self) -> list[int]:
        """Axes cut into more than one part."""
        return [a for a in range(3) if self.grid[a] > 1]

    @property
    def ghost_axes(self) -> list[int]:
        """Axes with ghost layers: those cut into more than one part, and the periodic ones."""
        return [a for a in range(3) if self.grid[a] > 1 or self.periodic[a]]

    def period(self, axis: int) -> float:
        """The length of the box along ``axis`` (the period of a periodic axis)."""
        return float(self.cuts[axis][-1] - self.cuts[axis][0])

    def wraps(self, rank: int, axis: int, side: int) -> bool:
        """Whether the neighbour of ``rank`` on ``side`` (-1, +1) along ``axis`` lies across the
        periodic boundary (the rank's brick is the first or the last along a periodic axis)."""
        if not self.periodic[axis]:
            return False
        i = self.index(rank)[axis]
        return i == 0 if side < 0 else i == self.grid[axis] - 1

    def index(self, rank: int) -> tuple[int, int, int]:
        """Brick index (i, j, k) of ``rank``."""
        if not 0 <= rank < self.size:
            raise IndexError(f"rank {rank} out of range for {self.size} bricks")
        _, py, pz = self.grid
        return rank // (py * pz), (rank // pz) % py, rank % pz

    def rank(self, i: int, j: int, k: int) -> int:
        """Rank of brick (i, j, k)."""
        _, py, pz = self.grid
        return (int(i) * py + int(j)) * pz + int(k)

    def axis_index(self, coords, axis: int) -> np.ndarray:
        """Brick index along ``axis`` of each row of ``coords`` (n, 3); int64, shape (n,)."""
        x = np.asarray(coords)[:, axis]
        return np.searchsorted(self.cuts[axis][1:-1], x, side="right").astype(np.int64, copy=False)

    def owner(self, coords) -> np.ndarray:
        """Owning rank of each row of ``coords``, shape (n, 3); int64, shape (n,)."""
        c = np.asarray(coords)
        if c.ndim != 2 or c.shape[1] != 3:
            raise ValueError(f"coordinates must have shape (n, 3), got {c.shape}")
        _, py, pz = self.grid
        i, j, k = (self.axis_index(c, a) for a in range(3))
        return (i * py + j) * pz + k

    def bounds(self, rank: int) -> tuple[np.ndarray, np.ndarray]:
        """``(lo, hi)`` corners of the brick of ``rank``, each shape (3,)."""
        ijk = self.index(rank)
        lo = np.array([self.cuts[a][ijk[a]] for a in range(3)])
        hi = np.array([self.cuts[a][ijk[a] + 1] for a in range(3)])
        return lo, hi

    def widths(self, axis: int) -> np.ndarray:
        """Brick widths along ``axis``, shape (p_axis,)."""
        return np.diff(self.cuts[axis])

    def neighbour(self, rank: int, axis: int, side: int):
        """The rank next to ``rank`` along ``axis`` on ``side`` (-1 lower, +1 upper), or None;
        along a periodic axis always a rank (possibly ``rank`` itself)."""
        ijk = list(self.index(rank))
        ijk[axis] += side
        if self.periodic[axis]:
            ijk[axis] %= self.grid[axis]
        elif not 0 <= ijk[axis] < self.grid[axis]:
            return None
        return self.rank(*ijk)

    def neighbourhood(self, rank: int) -> list[int]:
        """Sorted ranks of the up to 26 bricks touching the brick of ``rank`` (face, edge or
        corner, across periodic boundaries too), without ``rank`` itself."""
        ijk = self.index(rank)
        out = set()
        for d in itertools.product((-1, 0, 1), repeat=3):
            n = [ijk[a] + d[a] for a in range(3)]
            n = [n[a] % self.grid[a] if self.periodic[a] else n[a] for a in range(3)]
            if all(0 <= n[a] < self.grid[a] for a in range(3)):
                out.add(self.rank(*n))
        out.discard(rank)
        return sorted(out)

    def index_distance(self, ijk, index) -> np.ndarray:
        """Per row and axis, how many bricks apart the brick indices ``ijk`` (n, 3) are from
        ``index`` (3,), the short way round along periodic axes; int64, shape (n, 3)."""
        d = np.abs(np.asarray(ijk, np.int64) - np.asarray(index, np.int64))
        for a in range(3):
            if self.periodic[a]:
                d[:, a] = np.minimum(d[:, a], self.grid[a] - d[:, a])
        return d

    def with_cuts(self, axis: int, cuts) -> "BrickLayout":
        """A copy with the cuts of ``axis`` replaced."""
        return BrickLayout([cuts if a == axis else self.cuts[a] for a in range(3)],
                           self.periodic)

    def __eq__(self, other) -> bool:
        return (isinstance(other, BrickLayout) and self.periodic == other.periodic and all(
            np.array_equal(a, b) for a, b in zip(self.cuts, other.cuts)))

    def __repr__(self) -> str:
        cuts = ", ".join(np.array2string(c, precision=6) for c in self.cuts)
        wrap = f", periodic={self.periodic}" if any(self.periodic) else ""
        return f"BrickLayout(grid={self.grid}, cuts=({cuts}){wrap})"


def grid_cost(grid, lo, hi) -> float:
    """Ghost surface of a grid per unit volume [1/length]: the area of its cut planes,
    ``sum_a (p_a - 1) * V / L_a``, divided by the volume V = Lx Ly Lz. Each cut plane carries a
    ghost layer on both sides, so the ghost volume of the whole grid is about
    ``2 * ghost_width * V * grid_cost``."""
    ext = np.asarray(hi, float) - np.asarray(lo, float)
    return float(sum((int(grid[a]) - 1) / ext[a] for a in range(3) if grid[a] > 1))


def _factorisations(size: int):
    for px in range(1, size + 1):
        if size % px:
            continue
        rest = size // px
        for py in range(1, rest + 1):
            if rest % py == 0:
                yield px, py, rest // py


def choose_grid(lo, hi, size: int, min_width: float, axes=(0, 1, 2)) -> tuple[int, int, int]:
    """The grid (px, py, pz) of ``size`` bricks with the smallest ghost surface
    (:func:`grid_cost`) whose bricks are all at least ``min_width`` wide.

    ``lo``, ``hi``: corners of the box (3,). ``axes``: the axes that may be cut first; only
    when no grid over them fits are the other axes cut too, and then among grids of equal
    surface the one with the fewest bricks along them. Remaining ties go to the grid with
    more parts along the lower axes (a slab along the first of two equally long axes).
    Raises ``DecompositionError`` when no grid of ``size`` bricks fits.
    """
    size = int(size)
    if size < 1:
        raise ValueError(f"size must be >= 1, got {size}")
    lo = np.asarray(lo, float)
    hi = np.asarray(hi, float)
    if size == 1:
        return (1, 1, 1)
    if not min_width > 0:
        fit = [size] * 3
    else:
        fit = [max_ranks(lo[a], hi[a], min_width) for a in range(3)]

    first = set(axes)

    def best(allowed):
        grids = [g for g in _factorisations(size)
                 if all(g[a] == 1 or (a in allowed and g[a] <= fit[a]) for a in range(3))]
        if not grids:
            return None
        return min(grids, key=lambda g: (grid_cost(g, lo, hi),
                                         math.prod(g[a] for a in range(3) if a not in first),
                                         tuple(-p for p in g)))

    grid = best(first) or best({0, 1, 2})
    if grid is None:
        raise DecompositionError(
            f"{size} ranks cannot be arranged in a grid of bricks at least {min_width:.6g} wide "
            f"(the ghost width) in the box [{', '.join(f'{x:.6g}' for x in lo)}] - "
            f"[{', '.join(f'{x:.6g}' for x in hi)}]: at most {fit[0]} x {fit[1]} x {fit[2]} "
            f"bricks fit (run with a rank count whose factors fit, e.g. <= "
            f"{fit[0] * fit[1] * fit[2]} ranks, or use a smaller ghost width / larger domain)")
    return grid


def check_widths(layout: BrickLayout, min_width: float, what: str = "brick") -> None:
    """Raise ``DecompositionError`` if a brick of ``layout`` is narrower than ``min_width``
    along a cut axis (ghosts would have to come from beyond the direct neighbours), or a
    periodic axis is not longer than twice ``min_width`` (a row would reach a rank as two
    images along one axis)."""
    for a in range(3):
        if layout.periodic[a] and not layout.period(a) > 2.0 * min_width:
            raise DecompositionError(
                f"periodic axis {a} is {layout.period(a):.6g} long, not longer than twice the "
                f"ghost width {min_width:.6g}: a row would be a ghost of the same rank twice "
                "along it (use a longer domain along that axis or a smaller ghost width)")
    for a in layout.cut_axes:
        cuts = layout.cuts[a]
        widths = np.diff(cuts)
        bad = np.flatnonzero(~_width_ok(widths, min_width, max(abs(cuts[0]), abs(cuts[-1]))))
        if bad.size:
            i = int(bad[0])
            p = layout.grid[a]
            fit = max_ranks(cuts[0], cuts[-1], min_width)
            raise DecompositionError(
                f"{what} {i} along axis {a} is {widths[i]:.6g} wide, narrower than the ghost "
                f"width {min_width:.6g}: domain [{cuts[0]:.6g}, {cuts[-1]:.6g}] along axis {a} "
                f"fits at most {fit} rank(s) of width >= ghost width, but {p} were requested "
                f"(run with <= {fit} ranks along that axis, or use a smaller ghost width / "
                "larger domain)")
