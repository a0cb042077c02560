"""Output writers for pdem: XDMF/HDF5 and VTU particle frames, wall geometry, CSV diagnostics, plots,
checkpoints.

All writers take plain numpy arrays; nothing here imports MPI. Rank-0 (or a
gather step in the simulation) is expected to call them.
"""

from pdem.io._common import open_h5
from pdem.io.checkpoint import (
    LAYOUT_VERSION,
    Checkpoint,
    CheckpointError,
    read_checkpoint,
    write_checkpoint,
)
from pdem.io.csvlog import DiagnosticsLog, format_value, read_diagnostics
from pdem.io.plot import plot_kinetic_energy
from pdem.io.vtu import (
    VtuContactWriter,
    VtuParticleWriter,
    VtuWallWriter,
    clip_plane_to_box,
    polygon_area,
    read_pvd,
    rectangle_vertices,
    write_walls_vtu,
)
from pdem.io.xdmf import EMPTY_FRAME_TREATMENT, XdmfParticleWriter, list_frames, xdmf_number_type

__all__ = [
    "open_h5",
    "XdmfParticleWriter",
    "xdmf_number_type",
    "list_frames",
    "EMPTY_FRAME_TREATMENT",
    "VtuParticleWriter",
    "VtuContactWriter",
    "VtuWallWriter",
    "write_walls_vtu",
    "clip_plane_to_box",
    "rectangle_vertices",
    "polygon_area",
    "read_pvd",
    "DiagnosticsLog",
    "read_diagnostics",
    "format_value",
    "plot_kinetic_energy",
    "write_checkpoint",
    "read_checkpoint",
    "Checkpoint",
    "CheckpointError",
    "LAYOUT_VERSION",
]
