"""Configuration: frozen dataclasses loaded from TOML and validated at load.

A field declares its allowed range once, with :func:`bounded`; :func:`from_mapping` builds the
dataclass from a TOML table and raises :class:`ConfigError` naming the key and the range when a
value is missing its type, out of range, not finite, or unknown. Every config section of the
stack (robot, controller, motors, link, loop, device) is such a dataclass.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar, get_type_hints

if sys.version_info >= (3, 11):
    import tomllib
else:  # Python 3.10 on the Jetson
    import tomli as tomllib

if TYPE_CHECKING:
    from _typeshed import DataclassInstance

T = TypeVar("T", bound="DataclassInstance")  # a config dataclass (an instance or the class)


class ConfigError(ValueError):
    """A configuration value is missing, of the wrong type, out of range or unknown."""


def bounded(default: Any, lo: float | None = None, hi: float | None = None, *,
            lo_open: bool = False, hi_open: bool = False, unit: str = "", doc: str = "",
            choices: tuple | None = None) -> Any:
    """A dataclass field with a default and an allowed range ``lo <= value <= hi`` (open ends optional)."""
    meta = {"lo": lo, "hi": hi, "lo_open": lo_open, "hi_open": hi_open, "unit": unit, "doc": doc,
            "choices": choices}
    return dataclasses.field(default=default, metadata=meta)


def describe_range(meta: Mapping[str, Any]) -> str:
    """Human text of a field's allowed range, e.g. ``0 < value <= 45 deg``."""
    if meta.get("choices"):
        return "one of " + ", ".join(repr(c) for c in meta["choices"])
    lo, hi = meta.get("lo"), meta.get("hi")
    parts = []
    if lo is not None:
        parts.append(f"{lo} {'<' if meta.get('lo_open') else '<='} ")
    parts.append("value")
    if hi is not None:
        parts.append(f" {'<' if meta.get('hi_open') else '<='} {hi}")
    unit = meta.get("unit") or ""
    return "".join(parts) + (f" {unit}" if unit else "")


def _check_value(name: str, value: Any, hint: Any, meta: Mapping[str, Any]) -> Any:
    if hint in (float, int) and not isinstance(value, bool) and isinstance(value, (int, float)):
        try:
            value = float(value) if hint is float else value
            finite = math.isfinite(value)
        except OverflowError:  # an integer beyond the float range: one line, not a traceback
            raise ConfigError(f"{name}: an integer too large for a float is out of range "
                              f"(allowed: {describe_range(meta)})") from None
        if hint is int and not isinstance(value, int):
            raise ConfigError(f"{name}: expected an integer, got {value!r}")
        if not finite:
            raise ConfigError(f"{name}: must be finite, got {value!r} (allowed: {describe_range(meta)})")
        lo, hi = meta.get("lo"), meta.get("hi")
        bad_lo = lo is not None and (value <= lo if meta.get("lo_open") else value < lo)
        bad_hi = hi is not None and (value >= hi if meta.get("hi_open") else value > hi)
        if bad_lo or bad_hi:
            raise ConfigError(f"{name} = {value!r} is out of range (allowed: {describe_range(meta)})")
        return value
    if hint is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{name}: expected true or false, got {value!r}")
        return value
    if hint is str:
        if not isinstance(value, str):
            raise ConfigError(f"{name}: expected a string, got {value!r}")
        if meta.get("choices") and value not in meta["choices"]:
            raise ConfigError(f"{name} = {value!r} is not allowed ({describe_range(meta)})")
        return value
    if hint in (float, int):
        raise ConfigError(f"{name}: expected a number, got {value!r}")
    return value


def arg_range(lo: float | None = None, hi: float | None = None, *, lo_open: bool = False,
              hi_open: bool = False, unit: str = "", integer: bool = False) -> Callable[[str], Any]:
    """An argparse ``type=`` for a number in a range: one that is not finite, or outside, is
    argparse's one-line error (exit status 2), never a value that skips the config's bounds."""
    meta = {"lo": lo, "hi": hi, "lo_open": lo_open, "hi_open": hi_open, "unit": unit}

    def parse(text: str) -> Any:
        try:
            value = int(text) if integer else float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not {'an integer' if integer else 'a number'}") \
                from None
        try:
            return _check_value("value", value, int if integer else float, meta)
        except ConfigError:
            raise argparse.ArgumentTypeError(f"{text} is out of range (allowed: {describe_range(meta)})") \
                from None

    return parse


def arg_of(cls: type, name: str) -> Callable[[str], Any]:
    """:func:`arg_range` for the bounded field ``name`` of config dataclass ``cls`` (a flag that
    stands for a config key goes through the key's own bounds)."""
    f = next(f for f in dataclasses.fields(cls) if f.name == name)
    m = f.metadata
    return arg_range(m.get("lo"), m.get("hi"), lo_open=m.get("lo_open", False),
                     hi_open=m.get("hi_open", False), unit=m.get("unit", ""),
                     integer=get_type_hints(cls)[name] is int)


def validate(obj: T, where: str = "") -> T:
    """Check every bounded field of a dataclass instance; return it unchanged or raise ConfigError."""
    hints = get_type_hints(type(obj))
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        key = f"{where}.{f.name}" if where else f.name
        if dataclasses.is_dataclass(value) and not isinstance(value, type):  # a sub-table's instance
            validate(value, key)
        elif f.metadata:
            _check_value(key, value, hints.get(f.name), f.metadata)
    return obj


def from_mapping(cls: type[T], table: Mapping[str, Any] | None, where: str = "") -> T:
    """Build dataclass ``cls`` from a TOML table: unknown keys and bad values raise ConfigError.

    Keys absent from the table keep their defaults. A field whose type is itself a dataclass
    takes a sub-table.
    """
    table = dict(table or {})
    hints = get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(table) - set(fields))
    if unknown:
        prefix = f"{where}." if where else ""
        raise ConfigError(f"unknown key(s) {', '.join(prefix + k for k in unknown)} "
                          f"(known: {', '.join(sorted(fields))})")
    kwargs = {}
    for name, value in table.items():
        key = f"{where}.{name}" if where else name
        hint = hints.get(name)
        if isinstance(hint, type) and dataclasses.is_dataclass(hint):
            if not isinstance(value, Mapping):
                raise ConfigError(f"{key}: expected a table")
            kwargs[name] = from_mapping(hint, value, key)
        else:
            kwargs[name] = _check_value(key, value, hint, fields[name].metadata)
    obj = cls(**kwargs)
    return validate(obj, where)


def load_toml(path: str | Path) -> dict:
    """Read a TOML file; a syntax error becomes a ConfigError that names the file."""
    path = Path(path)
    try:
        with path.open("rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError as exc:
        raise ConfigError(f"{path}: no such config file") from exc
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: {exc}") from exc
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{path}: not UTF-8 text (byte {exc.start}: {exc.reason}); TOML is UTF-8") from exc


def to_mapping(obj: Any) -> dict:
    """A dataclass as a plain dict (for TOML/JSON dumps and run metadata)."""
    return dataclasses.asdict(obj)
