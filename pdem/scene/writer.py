"""The one TOML writer of pdem: a scene document (nested dicts and lists) to TOML text.

It covers the subset scene files use: top-level tables, nested tables (``[materials.alumina]``),
arrays of tables (``[[walls]]``), inline tables (``region = { lo = [...], hi = [...] }``),
strings, booleans, integers, floats and arrays of them. Floats are written with ``repr``, which
round-trips every IEEE double exactly, so a scene written and read back is the same scene.
"""
from __future__ import annotations

import numbers

__all__ = ["toml_value", "dump_toml"]


def toml_value(v) -> str:
    """One TOML value: bool, str, int, float (``repr``, exact), list/tuple, dict (inline table)."""
    if isinstance(v, bool) or type(v).__name__ == "bool_":   # before Integral: bool is an int
        return "true" if v else "false"
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    # numpy scalars too: repr(np.float64(x)) is not TOML, repr(float(x)) is (and exact)
    if isinstance(v, numbers.Integral):
        return str(int(v))
    if isinstance(v, numbers.Real):
        return repr(float(v))
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{k} = {toml_value(x)}" for k, x in v.items()) + " }"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def dump_toml(doc: dict) -> str:
    """TOML text of ``doc``: top-level scalars first, then every table (its sub-tables after
    its own keys) and every array of tables, in the document's order."""
    lines = []

    def section(prefix, table):
        lines.append(f"[{prefix}]")
        for k, v in table.items():
            if not isinstance(v, dict):
                lines.append(f"{k} = {toml_value(v)}")
        lines.append("")
        for k, v in table.items():
            if isinstance(v, dict):
                section(f"{prefix}.{k}", v)

    for key, val in doc.items():
        if not isinstance(val, (dict, list)):
            lines.insert(0, f"{key} = {toml_value(val)}")
    for key, val in doc.items():
        if isinstance(val, dict):
            section(key, val)
        elif isinstance(val, list) and val and all(isinstance(x, dict) for x in val):
            for entry in val:
                lines.append(f"[[{key}]]")
                lines.extend(f"{k} = {toml_value(x)}" for k, x in entry.items())
                lines.append("")
    return "\n".join(lines)
