"""Small helpers shared by the pdem output writers (atomic writes, the writers' context-manager
base, field checks)."""

from __future__ import annotations

import os
import tempfile
from contextlib import contextmanager
from pathlib import Path

import numpy as np


@contextmanager
def atomic_replace(path: Path, fsync: bool = False):
    """Write ``path`` atomically: yield a temporary path (str) for the caller to write.

    The temporary file is created empty in the same directory as ``path`` (so that the rename
    stays on one file system). When the ``with`` body ends normally it is, with ``fsync=True``
    first synced to disk, moved over ``path`` with :func:`os.replace`, so a reader (e.g. ParaView
    polling an index file) sees either the old or the new file, never a partially written one.
    If the body or the rename raises, the temporary file is removed and the exception propagates.
    """
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix="." + path.name + ".", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        yield tmp
        if fsync:
            with open(tmp, "rb") as fh:
                os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


def atomic_write_text(path: Path, text: str) -> None:
    """Write ``text`` (UTF-8, ``\\n`` line ends) to ``path`` atomically and synced to disk
    (:func:`atomic_replace`)."""
    with atomic_replace(path, fsync=True) as tmp:
        with open(tmp, "w", encoding="utf-8", newline="\n") as fh:
            fh.write(text)


class Writer:
    """Context-manager protocol of the output writers: ``with Writer(...) as w:`` calls
    :meth:`close` on leaving, exception or not, and never suppresses the exception."""

    def close(self) -> None:
        """No-op: a writer that closes its files after every frame holds nothing open."""

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


def check_fields(fields: dict) -> tuple[int, dict[str, np.ndarray]]:
    """Validate a particle field dictionary and return ``(n, arrays)``.

    ``fields`` must contain ``"position"`` of shape (n, 3); every other entry
    must have first dimension n (shape (n,) or (n, k)). Arrays are converted
    with :func:`numpy.ascontiguousarray`; boolean arrays become uint8.
    ``"position"`` is returned first, the others keep their given order.
    """
    if "position" not in fields:
        raise KeyError("fields must contain 'position' (n, 3)")
    out: dict[str, np.ndarray] = {}
    pos = np.ascontiguousarray(fields["position"])
    if pos.ndim != 2 or pos.shape[1] != 3:
        raise ValueError(f"'position' must have shape (n, 3), got {pos.shape}")
    if not np.issubdtype(pos.dtype, np.floating):
        pos = pos.astype(np.float64)
    n = pos.shape[0]
    out["position"] = pos
    for name, arr in fields.items():
        if name == "position":
            continue
        if not name or "/" in name or not name.isprintable():
            raise ValueError(f"invalid field name {name!r}")
        a = np.ascontiguousarray(arr)
        if a.dtype == np.bool_:
            a = a.astype(np.uint8)
        if a.dtype.kind not in "fiu":
            raise TypeError(f"field {name!r} has unsupported dtype {a.dtype}")
        if a.ndim not in (1, 2) or a.shape[0] != n:
            raise ValueError(
                f"field {name!r} must have shape ({n},) or ({n}, k), got {a.shape}"
            )
        out[name] = a
    return n, out


def open_h5(path, mode: str = "r"):
    """Open an HDF5 file with file locking disabled where the HDF5 build supports it."""
    import h5py

    try:
        return h5py.File(path, mode, locking=False)
    except (TypeError, ValueError):  # old h5py / HDF5 without the locking option
        return h5py.File(path, mode)
