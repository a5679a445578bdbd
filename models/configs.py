"""Typed, frozen, validated configuration: dataclasses from dicts and TOML files.

Every section is a frozen dataclass that validates itself in ``__post_init__``;
:func:`from_dict` turns unknown keys and wrong types into a :class:`ConfigError`
that names the file, section and key. Pure: no torch, Ray or MLflow.
"""

from __future__ import annotations

import dataclasses
import tomllib
import types
import typing
from pathlib import Path
from typing import Any, Literal, TypeVar, get_args, get_origin

from models.errors import InputError
from models.input_limits import read_input_text

T = TypeVar("T")


class ConfigError(InputError):
    """A configuration file or value is invalid; the message says where (exit code 2)."""


def _coerce(value: Any, tp: Any, where: str) -> Any:
    origin = get_origin(tp)
    if origin is Literal:
        if value not in get_args(tp):
            raise ConfigError(f"{where}: must be one of {get_args(tp)}, got {value!r}")
        return value
    if origin in (types.UnionType, typing.Union):
        args = [a for a in get_args(tp) if a is not type(None)]
        if value is None:
            return None
        return _coerce(value, args[0], where)
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise ConfigError(f"{where}: must be a table, got {type(value).__name__}")
        return from_dict(tp, value, where)  # type: ignore[arg-type]
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: must be true or false, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where}: must be an integer, got {value!r}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{where}: must be a number, got {value!r}")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where}: must be a string, got {value!r}")
        return value
    return value


def _field_default(f: dataclasses.Field[Any]) -> Any:
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    return None


def from_dict(cls: type[T], data: dict[str, Any], where: str = "config", base: Any = None) -> T:
    """Build dataclass ``cls`` from ``data``; unknown keys and bad types are errors.

    Keys that ``data`` leaves out keep their defaults, and a nested table overrides
    only the keys it names: ``[upper.optim] lr = 1e-3`` keeps the upper layer's own
    default decay and clipping instead of falling back to another section's.
    """
    fields = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ConfigError(f"{where}: unknown key(s) {unknown}; allowed: {sorted(fields)}")
    hints = typing.get_type_hints(cls)
    kwargs: dict[str, Any] = {}
    for key, value in data.items():
        tp, at = hints[key], f"{where}.{key}"
        if dataclasses.is_dataclass(tp) and isinstance(value, dict):
            sub = getattr(base, key) if base is not None else _field_default(fields[key])
            kwargs[key] = from_dict(tp, value, at, sub)  # type: ignore[arg-type]
        else:
            kwargs[key] = _coerce(value, tp, at)
    try:
        if base is not None:
            return dataclasses.replace(base, **kwargs)  # type: ignore[no-any-return]
        return cls(**kwargs)
    except ValueError as exc:
        raise ConfigError(f"{where}: {exc}") from None


def to_dict(cfg: Any) -> dict[str, Any]:
    """The resolved config as nested plain dicts (for logging and checkpoints)."""
    return dataclasses.asdict(cfg)


def flatten(cfg: Any) -> dict[str, Any]:
    """``{"train.epochs": 100, ...}``: the resolved config as flat params."""
    return flatten_dict(to_dict(cfg), "")


def flatten_dict(d: dict[str, Any], prefix: str) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(flatten_dict(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def load_config(path: str | Path, cls: type[T]) -> T:
    """Parse a TOML file into ``cls``; errors name the file and the key."""
    p = Path(path)
    try:
        text = read_input_text(p)  # within the byte cap (models/input_limits.py), UTF-8
    except FileNotFoundError:
        raise ConfigError(f"config file {str(p)!r} does not exist") from None
    except (OSError, InputError) as exc:
        raise ConfigError(f"config file {str(p)!r} cannot be read: {exc}") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"config file {str(p)!r} is not valid TOML: {exc}") from None
    except RecursionError:  # tomllib recurses once per level of nested arrays
        raise ConfigError(f"config file {str(p)!r} nests arrays too deeply to parse") from None
    return from_dict(cls, data, where=p.name)
