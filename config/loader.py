"""Typed, validated configuration: TOML files read once into frozen dataclasses.

Every config file of the project is described by a dataclass tree. `load_toml(path, Schema)`
reads the file and builds the tree, refusing a missing value (a field without default), an
unknown key, a value of the wrong type or out of range, with a `ConfigError` that names the file
and the dotted key: a bad config stops start-up before anything is opened.

Ranges and choices are declared next to the field::

    @dataclass(frozen=True)
    class Contact:
        stiffness: float = bounded(1e2, 1e7)          # required, 1e2 <= x <= 1e7
        friction: float = bounded(0.0, 5.0, default=0.8)
        mode: str = choice("penalty", "off", default="penalty")
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import types
import typing
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

if TYPE_CHECKING:
    from _typeshed import DataclassInstance

T = TypeVar("T", bound="DataclassInstance")     # a config schema: a dataclass


NOT_FOUND = "file not found"      # the message of a ConfigError for a file that is not there


class ConfigError(ValueError):
    """A configuration value is missing, unknown, of the wrong type or out of range, or the
    file itself is missing (key "-", message NOT_FOUND: `not_found`)."""

    def __init__(self, file: str | Path, key: str, message: str) -> None:
        self.file = str(file)
        self.key = key
        self.message = message
        if self.not_found:
            text = f"config file not found: {self.file}"
        elif key == "-":       # a problem of the whole file (not TOML) has no key to name
            text = f"{self.file}: {message}"
        else:
            text = f"{self.file}: {key}: {message}"
        super().__init__(text)

    @property
    def not_found(self) -> bool:
        return self.key == "-" and self.message == NOT_FOUND

    def __reduce__(self):
        # Picklable with its three fields, so that it crosses process boundaries (a training
        # worker's bad config reaches the parent as itself).
        return (ConfigError, (self.file, self.key, self.message))


def bounded(lo: float | None = None, hi: float | None = None, *, default: Any = dataclasses.MISSING,
            lo_open: bool = False, doc: str = "") -> Any:
    """A numeric field that must lie in [lo, hi] (or (lo, hi] with `lo_open`)."""
    return dataclasses.field(default=default, metadata={"lo": lo, "hi": hi, "lo_open": lo_open, "doc": doc})


def choice(*options: str, default: Any = dataclasses.MISSING) -> Any:
    """A string field that must be one of `options`."""
    return dataclasses.field(default=default, metadata={"choices": options})


def read_toml(path: str | Path) -> dict[str, Any]:
    """A TOML file's tables, unchecked (for a caller that changes them before `from_dict`); a
    missing or unreadable file is a ConfigError."""
    path = Path(path)
    try:
        with path.open("rb") as f:
            return tomllib.load(f)
    except FileNotFoundError:
        raise ConfigError(path, "-", NOT_FOUND) from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(path, "-", f"not valid TOML ({e})") from None


def load_toml(path: str | Path, schema: type[T]) -> T:
    """Read a TOML file into `schema`, validating every key (see module docstring)."""
    return from_dict(schema, read_toml(path), path)


def from_dict(schema: type[T], data: Any, file: str | Path, prefix: str = "") -> T:
    """Build dataclass `schema` from a mapping; errors name `file` and the dotted key."""
    where = prefix.rstrip(".") or "(top level)"
    if not isinstance(data, dict):
        raise ConfigError(file, where, f"expected a table, got {type(data).__name__}")
    hints = typing.get_type_hints(schema)
    fields = {f.name: f for f in dataclasses.fields(schema) if f.init}
    for key in data:
        if key not in fields:
            raise ConfigError(file, prefix + key, f"unknown key (known here: {', '.join(sorted(fields))})")
    kwargs = {}
    for name, f in fields.items():
        key = prefix + name
        if name not in data:
            if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                raise ConfigError(file, key, "missing (required)")
            continue
        kwargs[name] = _convert(hints[name], data[name], file, key, f.metadata)
    try:
        obj = schema(**kwargs)
    except (ValueError, TypeError) as e:      # a dataclass's own __post_init__ checks
        raise ConfigError(file, where, str(e)) from None
    check = getattr(obj, "validate", None)
    if check is not None:
        try:
            check()
        except ConfigError:
            raise
        except ValueError as e:
            raise ConfigError(file, where, str(e)) from None
    return obj


def _convert(tp: Any, value: Any, file: str | Path, key: str, meta: typing.Mapping[str, Any]) -> Any:
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        inner = [a for a in args if a is not type(None)]
        return _convert(inner[0], value, file, key, meta)
    if isinstance(tp, type) and dataclasses.is_dataclass(tp):
        return from_dict(tp, value, file, key + ".")
    if origin is dict:
        if not isinstance(value, dict):
            raise ConfigError(file, key, f"expected a table, got {type(value).__name__}")
        return {k: _convert(args[1], v, file, f"{key}.{k}", meta) for k, v in value.items()}
    if origin in (tuple, list):
        if not isinstance(value, list):
            raise ConfigError(file, key, f"expected an array, got {type(value).__name__}")
        if origin is tuple and not (len(args) == 2 and args[1] is Ellipsis):
            if len(value) != len(args):
                raise ConfigError(file, key, f"expected {len(args)} values, got {len(value)}")
            items = [_convert(a, v, file, f"{key}[{i}]", meta) for i, (a, v) in enumerate(zip(args, value))]
        else:
            items = [_convert(args[0], v, file, f"{key}[{i}]", meta) for i, v in enumerate(value)]
        return tuple(items) if origin is tuple else items
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(file, key, f"expected true or false, got {value!r}")
        return value
    if tp in (int, float):
        if isinstance(value, bool) or not isinstance(value, (int, float)) or (tp is int and not isinstance(value, int)):
            raise ConfigError(file, key, f"expected {'an integer' if tp is int else 'a number'}, got {value!r}")
        value = tp(value)
        if not math.isfinite(value):
            raise ConfigError(file, key, f"expected a finite number, got {value!r}")
        lo, hi = meta.get("lo"), meta.get("hi")
        if lo is not None and (value < lo or (meta.get("lo_open") and value == lo)):
            raise ConfigError(file, key, f"{value!r} is out of range ({'>' if meta.get('lo_open') else '>='} {lo})")
        if hi is not None and value > hi:
            raise ConfigError(file, key, f"{value!r} is out of range (<= {hi})")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(file, key, f"expected a string, got {value!r}")
        options = meta.get("choices")
        if options and value not in options:
            raise ConfigError(file, key, f"{value!r} is not one of {', '.join(options)}")
        return value
    raise TypeError(f"unsupported config type {tp!r} at {key}")
