"""Checked dataclasses and their TOML loading: type coercion, range checks, one-line errors.

A frozen dataclass that mixes in `Checked` and declares its fields with `spec(default, ge=...,
choices=...)` type-checks, coerces (int -> float, list -> tuple) and range-checks every field on
construction, then runs its `_cross_check`. `from_table(cls, table, prefix, base_dir)` builds one
from a TOML table (nested dataclass fields from sub-tables, arrays of tables to tuples, paths
relative to the TOML file's folder), rejecting unknown keys. Every failure raises `CheckedError`,
whose str() is one line naming the source and the dotted field, e.g.
``scenarios/x.toml: demand.bicycles_per_hour: must be >= 0, got -3``.

The scenario specs (sim.scenario.spec) and the tracker settings (sim.tracking.config) are built on it.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import tomllib
import types
import typing
from pathlib import Path

from sim.common.errors import one_line

__all__ = ["CheckedError", "Checked", "spec", "type_name", "from_table", "read_toml"]


class CheckedError(ValueError):
    """A checked value is invalid. str() is one line: ``<source>: <dotted.field>: <reason>``."""

    def __init__(self, reason: str, *, field: str = "", source: str = ""):
        self.reason = one_line(reason)
        self.field = field
        self.source = source
        super().__init__(": ".join(p for p in (source, field, self.reason) if p))

    def located(self, *, prefix: str = "", source: str = "") -> "CheckedError":
        """The same error with `prefix.` put before the field and/or the source file set."""
        field = ".".join(p for p in (prefix, self.field) if p).replace(".[", "[")
        return type(self)(self.reason, field=field, source=source or self.source)


def spec(default=dataclasses.MISSING, **checks):
    """A dataclass field with checks run on construction: ge, gt, le, lt (bounds), choices
    (allowed values) and finite=True (no inf / nan)."""
    return dataclasses.field(default=default, metadata=checks)


def type_name(tp) -> str:
    """How a field type reads in an error message: 'float', 'list of str', 'path or none'."""
    if typing.get_origin(tp) is tuple:
        return f"list of {type_name(typing.get_args(tp)[0])}"
    if isinstance(tp, types.UnionType):
        return " or ".join(type_name(a) for a in typing.get_args(tp))
    return {type(None): "none", Path: "path"}.get(tp, getattr(tp, "__name__", str(tp)))


def _coerce(value, tp):
    """Return `value` as type `tp` (int -> float, list -> tuple) or raise TypeError."""
    if isinstance(tp, types.UnionType):
        for arg in typing.get_args(tp):
            with contextlib.suppress(TypeError):
                return _coerce(value, arg)
        raise TypeError
    if typing.get_origin(tp) is tuple:
        if not isinstance(value, (tuple, list)):
            raise TypeError
        return tuple(_coerce(v, typing.get_args(tp)[0]) for v in value)
    if tp is float and isinstance(value, (int, float)) and not isinstance(value, bool):
        return float(value)
    if tp is int and isinstance(value, int) and not isinstance(value, bool):
        return value
    if tp is type(None) and value is None:
        return None
    if tp not in (float, int, type(None)) and isinstance(value, tp):
        return value
    raise TypeError


_BOUNDS = {"ge": (">=", lambda a, b: a >= b), "gt": (">", lambda a, b: a > b),
           "le": ("<=", lambda a, b: a <= b), "lt": ("<", lambda a, b: a < b)}


def _check_value(value, checks: dict, shown) -> None:
    """Raise CheckedError (no field) if `value` violates a check of `spec`; the message quotes
    `shown` (the value as the user wrote it)."""
    if checks.get("finite") and value is not None and not math.isfinite(value):
        raise CheckedError(f"must be finite, got {shown!r}")
    for key, (sym, ok) in _BOUNDS.items():
        if key in checks and value is not None and not ok(value, checks[key]):
            raise CheckedError(f"must be {sym} {checks[key]}, got {shown!r}")
    if "choices" in checks and value not in checks["choices"]:
        valid = ", ".join(repr(c) for c in checks["choices"])
        raise CheckedError(f"must be one of {valid}, got {shown!r}")


class Checked:
    """Mixin: type-check, coerce and range-check every field, then run `_cross_check`."""

    def __post_init__(self):
        hints = typing.get_type_hints(type(self))
        for f in dataclasses.fields(self):
            raw = getattr(self, f.name)
            try:
                value = _coerce(raw, hints[f.name])
            except TypeError:
                got = f"{type(raw).__name__} {raw!r}"
                raise CheckedError(f"must be {type_name(hints[f.name])}, got {got}",
                                   field=f.name) from None
            object.__setattr__(self, f.name, value)
            try:
                _check_value(value, f.metadata, raw)
            except CheckedError as e:
                raise e.located(prefix=f.name) from None
        self._cross_check()

    def _cross_check(self) -> None:
        """Checks across fields; raise CheckedError(field=...)."""


def from_table(cls, table, prefix: str, base_dir: Path):
    """Build dataclass `cls` from a TOML table; raise CheckedError naming the dotted field
    (`prefix` is the table's own dotted name, "" at the top). Relative paths are resolved
    against `base_dir`."""
    if not isinstance(table, dict):
        raise CheckedError(f"must be a table, got {type(table).__name__}", field=prefix)
    hints = typing.get_type_hints(cls)
    names = [f.name for f in dataclasses.fields(cls)]
    kwargs = {}
    for key, value in table.items():
        where = f"{prefix}.{key}" if prefix else key
        if key not in names:
            raise CheckedError(f"unknown key (valid: {', '.join(names)})", field=where)
        kwargs[key] = _convert(value, hints[key], where, base_dir)
    try:
        return cls(**kwargs)
    except CheckedError as e:
        raise e.located(prefix=prefix) from None
    except TypeError as e:  # a required field is missing
        missing = str(e).split("argument")[-1].strip(": ")
        raise CheckedError(f"missing required key {missing}", field=prefix) from None


def _convert(value, tp, where: str, base_dir: Path):
    """TOML value -> field value: tables to dataclasses, arrays to tuples, paths resolved."""
    if dataclasses.is_dataclass(tp):
        return from_table(tp, value, where, base_dir)
    if typing.get_origin(tp) is tuple:
        (elem,) = typing.get_args(tp)[:1]
        if not isinstance(value, list):
            raise CheckedError(f"must be {type_name(tp)}, got {type(value).__name__} "
                               f"{value!r}", field=where)
        return tuple(_convert(v, elem, f"{where}[{i}]", base_dir) for i, v in enumerate(value))
    if tp == (Path | None) and isinstance(value, str):
        path = Path(value).expanduser()
        return path if path.is_absolute() else (base_dir / path).resolve()
    return value


def read_toml(path: Path) -> dict:
    """The parsed TOML file; raises CheckedError (source = path) if unreadable, not UTF-8 text
    (a binary file) or invalid TOML."""
    try:
        with path.open("rb") as f:
            return tomllib.load(f)
    except tomllib.TOMLDecodeError as e:
        raise CheckedError(f"invalid TOML: {e}", source=str(path)) from None
    except UnicodeDecodeError as e:
        raise CheckedError(f"not a TOML text file: byte {e.start} is not UTF-8 "
                           f"({e.object[e.start:e.start + 1]!r})", source=str(path)) from None
    except OSError as e:
        raise CheckedError(f"cannot read: {e.strerror}", source=str(path)) from None
