"""Slab decomposition: the brick decomposition with every rank along one axis, 1-D interface.

``SlabDecomposition`` is a :class:`~decomposition.bricks.BrickDecomposition` whose grid has
``comm.size`` bricks along ``layout.axis`` and one along the other two axes (unbounded there),
so migration, ghosts (one stage) and rebalancing run the brick code. What differs is the
interface: it takes and returns a :class:`~decomposition.slab.SlabLayout`, ``bounds`` is the
``(lo, hi)`` of the slab along its axis, and coordinates may be given as the axis component
alone, shape (n,), as well as (n, d).
"""

from __future__ import annotations

from .brick import BrickLayout
from .bricks import BrickDecomposition
from .errors import DecompositionError
from .slab import SlabLayout

__all__ = ["SlabDecomposition"]


class SlabDecomposition(BrickDecomposition):
    """Slab decomposition of a domain along one axis over the ranks of ``comm``.

    ``comm``: a ``SelfComm`` or ``MpiComm``. ``layout``: a ``SlabLayout`` with ``comm.size``
    slabs. ``ghost_width``: width of the ghost layer on each side of a cut (length units,
    pdem: m); every slab must be at least this wide so that ghosts only come from direct
    neighbours. ``rebalance_bins``: histogram resolution used by ``rebalance``.

    Raises ``DecompositionError`` if the layout does not match the communicator or a slab is
    narrower than ``ghost_width``. Ghost rows come from the lower neighbour first, then the
    upper one, each in the sender's owned-row order.
    """

    _what = "slab"

    def __init__(self, comm, layout: SlabLayout, ghost_width: float, rebalance_bins: int = 4096):
        if layout.size != int(comm.size):
            raise DecompositionError(
                f"layout has {layout.size} slabs but the communicator has {comm.size} ranks")
        self._axis = int(layout.axis)
        super().__init__(comm, BrickLayout.slabs(self._axis, layout.cuts), ghost_width,
                         rebalance_bins)

    def _set_layout(self, layout: BrickLayout) -> None:
        super()._set_layout(layout)
        self._slabs = SlabLayout(self._axis, layout.cuts[self._axis])

    @property
    def layout(self) -> SlabLayout:
        """The current slab layout (replaced by ``rebalance``)."""
        return self._slabs

    def _column(self, coords, axis: int):
        # only the slab axis is ever cut, hence the only one asked for
        return self._slabs.axis_coords(coords)

    def _owner(self, coords):
        return self._slabs.owner(coords)

    @property
    def bounds(self) -> tuple[float, float]:
        """``(lo, hi)`` of this rank's slab along the axis."""
        return self._slabs.bounds(self.rank)
