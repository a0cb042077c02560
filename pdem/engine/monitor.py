"""Run-time stability monitor of a simulation: what stops a run, and why."""
from __future__ import annotations

__all__ = ["InstabilityError"]


class InstabilityError(RuntimeError):
    """The run became numerically unstable (NaN, runaway overlap, energy created, a particle
    through a wall). CLI exit status 3."""
