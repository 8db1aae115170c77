"""The one config layer: a TOML table validated into a frozen dataclass.

A loader describes a table as a frozen dataclass; the annotations give the
types and :func:`setting` adds ranges and checks. Defaults live only there.
:func:`load_table` then checks a parsed table against it:

* unknown keys are rejected, naming the key and the known ones;
* a field without a default is a required key;
* ``bool``, ``int`` (not bool), ``float`` (an int is accepted, must be finite),
  ``str``, ``Path`` (a string; relative paths are joined to ``base_dir``),
  ``Literal[...]`` (choices), ``Enum`` (by value), ``X | None`` (optional: TOML has
  no null, so a present key is an X), ``tuple[X, ...]`` and ``tuple[X, Y]``
  (lists), ``dict`` (a free-form table; ``dict[str, X]``: every value an X), a nested dataclass (a sub-table),
  ``tuple[Dataclass, ...]`` (an array of tables ``[[key]]``), and ``A | B`` of
  dataclasses tagged by a ``Literal`` first field (e.g. ``kind = "line"``);
* ``setting(gt=, ge=, lt=, le=)`` bounds every number of the value, ``check=``
  runs a callable that raises ValueError;
* a ValueError from the dataclass' ``__post_init__`` (cross-key rules) is reported naming the table.

Every problem raises ``error`` (a subclass of :class:`InvalidConfigError`, a
:class:`~fleetbase.errors.UserError`) with one line naming the file and the key::

    deploy/fleet-sim.toml: key 'fleet.tick_rate_hz' must be > 0, got -1
    deploy/fleet-sim.toml: unknown key 'map.cell_sise' (known: area_size, cell_size, ...)

Keys are written as TOML dotted paths; arrays of tables with an index, ``rovers[0].url``.
"""

from __future__ import annotations

import dataclasses
import enum
import functools
import math
import tomllib
import types
import typing
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, Literal

from fleetbase.errors import UserError

__all__ = ["InvalidConfigError", "setting", "load_table", "read_toml", "load_file", "key_names"]


class InvalidConfigError(UserError, ValueError):
    """A config file is unreadable or not TOML, or a table in it is invalid.

    Every loader's own error class (ScenarioError, GainsError, ConfigError, ...)
    subclasses it. It is also a ValueError, as those classes always were.
    """


def setting(default: Any = dataclasses.MISSING, *, default_factory: Any = dataclasses.MISSING,
            gt: float | None = None, ge: float | None = None, lt: float | None = None, le: float | None = None,
            check: Callable[[Any], Any] | None = None, in_file: bool = True):
    """A dataclass field with bounds for :func:`load_table`.

    gt / ge / lt / le bound every number of the value (a number or a list of numbers);
    ``check(value)`` raises ValueError for anything else that is wrong; ``in_file=False``
    marks a field set by code, never read from the table (an unknown key there).
    """
    md = {"gt": gt, "ge": ge, "lt": lt, "le": le, "check": check, "in_file": in_file}
    return dataclasses.field(default=default, default_factory=default_factory,
                             metadata={k: v for k, v in md.items() if v is not None})


def key_names(cls) -> tuple[str, ...]:
    """The keys a table of ``cls`` may hold, in field order."""
    return tuple(f.name for f in _file_fields(cls))


def read_toml(path: str | Path, *, error: type[InvalidConfigError] = InvalidConfigError,
              what: str = "config file") -> dict:
    """Parse the TOML file ``path``; a missing, unreadable or invalid file raises ``error``
    naming the file (and, for bad TOML, the line and column)."""
    path = Path(path)
    try:
        return tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise error(f"{path}: {what} not found") from None
    except (IsADirectoryError, PermissionError, UnicodeDecodeError) as e:
        raise error(f"{path}: cannot read {what}: {e}") from None
    except OSError as e:
        raise error(f"{path}: cannot read {what}: {e.strerror or e}") from None
    except tomllib.TOMLDecodeError as e:
        raise error(f"{path}: not valid TOML: {e}") from None


def load_file(cls, path: str | Path, *, error: type[InvalidConfigError] = InvalidConfigError,
              what: str = "config file"):
    """:func:`read_toml` then :func:`load_table` of the whole file; relative paths are
    taken relative to the file's directory."""
    path = Path(path)
    return load_table(cls, read_toml(path, error=error, what=what), where=str(path), error=error,
                      base_dir=path.parent)


def load_table(cls, table: Any, *, where: str, section: str = "",
               error: type[InvalidConfigError] = InvalidConfigError, base_dir: Path | None = None,
               given: Mapping | None = None):
    """Validate ``table`` (a parsed TOML table) into the frozen dataclass ``cls``.

    where: the file (or another name of the source) every message starts with;
    section: the dotted path of ``table`` in the file ("" for the whole file);
    base_dir: relative ``Path`` values are joined to it (None: left as written);
    given: values of fields the code sets (``setting(in_file=False)``), e.g. from another table.
    """
    return _Loader(where, error, base_dir).table(cls, table, section, given)


# --------------------------------------------------------------------------- internals

_NONE = type(None)
_NAMES = {bool: ("a boolean", "booleans"), int: ("an integer", "integers"), float: ("a number", "numbers"),
          str: ("a string", "strings"), Path: ("a path (string)", "paths (strings)")}


@functools.cache
def _hints(cls) -> dict:
    return typing.get_type_hints(cls)


@functools.cache
def _file_fields(cls) -> tuple[dataclasses.Field, ...]:
    if not (dataclasses.is_dataclass(cls) and isinstance(cls, type)):
        raise TypeError(f"{cls!r} is not a dataclass")
    return tuple(f for f in dataclasses.fields(cls) if f.init and f.metadata.get("in_file", True))


def _key(section: str, name: str) -> str:
    return f"{section}.{name}" if section else name


def _show(v: Any) -> str:
    return "a table" if isinstance(v, Mapping) else repr(v)


def _is_union(tp) -> bool:
    return typing.get_origin(tp) in (typing.Union, types.UnionType)


def _describe(tp) -> str:
    """'a number', 'a list of 2 numbers', 'a table' ... for messages."""
    if tp in _NAMES:
        return _NAMES[tp][0]
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if _is_union(tp):
        return " or ".join(_describe(a) for a in args if a is not _NONE)
    if origin is Literal:
        return "one of " + ", ".join(f'"{a}"' if isinstance(a, str) else repr(a) for a in args)
    if isinstance(tp, type) and issubclass(tp, enum.Enum):
        return "one of " + ", ".join(repr(m.value) for m in tp)
    if dataclasses.is_dataclass(tp) or tp is dict or origin is dict:
        return "a table"
    if origin is tuple:
        if len(args) == 2 and args[1] is Ellipsis:
            if dataclasses.is_dataclass(args[0]):
                return "an array of tables"
            return f"a list of {_NAMES[args[0]][1] if args[0] in _NAMES else 'items'}"
        if len(set(args)) == 1 and args[0] in _NAMES:
            return f"a list of {len(args)} {_NAMES[args[0]][1]}"
        return f"a list of {len(args)} items"
    return getattr(tp, "__name__", str(tp))


class _Loader:
    def __init__(self, where: str, error: type[InvalidConfigError], base_dir: Path | None):
        self.where, self.error, self.base_dir = where, error, base_dir

    def fail(self, msg: str) -> InvalidConfigError:
        return self.error(f"{self.where}: {msg}")

    def table(self, cls, table: Any, section: str, given: Mapping | None = None):
        if not isinstance(table, Mapping):
            what = f"[{section}]" if section else "the file"
            raise self.fail(f"{what} must be a table, got {table!r}")
        fields = {f.name: f for f in _file_fields(cls)}
        for k in table:
            if k not in fields:
                raise self.fail(f"unknown key {_key(section, k)!r} (known: {', '.join(fields) or 'none'})")
        hints = _hints(cls)
        kw = {}
        for name, f in fields.items():
            key = _key(section, name)
            if name in table:
                kw[name] = self.field_value(hints[name], table[name], key, f.metadata)
            elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                tp = hints[name]
                what = f"section [{key}]" if dataclasses.is_dataclass(tp) else f"key {key!r}"
                raise self.fail(f"missing {what}")
        kw |= given or {}
        try:
            return cls(**kw)
        except ValueError as e:  # __post_init__ (nested tables were built above)
            raise self.fail(f"[{section}]: {e}" if section else str(e)) from None

    def field_value(self, tp, v: Any, key: str, md: Mapping):
        out = self.value(tp, v, key)
        bounds = [(op, md[op]) for op in ("gt", "ge", "lt", "le") if op in md]
        for x in _numbers(out) if bounds else ():
            if not all(_OPS[op](x, lim) for op, lim in bounds):
                raise self.fail(f"key {key!r} must be {_range_text(bounds)}, got {_plain(v)}")
        if "check" in md:
            try:
                md["check"](out)
            except ValueError as e:
                raise self.fail(f"key {key!r}: {e}") from None
        return out

    def value(self, tp, v: Any, key: str):
        if tp is Any:
            return v
        if tp is dict or typing.get_origin(tp) is dict:
            if not isinstance(v, Mapping):
                raise self.wrong(tp, v, key)
            args = typing.get_args(tp)
            return {k: self.value(args[1], x, _key(key, k)) for k, x in v.items()} if args else dict(v)
        if _is_union(tp):
            return self.union(tp, v, key)
        if tp in _NAMES:
            return self.scalar(tp, v, key)
        origin = typing.get_origin(tp)
        if origin is Literal:
            if not _is_choice(v, typing.get_args(tp)):
                raise self.wrong(tp, v, key)
            return v
        if isinstance(tp, type) and issubclass(tp, enum.Enum):
            try:
                return tp(v)
            except ValueError:
                raise self.wrong(tp, v, key) from None
        if dataclasses.is_dataclass(tp):
            if not isinstance(v, Mapping):
                raise self.fail(f"[{key}] must be a table, got {v!r}")
            return self.table(tp, v, key)
        if origin is tuple:
            return self.tuple(tp, v, key)
        raise TypeError(f"fleetbase.config: unsupported field type {tp!r} for {key!r}")

    def wrong(self, tp, v, key: str) -> InvalidConfigError:
        return self.fail(f"key {key!r} must be {_describe(tp)}, got {_show(v)}")

    def scalar(self, tp, v: Any, key: str):
        if tp is float:
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise self.wrong(tp, v, key)
            if not math.isfinite(v):
                raise self.fail(f"key {key!r} must be a finite number, got {v!r}")
            return float(v)
        if tp is int and isinstance(v, bool):
            raise self.wrong(tp, v, key)
        if tp is Path:
            if not isinstance(v, str):
                raise self.wrong(tp, v, key)
            p = Path(v)
            return p if self.base_dir is None or p.is_absolute() else self.base_dir / p
        if not isinstance(v, tp):
            raise self.wrong(tp, v, key)
        return v

    def union(self, tp, v: Any, key: str):
        args = [a for a in typing.get_args(tp) if a is not _NONE]
        if len(args) == 1:
            return self.value(args[0], v, key)
        if not all(dataclasses.is_dataclass(a) for a in args):
            raise TypeError(f"fleetbase.config: unsupported union {tp!r} for {key!r}")
        tag = _tag(args[0])
        by_tag = {typing.get_args(_hints(a)[tag])[0]: a for a in args}
        if not isinstance(v, Mapping):
            raise self.fail(f"[{key}] must be a table, got {v!r}")
        if tag not in v:
            raise self.fail(f"missing key {_key(key, tag)!r}")
        if not _is_choice(v[tag], tuple(by_tag)):
            raise self.wrong(Literal[tuple(by_tag)], v[tag], _key(key, tag))
        return self.table(by_tag[v[tag]], v, key)

    def tuple(self, tp, v: Any, key: str):
        args = typing.get_args(tp)
        if not isinstance(v, list):
            raise self.wrong(tp, v, key)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(self.value(args[0], x, f"{key}[{i}]") for i, x in enumerate(v))
        if len(v) != len(args):
            raise self.wrong(tp, v, key)
        try:
            return tuple(self.value(a, x, f"{key}[{i}]") for i, (a, x) in enumerate(zip(args, v)))
        except self.error:
            raise self.wrong(tp, v, key) from None


def _is_choice(v: Any, choices: tuple) -> bool:
    """v is one of ``choices`` (and of the same type: True is not 1, 1.0 is not 1)."""
    return any(type(v) is type(c) and v == c for c in choices)


def _tag(cls) -> str:
    """The first Literal field of a dataclass in a tagged union (its ``kind`` / ``type`` key)."""
    for f in _file_fields(cls):
        if typing.get_origin(_hints(cls)[f.name]) is Literal:
            return f.name
    raise TypeError(f"fleetbase.config: {cls.__name__} in a union needs a Literal tag field")


_OPS = {"gt": float.__gt__, "ge": float.__ge__, "lt": float.__lt__, "le": float.__le__}
_SYMBOLS = {"gt": ">", "ge": ">=", "lt": "<", "le": "<="}


def _range_text(bounds: list[tuple[str, float]]) -> str:
    """'> 0', 'in [0, 10]', 'in (0, 1]' ..."""
    lo = [(op, lim) for op, lim in bounds if op in ("gt", "ge")]
    hi = [(op, lim) for op, lim in bounds if op in ("lt", "le")]
    if lo and hi:
        (lop, lv), (hop, hv) = lo[0], hi[0]
        return f"in {'[' if lop == 'ge' else '('}{lv:g}, {hv:g}{']' if hop == 'le' else ')'}"
    return " and ".join(f"{_SYMBOLS[op]} {lim:g}" for op, lim in bounds)


def _numbers(v: Any):
    if isinstance(v, bool):
        return
    if isinstance(v, (int, float)):
        yield float(v)
    elif isinstance(v, tuple):
        for x in v:
            yield from _numbers(x)


def _plain(v: Any) -> str:
    return repr(v) if not isinstance(v, float) or not v.is_integer() else f"{v:g}"
