"""Thin communicator wrappers: a one-rank ``SelfComm`` and an mpi4py-backed ``MpiComm``.

Both classes expose the same small API used by the decomposition code:

* collectives on Python scalars / objects (``allreduce``, ``allgather``,
  ``gather``, ``bcast``, ``barrier``, ``maxloc``) -- these may pickle and are
  meant for setup, diagnostics and per-step scalars;
* buffer collectives on numpy arrays (``allreduce_array``, ``alltoallv``);
* point-to-point neighbour exchanges on contiguous numpy buffers
  (``exchange`` when the receiver does not know the message size,
  ``exchange_into`` when it does), and routed ones (``exchange_routes``,
  ``persistent_routes``) whose messages are told apart by tag, so that two
  may go to the same peer or a rank may send to itself (periodic ghosts).  These use the upper-case mpi4py buffer
  methods (Isend / Mprobe+Mrecv / Irecv / Waitall): exactly one message per
  peer per call and no pickling.

mpi4py is imported lazily, only when an ``MpiComm`` is created, so ``import
decomposition`` works on machines without MPI. Which of the two a job gets is
decided by :func:`decomposition.launch.world_comm`.
"""

from __future__ import annotations

import sys
from typing import Any

import numpy as np


__all__ = ["SelfComm", "MpiComm", "compiled_kernels"]

_OPS = ("sum", "max", "min")



def _check_op(op: str) -> str:
    if op not in _OPS:
        raise ValueError(f"unknown reduction op {op!r}; expected one of {_OPS}")
    return op


def _peers_sorted(peers) -> list[int]:
    return sorted(int(p) for p in peers)


def _as_bytes(a: np.ndarray) -> np.ndarray:
    """The bytes of ``a`` as a flat uint8 array (a view when ``a`` is already C-contiguous)."""
    return np.ascontiguousarray(a).reshape(-1).view(np.uint8)


def _check_same_peers(what: str, sends: dict, recvs: dict) -> None:
    if set(sends) != set(recvs):
        raise ValueError(f"{what} needs the same peers in sends and recvs")


class SelfComm:
    """Communicator of a single rank; needs no MPI.

    ``rank == 0`` and ``size == 1``.  Reductions are identities, gathers return
    one-element lists, and the point-to-point exchanges accept only rank 0 as a
    peer (a self-send, which returns a copy).
    """

    rank = 0
    size = 1

    def __repr__(self) -> str:
        return "SelfComm(rank=0, size=1)"

    # -- object collectives ---------------------------------------------------
    def allreduce(self, value, op: str = "sum"):
        """Reduce a Python scalar over all ranks; for one rank returns ``value``."""
        _check_op(op)
        return value

    def allreduce_array(self, arr: np.ndarray, op: str = "sum") -> np.ndarray:
        """Elementwise reduction of a numpy array over ranks; returns a new array."""
        _check_op(op)
        return np.array(arr, copy=True)

    def allreduce_into(self, send: np.ndarray, recv: np.ndarray, op: str = "sum") -> None:
        """Elementwise reduction of float64 ``send`` into the preallocated ``recv`` (same shape,
        C-contiguous): the allocation-free form for a reduction made every step."""
        _check_op(op)
        recv[...] = send

    def allgather(self, obj) -> list:
        """Gather one object from every rank onto every rank (list indexed by rank)."""
        return [obj]

    def gather(self, obj, root: int = 0) -> list | None:
        """Gather one object from every rank onto ``root``; other ranks get ``None``."""
        if root != 0:
            raise ValueError(f"root {root} out of range for size 1")
        return [obj]

    def bcast(self, obj, root: int = 0):
        """Broadcast ``obj`` from ``root``; returns the root's object on every rank."""
        if root != 0:
            raise ValueError(f"root {root} out of range for size 1")
        return obj

    def barrier(self) -> None:
        """Synchronise all ranks (no-op for one rank)."""

    def abort(self, code: int = 1):
        """Abort the whole job; for SelfComm raises ``SystemExit(code)``."""
        raise SystemExit(code)

    def maxloc(self, value, payload) -> tuple[Any, Any]:
        """Return (global max of ``value``, ``payload`` of the rank holding it; ties -> lowest rank)."""
        return value, payload

    # -- buffer operations ----------------------------------------------------
    def alltoallv(self, sendbuf: np.ndarray, sendcounts) -> tuple[np.ndarray, np.ndarray]:
        """Personalised all-to-all of bytes.

        ``sendbuf`` is a 1-D uint8 array holding the messages for ranks
        0..size-1 back to back, ``sendcounts[r]`` bytes for rank ``r``.
        Returns ``(recvbuf, recvcounts)`` with the same layout by source rank.
        """
        sendcounts = np.asarray(sendcounts, dtype=np.int64).reshape(1)
        buf = np.ascontiguousarray(sendbuf, dtype=np.uint8).reshape(-1)
        return buf[: int(sendcounts[0])].copy(), sendcounts.copy()

    def exchange(
        self,
        sends: dict[int, np.ndarray],
        recv_dtype=np.uint8,
        recv_trailing_shape: tuple[int, ...] = (),
        tag: int = 11,
    ) -> dict[int, np.ndarray]:
        """Send one array to each peer and receive one array of unknown length from each.

        The set of peers must be symmetric (every rank I send to also sends to
        me).  Received arrays have dtype ``recv_dtype`` and shape
        ``(m, *recv_trailing_shape)``.  For SelfComm the only legal peer is 0.
        """
        peers = _peers_sorted(sends)
        raws = self.exchange_routes([(p, 0, sends[p]) for p in peers], [(p, 0) for p in peers])
        return {p: _bytes_to_array(r, recv_dtype, recv_trailing_shape) for p, r in zip(peers, raws)}

    def exchange_into(
        self, sends: dict[int, np.ndarray], recvs: dict[int, np.ndarray], tag: int = 12
    ) -> None:
        """Exchange with peers whose message sizes are known; receive into preallocated buffers.

        ``sends[p]`` and ``recvs[p]`` must be C-contiguous; ``recvs[p]`` must
        have exactly the byte size of the message that ``p`` sends.
        """
        _check_same_peers("exchange_into", sends, recvs)
        for p in sends:
            if p != 0:
                raise ValueError(f"SelfComm cannot exchange with rank {p}")
            src = _as_bytes(sends[p])
            dst = recvs[p].reshape(-1).view(np.uint8)
            dst[...] = src

    def persistent_exchange(
        self, sends: dict[int, np.ndarray], recvs: dict[int, np.ndarray], tag: int = 13
    ) -> "PersistentExchange":
        """A reusable ``exchange_into`` over fixed buffers (see MpiComm.persistent_exchange)."""
        return PersistentExchange(lambda: self.exchange_into(sends, recvs, tag), lambda: None)

    # -- routed messages (several per peer, told apart by tag) ---------------------
    def exchange_routes(self, sends: list, recvs: list, tag: int = 14) -> list:
        """Messages of unknown length told apart by tag: ``sends`` = [(dest, offset, array)],
        ``recvs`` = [(source, offset)] (see MpiComm.exchange_routes); every peer is rank 0,
        each receive a copy of the send of its offset. Returns uint8 arrays in recvs order."""
        return [_as_bytes(a).copy() for a in _self_routes(sends, recvs)]

    def persistent_routes(self, sends: list, recvs: list, tag: int = 15) -> "PersistentExchange":
        """A reusable routed exchange over fixed buffers (see MpiComm.persistent_routes)."""
        pairs = [(_as_bytes(a), r[2].reshape(-1).view(np.uint8))
                 for a, r in zip(_self_routes(sends, recvs), recvs)]

        def run():
            for src, dst in pairs:
                dst[...] = src

        return PersistentExchange(run, lambda: None)


def compiled_kernels(comm):
    """The module of compiled exchanges (:mod:`decomposition.compiled`) when its kernels can
    stand for ``comm``'s: an MpiComm of several ranks over an intracommunicator of an MPI
    library with C int handles (MPICH); else None (then every exchange goes through ``comm``).
    Imports nothing for a SelfComm."""
    if not isinstance(comm, MpiComm) or comm.size < 2:
        return None
    try:
        from . import compiled
    except ImportError:
        return None
    return compiled if compiled.serves(comm.comm) else None


def _self_routes(sends: list, recvs: list) -> list:
    """The send array each routed receive of a SelfComm gets (matched by tag offset)."""
    by_offset = {}
    for dest, off, arr in sends:
        if dest != 0 or off in by_offset:
            raise ValueError(f"SelfComm cannot send to rank {dest} with tag offset {off}")
        by_offset[off] = arr
    if any(r[0] != 0 for r in recvs):
        raise ValueError(f"SelfComm cannot receive from {[r[0] for r in recvs]}")
    return [by_offset[r[1]] for r in recvs]


class PersistentExchange:
    """A prepared exchange: ``run()`` performs it (collectively with the peers), ``close()``
    releases what it holds (MPI persistent requests)."""

    def __init__(self, run, close):
        self.run = run
        self._close = close

    def close(self) -> None:
        self._close()
        self.run = _closed_exchange


def _closed_exchange():
    raise RuntimeError("this persistent exchange was closed")


def _bytes_to_array(raw: np.ndarray, dtype, trailing) -> np.ndarray:
    dtype = np.dtype(dtype)
    trailing = tuple(int(t) for t in trailing)
    row_bytes = dtype.itemsize * int(np.prod(trailing, dtype=np.int64))
    if row_bytes == 0:
        return np.empty((0, *trailing), dtype=dtype)
    if raw.nbytes % row_bytes:
        raise ValueError(f"received {raw.nbytes} bytes, not a multiple of row size {row_bytes}")
    return raw.view(dtype).reshape(raw.nbytes // row_bytes, *trailing)


class MpiComm:
    """Communicator over an mpi4py ``Comm`` (``MPI.COMM_WORLD`` by default).

    Object collectives use the lower-case (pickling) mpi4py methods; arrays use
    the upper-case buffer methods.
    """

    def __init__(self, comm=None):
        from mpi4py import MPI  # lazy: only when an MpiComm is really wanted

        self._MPI = MPI
        self.comm = MPI.COMM_WORLD if comm is None else comm
        self.rank = self.comm.Get_rank()
        self.size = self.comm.Get_size()
        self._mpi_ops = {"sum": MPI.SUM, "max": MPI.MAX, "min": MPI.MIN}

    def __repr__(self) -> str:
        return f"MpiComm(rank={self.rank}, size={self.size})"

    # -- object collectives ---------------------------------------------------
    def allreduce(self, value, op: str = "sum"):
        """Reduce a Python scalar over all ranks (pickling; not for large data)."""
        return self.comm.allreduce(value, op=self._mpi_ops[_check_op(op)])

    def allreduce_array(self, arr: np.ndarray, op: str = "sum") -> np.ndarray:
        """Elementwise reduction of a numpy array over ranks via ``Allreduce``; returns a new array."""
        mop = self._mpi_ops[_check_op(op)]
        a = np.asarray(arr)
        is_bool = a.dtype == np.bool_
        send = np.ascontiguousarray(a.astype(np.int64) if is_bool else a)
        recv = np.empty_like(send)
        self.comm.Allreduce(send, recv, op=mop)
        return recv.astype(np.bool_) if is_bool else recv

    def allreduce_into(self, send: np.ndarray, recv: np.ndarray, op: str = "sum") -> None:
        """Elementwise reduction of float64 ``send`` into the preallocated ``recv`` (same shape,
        C-contiguous): the allocation-free form for a reduction made every step."""
        self.comm.Allreduce(send, recv, op=self._mpi_ops[_check_op(op)])

    def allgather(self, obj) -> list:
        """Gather one object from every rank onto every rank (list indexed by rank)."""
        return self.comm.allgather(obj)

    def gather(self, obj, root: int = 0) -> list | None:
        """Gather one object from every rank onto ``root``; other ranks get ``None``."""
        return self.comm.gather(obj, root=root)

    def bcast(self, obj, root: int = 0):
        """Broadcast ``obj`` from ``root``; returns the root's object on every rank."""
        return self.comm.bcast(obj, root=root)

    def barrier(self) -> None:
        """Synchronise all ranks."""
        self.comm.Barrier()

    def abort(self, code: int = 1):
        """Abort the whole MPI job with exit code ``code`` (does not return)."""
        sys.stdout.flush()
        sys.stderr.flush()
        self.comm.Abort(int(code))

    def maxloc(self, value, payload) -> tuple[Any, Any]:
        """Return (global max of ``value``, ``payload`` of the rank holding it; ties -> lowest rank)."""
        values = self.comm.allgather(value)
        best = 0
        for r in range(1, len(values)):
            if values[r] > values[best]:
                best = r
        return values[best], self.comm.bcast(payload if self.rank == best else None, root=best)

    # -- buffer operations ----------------------------------------------------
    def alltoallv(self, sendbuf: np.ndarray, sendcounts) -> tuple[np.ndarray, np.ndarray]:
        """Personalised all-to-all of bytes (``Alltoall`` of counts, then ``Alltoallv``).

        ``sendbuf`` is a 1-D uint8 array with the messages for ranks 0..size-1
        back to back (``sendcounts[r]`` bytes for rank ``r``).  Returns
        ``(recvbuf, recvcounts)`` laid out by source rank.
        """
        MPI = self._MPI
        sendcounts = np.ascontiguousarray(sendcounts, dtype=np.int64)
        if sendcounts.shape != (self.size,):
            raise ValueError(f"sendcounts must have shape ({self.size},)")
        recvcounts = np.empty(self.size, dtype=np.int64)
        self.comm.Alltoall(sendcounts, recvcounts)
        sdispl = np.zeros(self.size, dtype=np.int64)
        np.cumsum(sendcounts[:-1], out=sdispl[1:])
        rdispl = np.zeros(self.size, dtype=np.int64)
        np.cumsum(recvcounts[:-1], out=rdispl[1:])
        sendbuf = np.ascontiguousarray(sendbuf, dtype=np.uint8).reshape(-1)
        recvbuf = np.empty(int(recvcounts.sum()), dtype=np.uint8)
        self.comm.Alltoallv(
            [sendbuf, (sendcounts, sdispl), MPI.BYTE],
            [recvbuf, (recvcounts, rdispl), MPI.BYTE],
        )
        return recvbuf, recvcounts

    def exchange(
        self,
        sends: dict[int, np.ndarray],
        recv_dtype=np.uint8,
        recv_trailing_shape: tuple[int, ...] = (),
        tag: int = 11,
    ) -> dict[int, np.ndarray]:
        """Send one array to each peer and receive one array of unknown length from each.

        One message per peer: all sends are posted with ``Isend``; each
        incoming message is matched with ``Mprobe`` (its byte count sizes the
        receive buffer) and received with ``Mrecv``.  The peer set must be
        symmetric.  Received arrays have dtype ``recv_dtype`` and shape
        ``(m, *recv_trailing_shape)``.
        """
        peers = _peers_sorted(sends)
        raws = self.exchange_routes([(p, 0, sends[p]) for p in peers], [(p, 0) for p in peers],
                                    tag)
        return {p: _bytes_to_array(r, recv_dtype, recv_trailing_shape) for p, r in zip(peers, raws)}

    def exchange_into(
        self, sends: dict[int, np.ndarray], recvs: dict[int, np.ndarray], tag: int = 12
    ) -> None:
        """Exchange with peers whose message sizes are known; receive into preallocated buffers.

        ``Irecv`` into each ``recvs[p]``, ``Isend`` of each ``sends[p]``, one
        ``Waitall``: one message per peer, no allocation.  Buffers must be
        C-contiguous.
        """
        MPI = self._MPI
        _check_same_peers("exchange_into", sends, recvs)
        reqs = []
        for p in recvs:
            reqs.append(self.comm.Irecv([recvs[p], MPI.BYTE], source=p, tag=tag))
        for p in sends:
            reqs.append(self.comm.Isend([sends[p], MPI.BYTE], dest=p, tag=tag))
        MPI.Request.Waitall(reqs)

    def persistent_exchange(
        self, sends: dict[int, np.ndarray], recvs: dict[int, np.ndarray], tag: int = 13
    ) -> "PersistentExchange":
        """``exchange_into`` over fixed buffers as MPI persistent requests (``Recv_init`` /
        ``Send_init``, then ``Startall`` + ``Waitall`` per call): the per-step ghost refresh
        skips building the requests each time. ``close()`` frees them."""
        _check_same_peers("persistent_exchange", sends, recvs)
        return self.persistent_routes([(p, 0, sends[p]) for p in sends],
                                      [(p, 0, recvs[p]) for p in recvs], tag)

    def exchange_routes(self, sends: list, recvs: list, tag: int = 14) -> list:
        """Messages of unknown length told apart by tag, so that two may go to the same peer
        (or to this rank itself): ``sends`` = [(dest, offset, array)], ``recvs`` = [(source,
        offset)], message (dest, offset) with tag ``tag + offset``. ``Isend`` of each send,
        ``Mprobe`` + ``Mrecv`` of each receive, ``Waitall``. Returns the received bytes (uint8
        arrays) in ``recvs`` order."""
        MPI = self._MPI
        bufs = [(int(d), int(off), _as_bytes(a)) for d, off, a in sends]
        reqs = [self.comm.Isend([b, MPI.BYTE], dest=d, tag=tag + off) for d, off, b in bufs]
        out = []
        status = MPI.Status()
        for src, off in recvs:
            msg = self.comm.Mprobe(source=int(src), tag=tag + int(off), status=status)
            raw = np.empty(status.Get_count(MPI.BYTE), dtype=np.uint8)
            msg.Recv([raw, MPI.BYTE])
            out.append(raw)
        MPI.Request.Waitall(reqs)
        return out

    def persistent_routes(self, sends: list, recvs: list, tag: int = 15) -> "PersistentExchange":
        """A routed exchange over fixed buffers as MPI persistent requests: ``sends`` = [(dest,
        offset, buf)], ``recvs`` = [(source, offset, buf)] (C-contiguous, each receive buffer
        of exactly its message's size), tag ``tag + offset``; ``run()`` starts and completes
        them all, ``close()`` frees them."""
        MPI = self._MPI
        reqs = [self.comm.Recv_init([b, MPI.BYTE], source=int(s), tag=tag + int(off))
                for s, off, b in recvs]
        reqs += [self.comm.Send_init([b, MPI.BYTE], dest=int(d), tag=tag + int(off))
                 for d, off, b in sends]

        def run():
            MPI.Prequest.Startall(reqs)
            MPI.Request.Waitall(reqs)

        def close():
            for r in reqs:
                if r != MPI.REQUEST_NULL:
                    r.Free()
            reqs.clear()

        return PersistentExchange(run, close)
