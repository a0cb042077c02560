"""``--set KEY=VALUE``: changes to a scene's TOML document before it is validated.

``apply_overrides(doc, sets, source)`` returns a copy of the parsed TOML document ``doc`` with
every ``KEY=VALUE`` of ``sets`` applied in order. ``KEY`` is a dotted path: table keys by name
(``simulation.dt``, ``materials.alumina.density``), entries of arrays (of tables or of numbers)
by zero-based index (``interactions.0.friction``, ``simulation.gravity.2``). ``VALUE`` is a TOML
value (``2e-6``, ``true``, ``"linear"``, ``[0, 0, -9.81]``, ``{ lo = [0, 0, 0], hi = [1, 1, 1] }``).
A missing table key is created (the parser then checks it as it checks a file); a missing
table on the way is created when the format has it; an index past the end of an array, a key
the format does not have, or a path through a value that is not a table or an array is a
:class:`~pdem.scene.types.SceneError` naming the ``--set`` item.
"""
from __future__ import annotations

import copy

try:  # Python >= 3.11
    import tomllib
except ModuleNotFoundError:  # pragma: no cover - Python 3.10
    import tomli as tomllib  # type: ignore[no-redef]

from pdem.scene.reader import _fmt
from pdem.scene.types import SceneError

__all__ = ["apply_overrides", "split_override"]

# The tables of the format and the arrays of tables, by top-level key: a --set may create a
# missing table ([contact], [neighbor], ...) but not invent a top-level key.
TOP_TABLES = ("simulation", "domain", "contact", "materials", "output", "neighbor",
              "decomposition", "stability")
TOP_ARRAYS = ("interactions", "walls", "particles", "inlets")


def split_override(item: str, source: str) -> tuple:
    """``"KEY=VALUE"`` -> (``["KEY", "parts"]``, parsed TOML value)."""
    key, sep, text = item.partition("=")
    key = key.strip()
    if not sep or not key:
        raise SceneError(f"{source}: --set {item}: must be KEY=VALUE, e.g. --set simulation.dt=2e-6")
    parts = key.split(".")
    if any(not p.strip() for p in parts):
        raise SceneError(f"{source}: --set {item}: {key!r} is not a dotted key path "
                         "(e.g. interactions.0.friction)")
    try:
        value = tomllib.loads(f"v = {text.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        raise SceneError(f"{source}: --set {item}: {text.strip()!r} is not a TOML value (a "
                         "number, true/false, a quoted string such as \"linear\", an array "
                         "or an inline table)") from None
    return [p.strip() for p in parts], value


def _index(part: str, array: list, where: str, item: str, source: str) -> int:
    if not part.isdigit():
        raise SceneError(f"{source}: --set {item}: {where} is an array; {part!r} must be a "
                         f"zero-based index in [0, {len(array) - 1}]" if array else
                         f"{source}: --set {item}: {where} is an empty array")
    i = int(part)
    if i >= len(array):
        raise SceneError(f"{source}: --set {item}: {where}.{part}: no such entry; {where} has "
                         f"{len(array)} entr{'y' if len(array) == 1 else 'ies'} "
                         + (f"(indices 0 to {len(array) - 1})" if array else ""))
    return i


def apply_overrides(doc: dict, sets, source: str = "<string>") -> dict:
    """A copy of TOML document ``doc`` with every ``"KEY=VALUE"`` of ``sets`` applied in order."""
    doc = copy.deepcopy(doc)
    for item in sets:
        parts, value = split_override(item, source)
        head = parts[0]
        if head not in TOP_TABLES + TOP_ARRAYS:
            raise SceneError(f"{source}: --set {item}: {head!r} is not a section of the scene "
                             "format; sections: " + ", ".join(TOP_TABLES + TOP_ARRAYS))
        node = doc
        where = ""
        for k, part in enumerate(parts):
            last = k == len(parts) - 1
            here = f"{where}.{part}" if where else part
            if isinstance(node, dict):
                if last:
                    node[part] = value
                    break
                if part not in node:
                    if k == 0 and head in TOP_ARRAYS:
                        raise SceneError(f"{source}: --set {item}: the scene has no "
                                         f"[[{head}]] entries to change")
                    node[part] = {}
                node = node[part]
            elif isinstance(node, list):
                i = _index(part, node, where, item, source)
                if last:
                    node[i] = value
                    break
                node = node[i]
            else:
                raise SceneError(f"{source}: --set {item}: {where} = {_fmt(node)} is a value, "
                                 f"not a table or an array; {here} does not exist")
            where = here
    return doc
