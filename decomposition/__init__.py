"""Generic spatial decomposition of row-wise numpy data over mpi4py: a 3-D grid of bricks,
slabs as its one-axis case.

Independent of pdem.  mpi4py is imported only when an ``MpiComm`` is created
(``world_comm`` avoids it entirely when no MPI launcher is detected), so
``import decomposition`` works without MPI.

Public names:

* communicators: ``SelfComm``, ``MpiComm``, ``world_comm``, ``launcher_size``;
  ``compiled_kernels`` (the exchanges as cached Numba kernels calling MPI at run-time
  addresses, :mod:`decomposition.compiled`, for compiled loops of steps; imported only when
  asked for)
* geometry: ``BrickLayout``, ``choose_grid``, ``grid_cost``, ``SlabLayout``, ``uniform_cuts``,
  ``max_ranks``, ``balanced_cuts``, ``imbalance``
* decomposition: ``BrickDecomposition``, ``SlabDecomposition`` (the same with every rank
  along one axis and a 1-D interface)
* packing: ``RowSchema``, ``FieldSpec``
* errors: ``DecompositionError``, ``MigrationError``, ``LauncherMismatchError``
"""

from .brick import BrickLayout, choose_grid, grid_cost
from .bricks import BrickDecomposition
from .comm import MpiComm, SelfComm, compiled_kernels
from .launch import launcher_size, world_comm
from .errors import DecompositionError, LauncherMismatchError, MigrationError
from .pack import FieldSpec, RowSchema
from .slab import SlabLayout, balanced_cuts, imbalance, max_ranks, uniform_cuts
from .slabs import SlabDecomposition

__all__ = [
    "SelfComm",
    "MpiComm",
    "compiled_kernels",
    "world_comm",
    "launcher_size",
    "BrickLayout",
    "choose_grid",
    "grid_cost",
    "SlabLayout",
    "uniform_cuts",
    "max_ranks",
    "balanced_cuts",
    "imbalance",
    "BrickDecomposition",
    "SlabDecomposition",
    "RowSchema",
    "FieldSpec",
    "DecompositionError",
    "MigrationError",
    "LauncherMismatchError",
]
