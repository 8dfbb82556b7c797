"""Validation of robot-file tables: every error names the key and the value."""

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any


class RobotFileError(ValueError):
    """A robot file that cannot describe a robot. The message is one line that names
    the file, the key and the offending value."""


@dataclass(frozen=True)
class Key:
    """One key of a table: its kind, whether it is required, a default, a check.

    `kind` is one of "number", "integer", "string", "bool", "vector3", "vector",
    "matrix3", "table", "tables" (array of tables).
    """

    kind: str
    required: bool = False
    default: Any = None
    check: Callable[[Any], str | None] | None = None  # returns an error text or None
    choices: tuple[str, ...] | None = None


def positive(x):
    return None if x > 0 else "must be positive"


def non_negative(x):
    return None if x >= 0 else "must be non-negative"


def _is_number(x):
    return isinstance(x, int | float) and not isinstance(x, bool)


def _finite(x):
    return math.isfinite(x)


def _where(source, table, key):
    prefix = f"{source}: " if source else ""
    return f"{prefix}[{table}] {key}" if table else f"{prefix}{key}"


def check_table(
    data: Any, spec: Mapping[str, Key], *, table: str, source: str
) -> dict[str, Any]:
    """Validate `data` (a parsed TOML table) against `spec`; return it with defaults
    filled in. Raises [`RobotFileError`][] for unknown, missing or malformed keys."""
    if not isinstance(data, Mapping):
        raise RobotFileError(
            f"{source}: [{table}] must be a table, got {type(data).__name__} {data!r}"
        )
    for key in data:
        if key not in spec:
            allowed = ", ".join(sorted(spec))
            raise RobotFileError(
                f"{_where(source, table, key)}: unknown key (allowed: {allowed})"
            )
    out: dict[str, Any] = {}
    for key, k in spec.items():
        if key not in data:
            if k.required:
                raise RobotFileError(f"{_where(source, table, key)}: missing required key")
            out[key] = k.default
            continue
        value = data[key]
        out[key] = _check_value(value, k, _where(source, table, key))
    return out


def _bad(where, value, why):
    return RobotFileError(f"{where} = {value!r}: {why}")


def _check_value(value, k: Key, where):
    kind = k.kind
    if kind == "number":
        if not _is_number(value):
            raise _bad(where, value, "must be a number")
        value = float(value)
        if not _finite(value):
            raise _bad(where, value, "must be finite")
    elif kind == "integer":
        if not isinstance(value, int) or isinstance(value, bool):
            raise _bad(where, value, "must be an integer")
    elif kind == "string":
        if not isinstance(value, str):
            raise _bad(where, value, "must be a string")
        if k.choices is not None and value not in k.choices:
            raise _bad(where, value, f"must be one of {', '.join(k.choices)}")
    elif kind == "bool":
        if not isinstance(value, bool):
            raise _bad(where, value, "must be true or false")
    elif kind in ("vector3", "vector"):
        if not isinstance(value, list) or not all(_is_number(v) for v in value):
            raise _bad(where, value, "must be a list of numbers")
        if kind == "vector3" and len(value) != 3:
            raise _bad(where, value, "must have 3 entries")
        value = [float(v) for v in value]
        if not all(_finite(v) for v in value):
            raise _bad(where, value, "entries must be finite")
    elif kind == "matrix3":
        if (
            not isinstance(value, list)
            or len(value) != 3
            or not all(
                isinstance(row, list) and len(row) == 3 and all(_is_number(v) for v in row)
                for row in value
            )
        ):
            raise _bad(where, value, "must be a 3x3 list of lists of numbers")
        value = [[float(v) for v in row] for row in value]
        if not all(_finite(v) for row in value for v in row):
            raise _bad(where, value, "entries must be finite")
    elif kind == "table":
        if not isinstance(value, Mapping):
            raise _bad(where, value, "must be a table")
    elif kind == "tables":
        if not isinstance(value, list) or not all(isinstance(v, Mapping) for v in value):
            raise _bad(where, value, "must be an array of tables ([[...]])")
    else:  # pragma: no cover - a bug in a spec
        raise AssertionError(f"unknown key kind {kind}")
    if k.check is not None:
        why = k.check(value)
        if why:
            raise _bad(where, value, why)
    return value
