"""The per-step exchanges of a decomposition as compiled kernels (numba_mpi), so that a loop of
many steps can run in one compiled call on several ranks: the ghost refresh along a
:class:`~decomposition.ghosts.GhostPlan` (``refresh_ghost_rows``) and an elementwise maximum
over the ranks (``allreduce_max``).

The refresh puts into the ghost rows exactly the values ``BrickDecomposition.refresh_ghosts``
puts there: the same rows along the same paths, stage by stage (a forwarded row is read from the
ghost rows the earlier stage has just written), coordinates unchanged (a periodic image is the
ghost's raw coordinates plus ``ghost_images`` periods, applied by the caller, as after the
Python refresh). Only the message layout differs (float64, row by row: position, velocity,
angular velocity), which the values do not see.

Which communicator: numba_mpi (1.3.1) passes MPI_COMM_WORLD to every call it makes (its
``common._MPI_Comm_World_ptr``), whatever the caller's communicator is. ``serves`` therefore
accepts an :class:`~decomposition.comm.MpiComm` only when its communicator is MPI_COMM_WORLD
itself (``MPI_IDENT``: a duplicate has another context, whose messages these kernels would not
see). Tags: ``TAG_REFRESH`` + 2 stage + direction, as the Python refresh's offsets
(``Side.send_offset``), above every other tag decomposition sends with (migration 21, ghost
build 40-45, Python refresh 50-55, the generic exchanges 11-15), and no other message is in
flight while a compiled loop runs (every Python exchange completes before it returns); the
reduction is a collective, which MPI keeps apart from point-to-point messages.

Not cached (``@njit`` without ``cache=True``): numba_mpi calls libmpi through ctypes function
pointers, whose addresses differ from process to process, and Numba refuses to cache code that
holds such pointers. Each process compiles these kernels, and the compiled loops that call them,
at their first call.

Importing this module imports numba_mpi and so mpi4py (MPI starts): import it only where an
MpiComm exists (``decomposition.comm.compiled_kernels``).
"""

from __future__ import annotations

import numpy as np
from numba import njit
from numba_mpi import Operator, RequestType, allreduce, irecv, isend, waitall

from .ghosts import SIDE_COLUMNS

__all__ = ["TAG_REFRESH", "serves", "refresh_ghost_rows", "allreduce_max", "refresh_buffers"]

TAG_REFRESH = 60   # + 2 stage + direction (decomposition.ghosts.Side.send_offset)

# columns of GhostPlan.tables's side table
_PEER, _SEND_TAG, _RECV_TAG, _OWN_START, _OWN_COUNT, _FWD_START, _FWD_COUNT, _RECV_OFFSET, \
    _RECV_COUNT = (SIDE_COLUMNS.index(c) for c in (
        "peer", "send_tag", "recv_tag", "own_start", "own_count", "fwd_start", "fwd_count",
        "recv_offset", "recv_count"))


def serves(mpi_comm) -> bool:
    """Whether these kernels can stand for the exchanges of ``mpi_comm`` (an mpi4py
    communicator): numba_mpi uses MPI_COMM_WORLD, so it must be that one (MPI_IDENT)."""
    from mpi4py import MPI
    return MPI.Comm.Compare(mpi_comm, MPI.COMM_WORLD) == MPI.IDENT


def refresh_buffers(sides: np.ndarray, spin: bool):
    """Send and receive buffers (float64) for ``refresh_ghost_rows`` over the side table
    ``sides`` (GhostPlan.tables): 3 floats per refreshed field (position, velocity, and angular
    velocity when ``spin``) per row sent and per row received."""
    width = 9 if spin else 6
    n_send = int(sides[:, _OWN_COUNT].sum() + sides[:, _FWD_COUNT].sum()) if len(sides) else 0
    n_recv = int(sides[:, _RECV_COUNT].sum()) if len(sides) else 0
    return np.empty(n_send * width), np.empty(n_recv * width)


@njit
def _pack_row(buf, at, src, i, pos, vel, omega, spin):
    """Row ``src`` + ``i`` of position, velocity (and angular velocity) into buf[at:]."""
    j = src + i
    for k in range(3):
        buf[at + k] = pos[j, k]
        buf[at + 3 + k] = vel[j, k]
    if spin:
        for k in range(3):
            buf[at + 6 + k] = omega[j, k]


@njit
def refresh_ghost_rows(sides, stage_sides, rows, send_buf, recv_buf, n_owned, pos, vel, omega):
    """The ghost refresh of a GhostPlan (``sides``, ``stage_sides``, ``rows``: its ``tables``)
    in place: per stage, for each side, the owned rows ``own`` and the ghost rows ``fwd`` of
    ``pos``, ``vel`` and, when it has rows, ``omega`` (n_local, 3) each, owned rows first, ghost
    g at row n_owned + g) go to the side's peer, and the rows received from it land at its
    ``recv_offset`` among the ghosts; messages of no rows are not sent (both ends know the
    count). ``send_buf``, ``recv_buf``: ``refresh_buffers``. Returns 0, or the first non-zero
    MPI error code."""
    spin = omega.shape[0] > 0
    width = 9 if spin else 6
    reqs = np.empty(2 * sides.shape[0], dtype=RequestType)
    err = 0
    s_row = 0
    r_row = 0
    for st in range(stage_sides.shape[0] - 1):
        k = 0
        r = r_row
        for q in range(stage_sides[st], stage_sides[st + 1]):
            m = sides[q, _RECV_COUNT]
            if m > 0:
                status, req = irecv(recv_buf[r * width:(r + m) * width], sides[q, _PEER],
                                    TAG_REFRESH + sides[q, _RECV_TAG])
                reqs[k] = req[0]
                k += 1
                if err == 0:
                    err = status
            r += m
        s = s_row
        for q in range(stage_sides[st], stage_sides[st + 1]):
            a = sides[q, _OWN_COUNT]
            b = sides[q, _FWD_COUNT]
            for i in range(a):
                _pack_row(send_buf, (s + i) * width, 0, rows[sides[q, _OWN_START] + i], pos,
                          vel, omega, spin)
            for i in range(b):
                _pack_row(send_buf, (s + a + i) * width, n_owned,
                          rows[sides[q, _FWD_START] + i], pos, vel, omega, spin)
            if a + b > 0:
                status, req = isend(send_buf[s * width:(s + a + b) * width], sides[q, _PEER],
                                    TAG_REFRESH + sides[q, _SEND_TAG])
                reqs[k] = req[0]
                k += 1
                if err == 0:
                    err = status
            s += a + b
        if k > 0:
            status = waitall(reqs[:k])
            if err == 0:
                err = status
        r = r_row
        for q in range(stage_sides[st], stage_sides[st + 1]):
            m = sides[q, _RECV_COUNT]
            off = n_owned + sides[q, _RECV_OFFSET]
            for i in range(m):
                at = (r + i) * width
                for c in range(3):
                    pos[off + i, c] = recv_buf[at + c]
                    vel[off + i, c] = recv_buf[at + 3 + c]
                if spin:
                    for c in range(3):
                        omega[off + i, c] = recv_buf[at + 6 + c]
            r += m
        s_row = s
        r_row = r
    return err


@njit
def allreduce_max(send, recv):
    """recv[:] = the elementwise maximum over the ranks of ``send`` (float64, same shape;
    MPI_Allreduce with MPI_MAX, the call ``MpiComm.allreduce_into(send, recv, "max")`` makes).
    Returns the MPI error code (0: success)."""
    return allreduce(send, recv, Operator.MAX)
