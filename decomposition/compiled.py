"""The per-step exchanges of a decomposition as compiled kernels, so that a loop of many steps
can run in one compiled call on several ranks: the ghost refresh along a
:class:`~decomposition.ghosts.GhostPlan` (``refresh_ghost_rows``) and an elementwise maximum
over the ranks (``allreduce_max``).

The refresh puts into the ghost rows exactly the values ``BrickDecomposition.refresh_ghosts``
puts there: the same rows along the same paths, stage by stage (a forwarded row is read from the
ghost rows the earlier stage has just written), coordinates unchanged (a periodic image is the
ghost's raw coordinates plus ``ghost_images`` periods, applied by the caller, as after the
Python refresh). Only the message layout differs (float64, row by row: position, velocity,
angular velocity), which the values do not see.

How the kernels reach MPI: through the C functions MPI_Isend, MPI_Irecv, MPI_Waitall and
MPI_Allreduce of the library mpi4py has loaded, called at addresses that the kernels receive at
run time, with the handles of the communicator, MPI_DOUBLE and MPI_MAX, in one int64 array
(``call_table``, made in Python at set-up). No address is a constant of the compiled code, so
the kernels, and the compiled loops that call them, are cached on disk like every other kernel
(``cache=True``), and any intracommunicator serves: the decomposition's own, whose context keeps
these messages apart from every other communicator's. The calls are typed for handles that are C
``int`` (MPI_Comm, MPI_Datatype, MPI_Op, MPI_Request of 4 bytes: MPICH and its derivatives,
which the ``mpich`` wheel is); ``serves`` refuses other MPI libraries (Open MPI's handles are
pointers), whose runs then exchange through :class:`~decomposition.comm.MpiComm` in Python.
Statuses are written to a real MPI_Status array (``MPI._sizeof(MPI.Status)`` bytes each), so no
MPI_STATUSES_IGNORE constant of the headers is needed.

Tags: ``TAG_REFRESH`` + 2 stage + direction, as the Python refresh's offsets
(``Side.send_offset``), above every other tag decomposition sends with (migration 21, ghost
build 40-45, Python refresh 50-55, the generic exchanges 11-15), and no other message is in
flight while a compiled loop runs (every Python exchange completes before it returns); the
reduction is a collective, which MPI keeps apart from point-to-point messages.

This module imports numba, and mpi4py only inside ``serves`` and ``call_table`` (called where an
MpiComm exists, ``decomposition.comm.compiled_kernels``).
"""

from __future__ import annotations

import ctypes
import functools

import numpy as np
from llvmlite import ir
from numba import njit, types
from numba.extending import intrinsic

from .ghosts import SIDE_COLUMNS

__all__ = ["TAG_REFRESH", "serves", "call_table", "refresh_ghost_rows", "allreduce_max",
           "refresh_buffers"]

TAG_REFRESH = 60   # + 2 stage + direction (decomposition.ghosts.Side.send_offset)

# columns of GhostPlan.tables's side table
_PEER, _SEND_TAG, _RECV_TAG, _OWN_START, _OWN_COUNT, _FWD_START, _FWD_COUNT, _RECV_OFFSET, \
    _RECV_COUNT = (SIDE_COLUMNS.index(c) for c in (
        "peer", "send_tag", "recv_tag", "own_start", "own_count", "fwd_start", "fwd_count",
        "recv_offset", "recv_count"))

# entries of call_table's array
_ISEND, _IRECV, _WAITALL, _ALLREDUCE, _COMM, _DOUBLE, _MAX, _STATUS_INTS = range(8)
_FUNCTIONS = ("MPI_Isend", "MPI_Irecv", "MPI_Waitall", "MPI_Allreduce")


def _int_handles(MPI) -> bool:
    """Whether the MPI library's handles (communicator, datatype, operation, request) are C
    ``int``, the type the calls below are compiled for, and MPI_Status a whole number of them."""
    return (all(MPI._sizeof(t) == ctypes.sizeof(ctypes.c_int)
                for t in (MPI.Comm, MPI.Datatype, MPI.Op, MPI.Request))
            and MPI._sizeof(MPI.Status) % ctypes.sizeof(ctypes.c_int) == 0)


@functools.cache
def _function_addresses(MPI) -> list[int] | None:
    """The addresses of MPI_Isend, MPI_Irecv, MPI_Waitall, MPI_Allreduce in the library mpi4py
    has loaded (its extension module resolves them through its own dependencies), or None."""
    try:
        lib = ctypes.CDLL(MPI.__file__)
        return [ctypes.cast(getattr(lib, name), ctypes.c_void_p).value for name in _FUNCTIONS]
    except (OSError, AttributeError):
        return None


def serves(mpi_comm) -> bool:
    """Whether these kernels can stand for the exchanges of ``mpi_comm`` (an mpi4py
    intracommunicator): the MPI library has C ``int`` handles and its functions are found."""
    from mpi4py import MPI
    return (not mpi_comm.Is_inter() and _int_handles(MPI)
            and _function_addresses(MPI) is not None)


def _as_int32(handle: int) -> int:
    """A C ``int`` handle as mpi4py gives it (``_handleof``, possibly as the unsigned 64-bit
    sign extension of a negative int) as a signed 32-bit value."""
    return int(np.uint32(handle & 0xFFFFFFFF).view(np.int32))


def call_table(comm) -> np.ndarray:
    """The int64 array the kernels call MPI through, for ``comm`` (a
    :class:`~decomposition.comm.MpiComm` whose communicator ``serves``): the addresses of
    MPI_Isend, MPI_Irecv, MPI_Waitall, MPI_Allreduce, the handles of the communicator,
    MPI_DOUBLE and MPI_MAX, and the size of an MPI_Status in C ints. Valid in this process, while
    the communicator is not freed."""
    from mpi4py import MPI
    if not serves(comm.comm):
        raise ValueError("decomposition.compiled serves intracommunicators of an MPI library "
                         "with C int handles only")
    handles = [_as_int32(MPI._handleof(h)) for h in (comm.comm, MPI.DOUBLE, MPI.MAX)]
    status_ints = MPI._sizeof(MPI.Status) // ctypes.sizeof(ctypes.c_int)
    return np.array(_function_addresses(MPI) + handles + [status_ints], dtype=np.int64)


def _c_call(kinds: str):
    """Code generation of a call to the C function ``int f(...)`` at the address of the first
    argument: for each letter of ``kinds``, ``i`` takes an integer argument passed as a C int,
    ``a`` an array and an element index passed as the address of that element (the array
    itself is an argument of the call, so it is alive during it)."""
    def codegen(context, builder, sig, args):
        i32 = ir.IntType(32)
        byte_ptr = ir.IntType(8).as_pointer()
        values = []
        k = 1
        for kind in kinds:
            if kind == "a":
                ary = context.make_array(sig.args[k])(context, builder, args[k])
                index = context.cast(builder, args[k + 1], sig.args[k + 1], types.intp)
                values.append(builder.bitcast(builder.gep(ary.data, [index]), byte_ptr))
                k += 2
            else:
                values.append(context.cast(builder, args[k], sig.args[k], types.int32))
                k += 1
        fnty = ir.FunctionType(i32, [v.type for v in values])
        fn = builder.inttoptr(args[0], fnty.as_pointer())
        return builder.call(fn, values)
    return codegen


def _c_signature(kinds: str, argtys):
    """The signature ``int32(argtys)`` when ``argtys`` (the address, then the arguments) fit
    ``kinds`` (see ``_c_call``): C-contiguous arrays where an ``a`` is, integers elsewhere."""
    expect = ["i"] + [c for kind in kinds for c in (("A", "i") if kind == "a" else ("i",))]
    if len(argtys) != len(expect):
        return None
    for ty, want in zip(argtys, expect):
        ok = (isinstance(ty, types.Array) and ty.layout == "C" if want == "A"
              else isinstance(ty, types.Integer))
        if not ok:
            return None
    return types.int32(*argtys)


# int MPI_Isend(const void *buf, int count, MPI_Datatype, int dest, int tag, MPI_Comm,
#               MPI_Request *request); MPI_Irecv the same with the source for dest
_P2P = "aiiiiia"


@intrinsic
def _mpi_p2p(typingctx, fn, buf, start, count, datatype, peer, tag, comm, reqs, k):
    """MPI_Isend or MPI_Irecv (at address ``fn``) of ``count`` elements of ``buf`` from
    ``start``, its request in ``reqs[k]`` (int32)."""
    sig = _c_signature(_P2P, (fn, buf, start, count, datatype, peer, tag, comm, reqs, k))
    return sig, _c_call(_P2P)


# int MPI_Waitall(int count, MPI_Request requests[], MPI_Status statuses[])
_WAIT = "iaa"


@intrinsic
def _mpi_waitall(typingctx, fn, count, reqs, zero, statuses, zero_too):
    """MPI_Waitall (at address ``fn``) on ``reqs[:count]``, their statuses into ``statuses``."""
    return _c_signature(_WAIT, (fn, count, reqs, zero, statuses, zero_too)), _c_call(_WAIT)


# int MPI_Allreduce(const void *sendbuf, void *recvbuf, int count, MPI_Datatype, MPI_Op,
#                   MPI_Comm)
_REDUCE = "aaiiii"


@intrinsic
def _mpi_allreduce(typingctx, fn, send, zero, recv, zero_too, count, datatype, op, comm):
    """MPI_Allreduce (at address ``fn``) of ``count`` elements of ``send`` into ``recv``."""
    sig = _c_signature(_REDUCE, (fn, send, zero, recv, zero_too, count, datatype, op, comm))
    return sig, _c_call(_REDUCE)


def refresh_buffers(sides: np.ndarray, spin: bool):
    """Send and receive buffers (float64) for ``refresh_ghost_rows`` over the side table
    ``sides`` (GhostPlan.tables): 3 floats per refreshed field (position, velocity, and angular
    velocity when ``spin``) per row sent and per row received."""
    width = 9 if spin else 6
    n_send = int(sides[:, _OWN_COUNT].sum() + sides[:, _FWD_COUNT].sum()) if len(sides) else 0
    n_recv = int(sides[:, _RECV_COUNT].sum()) if len(sides) else 0
    return np.empty(n_send * width), np.empty(n_recv * width)


@njit(cache=True)
def _pack_row(buf, at, src, i, pos, vel, omega, spin):
    """Row ``src`` + ``i`` of position, velocity (and angular velocity) into buf[at:]."""
    j = src + i
    for k in range(3):
        buf[at + k] = pos[j, k]
        buf[at + 3 + k] = vel[j, k]
    if spin:
        for k in range(3):
            buf[at + 6 + k] = omega[j, k]


@njit(cache=True)
def refresh_ghost_rows(mpi, sides, stage_sides, rows, send_buf, recv_buf, n_owned, pos, vel,
                       omega):
    """The ghost refresh of a GhostPlan (``sides``, ``stage_sides``, ``rows``: its ``tables``)
    in place: per stage, for each side, the owned rows ``own`` and the ghost rows ``fwd`` of
    ``pos``, ``vel`` and, when it has rows, ``omega`` (n_local, 3) each, owned rows first, ghost
    g at row n_owned + g) go to the side's peer, and the rows received from it land at its
    ``recv_offset`` among the ghosts; messages of no rows are not sent (both ends know the
    count). ``mpi``: ``call_table`` of the decomposition's communicator; ``send_buf``,
    ``recv_buf``: ``refresh_buffers``. Returns 0, or the first non-zero MPI error code."""
    spin = omega.shape[0] > 0
    width = 9 if spin else 6
    n_req = 2 * sides.shape[0]
    reqs = np.empty(max(n_req, 1), dtype=np.int32)
    statuses = np.empty(max(n_req, 1) * mpi[_STATUS_INTS], dtype=np.int32)
    comm = mpi[_COMM]
    double = mpi[_DOUBLE]
    err = 0
    s_row = 0
    r_row = 0
    for st in range(stage_sides.shape[0] - 1):
        k = 0
        r = r_row
        for q in range(stage_sides[st], stage_sides[st + 1]):
            m = sides[q, _RECV_COUNT]
            if m > 0:
                status = _mpi_p2p(mpi[_IRECV], recv_buf, r * width, m * width, double,
                                  sides[q, _PEER], TAG_REFRESH + sides[q, _RECV_TAG], comm,
                                  reqs, k)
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
                status = _mpi_p2p(mpi[_ISEND], send_buf, s * width, (a + b) * width, double,
                                  sides[q, _PEER], TAG_REFRESH + sides[q, _SEND_TAG], comm,
                                  reqs, k)
                k += 1
                if err == 0:
                    err = status
            s += a + b
        if k > 0:
            status = _mpi_waitall(mpi[_WAITALL], k, reqs, 0, statuses, 0)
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


@njit(cache=True)
def allreduce_max(mpi, send, recv):
    """recv[:] = the elementwise maximum over the ranks of ``send`` (float64, C-contiguous, the
    same size; MPI_Allreduce with MPI_MAX, the call ``MpiComm.allreduce_into(send, recv,
    "max")`` makes) over the communicator of ``mpi`` (``call_table``). Returns the MPI error
    code (0: success)."""
    return _mpi_allreduce(mpi[_ALLREDUCE], send, 0, recv, 0, send.size, mpi[_DOUBLE],
                          mpi[_MAX], mpi[_COMM])
