"""Exit statuses, the command-line errors, and the agreement of the ranks on a failure.

Every command raises :class:`UsageError` for bad input (exit 2); :func:`agree` wraps a step that
can fail on some ranks only, so that every rank learns of the failure and ends together.
"""
from __future__ import annotations

import math

EXIT_OK = 0
EXIT_ERROR = 1
EXIT_INPUT = 2
EXIT_UNSTABLE = 3
EXIT_SIGINT = 130    # 128 + SIGINT (2), the shells' convention for "ended by signal N"
EXIT_SIGTERM = 143   # 128 + SIGTERM (15)

EXIT_STATUS_HELP = (
    "exit status: 0 success; 2 bad input (scene, options, checkpoint; the message names the "
    "file, the key and the allowed range); 3 stopped as numerically unstable; 130 stopped by "
    "SIGINT (Ctrl-C), 143 stopped by SIGTERM (in the step loop after writing a last "
    "checkpoint to continue from with --restart; a second signal stops at once); 1 anything "
    "else. Under MPI every rank ends with the same status and rank 0 prints.")


class UsageError(Exception):
    """Bad command-line input (exit 2)."""


class AgreedError(Exception):
    """Raised on every rank at once, after the ranks agreed that one or more of them failed
    (see :func:`agree`); ``code`` is the exit status, the message names the failed rank(s)."""

    def __init__(self, message: str, code: int):
        super().__init__(message)
        self.code = code


def positive(name: str, value, allow_none: bool = True):
    """``value`` of the option ``--name`` if it is a finite positive number (or None, where
    ``allow_none``); else :class:`UsageError`."""
    if value is None and allow_none:
        return value
    if value is None or not math.isfinite(value) or value <= 0:
        raise UsageError(f"--{name} = {value}: must be a positive number")
    return value


def check_member_options(args) -> None:
    """The options the sweep and the study share for their members: ``--duration`` (None or
    positive), ``--ranks`` and ``--seeds`` (>= 1), ``--rest-ke`` (a positive energy [J]);
    else :class:`UsageError`."""
    positive("duration", args.duration)
    if args.ranks < 1:
        raise UsageError(f"--ranks = {args.ranks}: must be >= 1")
    if args.seeds < 1:
        raise UsageError(f"--seeds = {args.seeds}: must be >= 1")
    if not (math.isfinite(args.rest_ke) and args.rest_ke > 0):
        raise UsageError(f"--rest-ke = {args.rest_ke}: must be a positive energy [J]")


def agree(comm, work):
    """Run ``work()`` on this rank and let every rank know how every other rank fared before
    any goes on: one allgather of (exit status, message) or None per rank. Where a step can
    fail on some ranks only (each rank reads the scene file itself; rank 0 alone creates the
    output folder), the ranks that did not fail would otherwise walk into the next collective
    and wait there for ever. On one rank the error is simply raised."""
    from pdem.io import CheckpointError
    from pdem.scene import SceneError
    if comm.size <= 1:
        return work()
    value, failure = None, None
    try:
        value = work()
    except (SceneError, UsageError, CheckpointError) as exc:
        failure = (EXIT_INPUT, f"error: {exc}")
    except Exception as exc:  # noqa: BLE001 - reported by every rank below
        failure = (EXIT_ERROR, f"error: {type(exc).__name__}: {exc}")
    outcomes = comm.allgather(failure)
    failed = [(r, f) for r, f in enumerate(outcomes) if f is not None]
    if not failed:
        return value
    if len(failed) == len(outcomes) and len({f for _, f in failed}) == 1:
        raise AgreedError(failed[0][1][1], failed[0][1][0])  # every rank: the same error
    lines = [f"[rank {r}] {msg}" for r, (_, msg) in failed]
    raise AgreedError("\n".join(lines), failed[0][1][0])
