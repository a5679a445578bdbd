"""Typed, frozen, validated configuration, loaded from TOML files.

Every section is a frozen dataclass that validates itself in ``__post_init__``;
unknown keys and wrong types are errors that name the file, section and key.
Components receive only their own section.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, TypeVar, get_args, get_origin

from models.lower.attention_model import LowerModelConfig
from models.lower.subproblems import LAYOUTS
from models.problem.instance import InputError
from models.training.reinforce import OptimConfig

T = TypeVar("T")


class ConfigError(InputError):
    """A configuration file or value is invalid; the message says where (exit code 2)."""


BaselineKind = Literal["rollout", "exponential", "shared"]


@dataclass(frozen=True)
class ProblemConfig:
    """Training distribution: uniform tasks and depot in [0,1]^2, unit prizes."""

    n_tasks: int = 20
    max_distance: float = 2.0

    def __post_init__(self) -> None:
        if self.n_tasks < 1:
            raise ValueError(f"problem: n_tasks must be >= 1, got {self.n_tasks}")
        if not (self.max_distance > 0 and math.isfinite(self.max_distance)):
            raise ValueError(f"problem: max_distance must be > 0, got {self.max_distance}")


@dataclass(frozen=True)
class BaselineConfig:
    """REINFORCE baseline. ``rollout`` (with exponential warm-up) is the paper's."""

    kind: BaselineKind = "rollout"
    alpha: float = 0.05
    warmup_epochs: int = 1
    exp_beta: float = 0.8
    eval_size: int = 10000
    samples: int = 8

    def __post_init__(self) -> None:
        if self.kind not in get_args(BaselineKind):
            raise ValueError(f"baseline: kind must be one of {get_args(BaselineKind)}")
        if not 0 < self.alpha < 1:
            raise ValueError("baseline: alpha must be in (0, 1)")
        if self.warmup_epochs < 1:
            raise ValueError("baseline: warmup_epochs must be >= 1")
        if not 0 <= self.exp_beta < 1:
            raise ValueError("baseline: exp_beta must be in [0, 1)")
        if self.eval_size < 2:
            raise ValueError("baseline: eval_size must be >= 2")
        if self.kind == "shared" and self.samples < 2:
            raise ValueError("baseline: the shared baseline needs samples >= 2")


@dataclass(frozen=True)
class TrainConfig:
    """One training run. ``batch_size`` counts solutions sampled per step; with the
    shared baseline it is split into batch_size/samples instances x samples."""

    epochs: int = 100
    epoch_size: int = 1_280_000
    batch_size: int = 512
    seed: int = 0
    val_size: int = 1000
    val_seed: int = 4321
    device: str = "cpu"
    threads: int = 0
    layout: str = "compact"

    def __post_init__(self) -> None:
        for name in ("epochs", "epoch_size", "batch_size", "val_size"):
            if getattr(self, name) < 1:
                raise ValueError(f"train: {name} must be >= 1")
        if self.threads < 0:
            raise ValueError("train: threads must be >= 0 (0 = torch default)")
        if self.layout not in LAYOUTS:
            raise ValueError(f"train: layout must be one of {LAYOUTS}")
        if not (self.device == "cpu" or self.device.startswith("cuda")):
            raise ValueError(f"train: device must be 'cpu' or 'cuda[:k]', got {self.device!r}")


@dataclass(frozen=True)
class PretrainConfig:
    """Lower-layer pretraining on uniform OP-n (ITS pre-training, Algorithm 1 l.1-3)."""

    problem: ProblemConfig = field(default_factory=ProblemConfig)
    lower_model: LowerModelConfig = field(default_factory=LowerModelConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    baseline: BaselineConfig = field(default_factory=BaselineConfig)
    train: TrainConfig = field(default_factory=TrainConfig)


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


def from_dict(cls: type[T], data: dict[str, Any], where: str = "config") -> T:
    """Build dataclass ``cls`` from ``data``; unknown keys and bad types are errors."""
    fields = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ConfigError(f"{where}: unknown key(s) {unknown}; allowed: {sorted(fields)}")
    hints = typing.get_type_hints(cls)
    kwargs = {k: _coerce(v, hints[k], f"{where}.{k}") for k, v in data.items()}
    try:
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
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(f"config file {str(p)!r} does not exist") from None
    except (IsADirectoryError, PermissionError, UnicodeDecodeError) as exc:
        raise ConfigError(f"config file {str(p)!r} cannot be read: {exc}") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"config file {str(p)!r} is not valid TOML: {exc}") from None
    return from_dict(cls, data, where=p.name)
