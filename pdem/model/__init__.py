"""The scene resolved once: scaled materials, the pair table of the contact law and the
sub-model ids the kernels read, the walls, the axes and the time-step report (pdem.model.model)."""
from pdem.model.model import Model, decomposition_axis, longest_axis, pile_axes, rayleigh_time

__all__ = ["Model", "decomposition_axis", "longest_axis", "pile_axes", "rayleigh_time"]
