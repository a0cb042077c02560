"""Typed, range-checked reading of a parsed TOML document: :class:`_Reader` raises
:class:`~pdem.scene.types.SceneError` naming the file, the key path, the value and what is
allowed; the range checks it takes and the helpers that render values in messages."""
from __future__ import annotations

import math
from typing import Any, Tuple

from pdem.scene.types import MAX_LENGTH, MAX_SEED, SceneError, Vec3

_REQUIRED = object()   # sentinel: key has no default


def _fmt(value: Any) -> str:
    """TOML-like rendering of a value for error messages."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_fmt(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{ " + ", ".join(f"{k} = {_fmt(v)}" for k, v in value.items()) + " }"
    return repr(value)


def _type_name(value: Any) -> str:
    if isinstance(value, bool):
        return "a boolean"
    if isinstance(value, int):
        return "an integer"
    if isinstance(value, float):
        return "a float"
    if isinstance(value, str):
        return "a string"
    if isinstance(value, list):
        return "an array"
    if isinstance(value, dict):
        return "a table"
    return type(value).__name__


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


# Range checks: (predicate, text appended after "must be").
def _interval(lo: float, hi: float, lo_closed: bool, hi_closed: bool):
    def ok(v):
        return (v >= lo if lo_closed else v > lo) and (v <= hi if hi_closed else v < hi)
    text = f"in {'[' if lo_closed else '('}{lo:g}, {hi:g}{']' if hi_closed else ')'}"
    return ok, text


_SEED = ((lambda v: 0 <= v <= MAX_SEED), f"in [0, {MAX_SEED}]")


def _up_to(hi: float):
    return _interval(0.0, hi, False, True)


def _count(hi: int):
    return (lambda v: 1 <= v <= hi), f"in [1, {hi}]"


class _Reader:
    """Typed, range-checked access to the parsed TOML, raising SceneError with key paths."""

    def __init__(self, file: str):
        self.file = file

    # -- errors ---------------------------------------------------------------------------
    def fail(self, path: str, message: str, value: Any = _REQUIRED) -> "SceneError":
        if value is _REQUIRED:
            return SceneError(f"{self.file}: {path}: {message}")
        return SceneError(f"{self.file}: {path} = {_fmt(value)}: {message}")

    # -- structure ------------------------------------------------------------------------
    def check_keys(self, table: dict, path: str, allowed: Tuple[str, ...], what: str = "") -> None:
        for key in table:
            if key not in allowed:
                where = f"{path}.{key}" if path else key
                section = f"in {what or '[' + path + ']'}" if path or what else "at the top level"
                raise SceneError(f"{self.file}: {where}: unknown key; allowed keys {section}: "
                                 + ", ".join(allowed))

    def table(self, parent: dict, key: str, path: str, required: bool) -> dict:
        if key not in parent:
            if required:
                raise self.fail(path, f"missing; required: a [{path}] table")
            return {}
        value = parent[key]
        if not isinstance(value, dict):
            raise self.fail(path, f"must be a table ([{path}]), not {_type_name(value)}", value)
        return value

    def table_array(self, parent: dict, key: str, required: bool) -> list:
        if key not in parent:
            if required:
                raise self.fail(key, f"missing; add at least one [[{key}]] table")
            return []
        value = parent[key]
        if not isinstance(value, list) or not all(isinstance(v, dict) for v in value):
            raise self.fail(key, f"must be an array of tables ([[{key}]]), not {_type_name(value)}",
                            value)
        if required and not value:
            raise self.fail(key, f"empty; add at least one [[{key}]] table")
        return value

    def _get(self, table: dict, key: str, path: str, default: Any, expects: str) -> Any:
        if key in table:
            return table[key]
        if default is _REQUIRED:
            raise self.fail(path, f"missing; required: {expects}")
        return default

    # -- scalars --------------------------------------------------------------------------
    def number(self, table: dict, key: str, path: str, default: Any = _REQUIRED,
               check=None, unit: str = "") -> Any:
        expects = "a number" + (f" {check[1]}" if check else "") + (f" [{unit}]" if unit else "")
        value = self._get(table, key, path, default, expects)
        if value is default and key not in table:
            return default
        if not _is_number(value):
            raise self.fail(path, f"must be {expects}, not {_type_name(value)}", value)
        try:
            value = float(value)
        except OverflowError:  # an integer beyond the float range
            value = math.inf
        if not math.isfinite(value):
            raise self.fail(path, "must be a finite number"
                            + (f" {check[1]}" if check else ""), table[key])
        if check is not None and not check[0](value):
            raise self.fail(path, f"must be {check[1]}" + (f" [{unit}]" if unit else ""),
                            table[key])
        return value

    def integer(self, table: dict, key: str, path: str, default: Any = _REQUIRED,
                check=None) -> Any:
        expects = "an integer" + (f" {check[1]}" if check else "")
        value = self._get(table, key, path, default, expects)
        if value is default and key not in table:
            return default
        if not isinstance(value, int) or isinstance(value, bool):
            raise self.fail(path, f"must be {expects}, not {_type_name(value)}", value)
        if check is not None and not check[0](value):
            raise self.fail(path, f"must be {check[1]}", value)
        return int(value)

    def boolean(self, table: dict, key: str, path: str, default: Any = _REQUIRED) -> Any:
        value = self._get(table, key, path, default, "true or false")
        if value is default and key not in table:
            return default
        if not isinstance(value, bool):
            raise self.fail(path, f"must be true or false, not {_type_name(value)}", value)
        return value

    def string(self, table: dict, key: str, path: str, default: Any = _REQUIRED) -> Any:
        value = self._get(table, key, path, default, "a string")
        if value is default and key not in table:
            return default
        if not isinstance(value, str):
            raise self.fail(path, f"must be a string, not {_type_name(value)}", value)
        return value

    def choice(self, table: dict, key: str, path: str, allowed: Tuple[str, ...],
               default: Any = _REQUIRED) -> str:
        options = ", ".join(_fmt(a) for a in allowed)
        value = self._get(table, key, path, default, f"one of {options}")
        if not isinstance(value, str):
            raise self.fail(path, f"must be one of {options}, not {_type_name(value)}", value)
        if value not in allowed:
            raise self.fail(path, f"unknown value; allowed: {options}", value)
        return value

    # -- vectors --------------------------------------------------------------------------
    def _as_vec3(self, value: Any, path: str, shown: Any, limit: float = MAX_LENGTH,
                 unit: str = "m") -> Vec3:
        if (not isinstance(value, list) or len(value) != 3
                or not all(_is_number(v) for v in value)):
            if isinstance(value, list) and all(_is_number(v) for v in value):
                why = f"must be 3 numbers [x, y, z], got {len(value)}"
            else:
                why = "must be an array of 3 numbers [x, y, z]"
            raise self.fail(path, why, shown)
        try:
            vec = tuple(float(v) for v in value)
        except OverflowError:  # an integer beyond the float range
            vec = (math.inf,)
        if not all(math.isfinite(v) and abs(v) <= limit for v in vec):
            raise self.fail(path, f"must hold finite numbers in [-{limit:g}, {limit:g}] [{unit}]",
                            shown)
        return vec  # type: ignore[return-value]

    def vec3(self, table: dict, key: str, path: str, default: Any = _REQUIRED,
             limit: float = MAX_LENGTH, unit: str = "m") -> Any:
        value = self._get(table, key, path, default, "an array of 3 numbers [x, y, z]")
        if value is default and key not in table:
            return default
        return self._as_vec3(value, path, value, limit, unit)

    def vec3_list(self, table: dict, key: str, path: str, default: Any = _REQUIRED,
                  limit: float = MAX_LENGTH, unit: str = "m") -> Any:
        expects = "a non-empty array of 3-vectors [[x, y, z], ...]"
        value = self._get(table, key, path, default, expects)
        if value is default and key not in table:
            return default
        if not isinstance(value, list) or not value:
            raise self.fail(path, f"must be {expects}", value)
        return tuple(self._as_vec3(v, f"{path}[{i}]", v, limit, unit) for i, v in enumerate(value))
