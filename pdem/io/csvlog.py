"""CSV diagnostics log: one header line, one flushed row per diagnostics step, exact float round-trip.

Floats are written with :func:`repr` (shortest string that round-trips
exactly: ``float(text) == value`` bit for bit, including ``nan``/``inf``),
integers as integers, so a log re-read with :func:`read_diagnostics` gives
back exactly the values written.
"""

from __future__ import annotations

import csv
import io
import math
import numbers
import os
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from pdem.io._common import Writer, atomic_write_text

__all__ = ["DiagnosticsLog", "read_diagnostics", "format_value"]


def format_value(x) -> str:
    """Format one cell: ints as ints, floats with repr (exact round-trip), None as empty, str as is."""
    if x is None:
        return ""
    if isinstance(x, (bool, np.bool_)):
        return str(int(x))
    if isinstance(x, numbers.Integral):
        return str(int(x))
    if isinstance(x, numbers.Real):
        return repr(float(x))
    if isinstance(x, str):
        return x
    if isinstance(x, np.ndarray) and x.ndim == 0:
        return format_value(x.item())
    raise TypeError(f"cannot write value of type {type(x).__name__} to the diagnostics log")


def _row_step(row: list[str], step_idx: int) -> float:
    try:
        return float(row[step_idx])
    except (ValueError, IndexError):
        return math.nan


class DiagnosticsLog(Writer):
    """Append-only CSV log with a fixed set of columns, flushed after every row.

    Parameters
    ----------
    path : Path
        CSV file; parent directories are created.
    columns : list[str]
        Column names, written once as the header line.
    append : bool
        ``False`` (default): start a fresh file (an existing one is replaced).
        ``True``: restart mode; keep an existing file (its header must equal
        ``columns``, else ValueError) and append to it. A missing file is
        created as in fresh mode.
    restart_step : int or None
        With ``append=True``: drop existing rows whose ``step`` column is
        greater than ``restart_step`` (requires a column named ``step``), and
        rows that are incomplete (e.g. a last line cut by a crash). The
        truncated file is rewritten atomically before appending.
    """

    def __init__(self, path: Path, columns: list[str], append: bool = False, restart_step: int | None = None):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.columns = [str(c) for c in columns]
        if len(set(self.columns)) != len(self.columns):
            raise ValueError("duplicate column names")
        self._index = {c: i for i, c in enumerate(self.columns)}
        if append and self.path.exists() and self.path.stat().st_size > 0:
            self._truncate_existing(restart_step)
        else:
            buf = io.StringIO()
            csv.writer(buf, lineterminator="\n").writerow(self.columns)
            atomic_write_text(self.path, buf.getvalue())
        self._fh = open(self.path, "a", newline="", encoding="utf-8")
        self._writer = csv.writer(self._fh, lineterminator="\n")

    def _truncate_existing(self, restart_step: int | None) -> None:
        with open(self.path, newline="", encoding="utf-8") as fh:
            text = fh.read()
        rows = list(csv.reader(io.StringIO(text)))
        if not rows or rows[0] != self.columns:
            raise ValueError(
                f"existing log {self.path} has header {rows[0] if rows else []}, expected {self.columns}"
            )
        body = [r for r in rows[1:] if len(r) == len(self.columns)]
        if not text.endswith("\n") and body and rows[-1] is body[-1]:
            body.pop()  # last line was cut mid-write
        if restart_step is not None:
            if "step" not in self._index:
                raise ValueError("restart_step needs a 'step' column")
            si = self._index["step"]
            body = [r for r in body if not _row_step(r, si) > restart_step]
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(self.columns)
        w.writerows(body)
        atomic_write_text(self.path, buf.getvalue())

    def write_row(self, row: Mapping[str, object] | Sequence[object]) -> None:
        """Append one row and flush it to the OS.

        ``row`` is either a mapping column -> value (missing columns are left
        empty; unknown keys raise KeyError) or a sequence with one value per
        column in ``columns`` order.
        """
        if isinstance(row, Mapping):
            unknown = set(row) - set(self._index)
            if unknown:
                raise KeyError(f"unknown diagnostics columns: {sorted(unknown)}")
            cells = [format_value(row.get(c)) for c in self.columns]
        else:
            vals = list(row)
            if len(vals) != len(self.columns):
                raise ValueError(f"row has {len(vals)} values, expected {len(self.columns)}")
            cells = [format_value(v) for v in vals]
        self._writer.writerow(cells)
        self._fh.flush()

    def flush(self, fsync: bool = False) -> None:
        """Flush buffered output (rows are already flushed); ``fsync=True`` also syncs to disk."""
        self._fh.flush()
        if fsync:
            os.fsync(self._fh.fileno())

    def close(self) -> None:
        """Close the file (idempotent)."""
        if not self._fh.closed:
            self._fh.close()


def read_diagnostics(path: Path) -> dict[str, np.ndarray]:
    """Read a diagnostics CSV into ``{column: float64 array}`` (empty cells become NaN).

    Incomplete rows (wrong number of fields, e.g. a line being written) are
    skipped. Integers are exact as long as they fit in float64 (|x| < 2**53).
    """
    with open(path, newline="", encoding="utf-8") as fh:
        rows = list(csv.reader(fh))
    if not rows:
        return {}
    header, body = rows[0], [r for r in rows[1:] if len(r) == len(rows[0])]
    out = {}
    for j, name in enumerate(header):
        out[name] = np.array([float(r[j]) if r[j] != "" else math.nan for r in body], dtype=np.float64)
    return out
