"""The generic loader: plain TOML data into a frozen dataclass, every key checked.

`build` walks a dataclass's fields and type hints (nested dataclasses, tuples, float, int,
bool, str); an unknown key, a missing required one, a wrong type or a wrong length raises
ConfigError naming the key, and so does a value the dataclass's `__post_init__` refuses.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import types
import typing
from pathlib import Path
from typing import Any

import tomllib

CONFIG_DIR = Path(__file__).resolve().parents[2] / "configs"


class ConfigError(ValueError):
    """A configuration value is missing, unknown, of the wrong type or out of range."""


def _require(ok: bool, key: str, value: Any, why: str) -> None:
    if not ok:
        raise ConfigError(f"{key} = {value!r}: {why}")


def _require_nonnegative(params: Any, *names: str) -> None:
    """Each named field of `params` >= 0, checked in order; the first that is not is named."""
    for name in names:
        _require(getattr(params, name) >= 0, name, getattr(params, name), "must be >= 0")


def _require_positive(params: Any, *names: str) -> None:
    """Each named field of `params` > 0, checked in order; the first that is not is named."""
    for name in names:
        _require(getattr(params, name) > 0, name, getattr(params, name), "must be > 0")


def build(cls: type, data: Any, where: str = "") -> Any:
    """Build dataclass `cls` from plain TOML data, checking every key and type."""
    if not isinstance(data, dict):
        raise ConfigError(f"{where or cls.__name__}: expected a table, got {type(data).__name__}")
    hints, fields = _schema(cls)
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ConfigError(f"{_join(where, unknown[0])}: unknown key (known: {sorted(fields)})")
    kwargs = {}
    for name, f in fields.items():
        key = _join(where, name)
        if name not in data:
            if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                raise ConfigError(f"{key}: missing")
            continue
        kwargs[name] = _convert(hints[name], data[name], key)
    try:
        return cls(**kwargs)
    except ConfigError as exc:
        raise ConfigError(f"{where + '.' if where else ''}{exc}") from None


@functools.cache
def _schema(cls: type) -> tuple[dict[str, Any], dict[str, dataclasses.Field]]:
    """(type hints, fields) of dataclass `cls`: resolved once per class, since every
    trial of a bench worker loads a profile and the catalog."""
    return typing.get_type_hints(cls), {f.name: f for f in dataclasses.fields(cls)}


def _convert(tp: Any, value: Any, key: str) -> Any:
    origin = typing.get_origin(tp)
    if dataclasses.is_dataclass(tp):
        return build(tp, value, key)
    if origin is tuple:
        if not isinstance(value, list | tuple):
            raise ConfigError(f"{key}: expected an array, got {value!r}")
        args = typing.get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(args[0], v, f"{key}[{i}]") for i, v in enumerate(value))
        if len(args) != len(value):
            raise ConfigError(f"{key}: expected {len(args)} values, got {len(value)}")
        return tuple(_convert(a, v, f"{key}[{i}]") for i, (a, v) in enumerate(zip(args, value)))
    if origin in (typing.Union, types.UnionType):
        # TOML has no null: an optional key is either absent (its default) or a value.
        others = [a for a in typing.get_args(tp) if a is not type(None)]
        if len(others) != 1:
            raise ConfigError(f"{key}: unsupported union type")
        return _convert(others[0], value, key)
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{key}: expected a number, got {value!r}")
        if not math.isfinite(value):
            raise ConfigError(f"{key}: must be finite, got {value!r}")
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{key}: expected an integer, got {value!r}")
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{key}: expected true or false, got {value!r}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{key}: expected a string, got {value!r}")
        return value
    raise ConfigError(f"{key}: unsupported type {tp}")


def read_toml(path: str | Path, what: str) -> dict:
    """The TOML file at `path` as data; ConfigError naming `what` and the file when it
    cannot be read, is not UTF-8 text or is not TOML."""
    try:
        return tomllib.loads(Path(path).read_text(encoding="utf-8"))
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{what} {path}: not UTF-8 text (byte {exc.start})") from None
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise ConfigError(f"{what} {path}: {exc}") from None


def _join(where: str, name: str) -> str:
    return f"{where}.{name}" if where else name
