"""Typed, frozen, validated configuration, loaded from TOML files.

Every section is a frozen dataclass that validates itself in ``__post_init__``;
unknown keys and wrong types are errors that name the file, section and key.
Components receive only their own section.
"""

from __future__ import annotations

import dataclasses
import math
import re
import tomllib
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, TypeVar, get_args, get_origin

import torch

from models.errors import InputError
from models.lower.attention_model import LowerModelConfig
from models.lower.subproblems import LAYOUTS, Layout
from models.precision import PRECISIONS
from models.training.reinforce import OptimConfig
from models.upper.allocation_model import UpperModelConfig
from pipeline.its_schedule import ITSConfig

T = TypeVar("T")


class ConfigError(InputError):
    """A configuration file or value is invalid; the message says where (exit code 2)."""


BaselineKind = Literal["rollout", "exponential", "shared"]

#: ``cpu``, ``cuda`` or ``cuda:<k>``: the devices a run may name.
DEVICE_PATTERN = re.compile(r"cpu|cuda(:\d+)?")


def require_precision(precision: str, where: str) -> None:
    """Raise ValueError unless ``precision`` is one of :data:`models.precision.PRECISIONS`."""
    if precision not in PRECISIONS:
        raise ValueError(f"{where} must be one of {', '.join(PRECISIONS)}, got {precision!r}")


def require_device(device: str, where: str) -> None:
    """Raise :class:`ConfigError` unless this machine has ``device``."""
    if not DEVICE_PATTERN.fullmatch(device):
        raise ConfigError(f"{where}: device must be 'cpu' or 'cuda[:k]', got {device!r}")
    if device == "cpu":
        return
    if not torch.cuda.is_available():
        raise ConfigError(f"{where} {device}: CUDA is not available on this machine")
    index = torch.device(device).index or 0
    if index >= torch.cuda.device_count():
        raise ConfigError(
            f"{where} {device}: this machine has {torch.cuda.device_count()} CUDA device(s)"
        )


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
    layout: Layout = "compact"
    #: Autocast of the training forward passes, see :mod:`models.precision`.
    precision: str = "auto"

    def __post_init__(self) -> None:
        require_precision(self.precision, "train.precision")
        for name in ("epochs", "epoch_size", "batch_size", "val_size"):
            if getattr(self, name) < 1:
                raise ValueError(f"train: {name} must be >= 1")
        if self.threads < 0:
            raise ValueError("train: threads must be >= 0 (0 = torch default)")
        if self.layout not in LAYOUTS:
            raise ValueError(f"train: layout must be one of {LAYOUTS}")
        if not DEVICE_PATTERN.fullmatch(self.device):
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
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(f"config file {str(p)!r} does not exist") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"config file {str(p)!r} cannot be read: {exc}") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"config file {str(p)!r} is not valid TOML: {exc}") from None
    return from_dict(cls, data, where=p.name)


@dataclass(frozen=True)
class ITSProblemConfig:
    """U{V}-N{N}: N uniform tasks, V UAVs, D. The lower layer pretrains on OP-n with
    n = ``pretrain_tasks`` (0: N // V, the mean subset size)."""

    n_tasks: int = 80
    n_uavs: int = 4
    max_distance: float = 2.0
    pretrain_tasks: int = 0

    def __post_init__(self) -> None:
        if self.n_tasks < 1 or self.n_uavs < 1:
            raise ValueError("problem: n_tasks and n_uavs must be >= 1")
        if not (self.max_distance > 0 and math.isfinite(self.max_distance)):
            raise ValueError("problem: max_distance must be > 0")
        if self.pretrain_tasks < 0:
            raise ValueError("problem: pretrain_tasks must be >= 0")

    @property
    def lower_tasks(self) -> int:
        return self.pretrain_tasks or max(1, self.n_tasks // self.n_uavs)


def _upper_optim() -> OptimConfig:
    return OptimConfig(lr=1e-4, lr_decay=0.995, max_grad_norm=3.0)


@dataclass(frozen=True)
class LayerTrainConfig:
    """How one layer is trained inside ITS: data per epoch, batch, optimiser, baseline."""

    epoch_size: int = 1_280_000
    batch_size: int = 512
    val_size: int = 1000
    optim: OptimConfig = field(default_factory=OptimConfig)
    baseline: BaselineConfig = field(default_factory=BaselineConfig)

    def __post_init__(self) -> None:
        for name in ("epoch_size", "batch_size", "val_size"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1")


def _upper_train() -> LayerTrainConfig:
    return LayerTrainConfig(optim=_upper_optim())


@dataclass(frozen=True)
class PipelineConfig:
    """How the Ray pipeline (``pipeline/run_its.py``) spreads an ITS run over actors.

    The single-process executor ignores this section. ``store`` and
    ``tracking_uri`` may be left empty here and given by flags or the environment
    (``DLDRL_STORE``, ``MLFLOW_TRACKING_URI``); Ray jobs run in a temporary copy of
    the working directory, so both must be absolute.
    """

    #: CPU actors that roll the upper policy into lower-layer shards.
    rollout_workers: int = 2
    rollout_threads: int = 1
    #: Instances per lower-layer shard (each holds V subsets per instance).
    shard_instances: int = 256
    #: GPUs per learner replica; 0 trains on CPU. With GPUs set ``device = "cuda"``.
    learner_gpus: float = 0.0
    learner_cpus: float = 1.0
    learner_threads: int = 0
    #: Data-parallel replicas per layer (torch.distributed DDP across learner actors).
    upper_replicas: int = 1
    lower_replicas: int = 1
    #: Optional custom Ray resource that learner / rollout actors must be placed on
    #: (the node types of ray_cluster.yaml advertise ``learner`` and ``rollout``).
    learner_resource: str = ""
    rollout_resource: str = ""
    store: str = ""
    tracking_uri: str = ""
    experiment: str = "dldrl"
    #: Registered model name; empty: ``dldrl-u{V}-n{N}``.
    model_name: str = ""
    register: bool = True
    #: How long a learner waits for a shard that no worker delivers.
    shard_timeout_s: float = 900.0
    #: Retries of a shard whose worker died before a fresh worker takes over.
    shard_retries: int = 3

    def __post_init__(self) -> None:
        for name in ("rollout_workers", "rollout_threads", "shard_instances"):
            if getattr(self, name) < 1:
                raise ValueError(f"pipeline: {name} must be >= 1")
        for name in ("upper_replicas", "lower_replicas"):
            if getattr(self, name) < 1:
                raise ValueError(f"pipeline: {name} must be >= 1")
        if self.learner_gpus < 0 or self.learner_cpus < 0 or self.learner_threads < 0:
            raise ValueError("pipeline: learner_gpus, learner_cpus, learner_threads must be >= 0")
        if not self.shard_timeout_s > 0 or self.shard_retries < 0:
            raise ValueError("pipeline: shard_timeout_s must be > 0 and shard_retries >= 0")
        if not re.fullmatch(r"[A-Za-z0-9_.-]*", self.model_name):
            raise ValueError(f"pipeline: model_name {self.model_name!r} has odd characters")


@dataclass(frozen=True)
class ITSRunConfig:
    """A whole DL-DRL training: both layers under the ITS schedule."""

    problem: ITSProblemConfig = field(default_factory=ITSProblemConfig)
    upper_model: UpperModelConfig = field(default_factory=UpperModelConfig)
    lower_model: LowerModelConfig = field(default_factory=LowerModelConfig)
    upper: LayerTrainConfig = field(default_factory=_upper_train)
    lower: LayerTrainConfig = field(default_factory=LayerTrainConfig)
    its: ITSConfig = field(default_factory=ITSConfig)
    seed: int = 0
    val_seed: int = 4321
    device: str = "cpu"
    threads: int = 0
    #: Autocast of both layers' training forward passes (``auto``: bf16 where the
    #: CPU has AMX-BF16 or AVX512-BF16, or on a CUDA GPU with bf16; see
    #: :mod:`models.precision`). Weights, gradients and Adam stay fp32.
    precision: str = "auto"
    layout: Layout = "compact"
    lower_data_decode: str = "sample"
    #: Optional lower-layer checkpoint (from ``dldrl pretrain``) whose weights the
    #: lower model starts from; set ``its.pretrain_epochs = 0`` to skip pretraining.
    lower_init: str = ""
    #: Optional DL-DRL checkpoint whose upper weights the upper model starts from
    #: (fine-tuning a model trained at a smaller N; same architecture and V).
    upper_init: str = ""
    pipeline: PipelineConfig = field(default_factory=PipelineConfig)

    def __post_init__(self) -> None:
        if self.upper_model.n_uavs != self.problem.n_uavs:
            raise ValueError(
                f"upper_model.n_uavs ({self.upper_model.n_uavs}) must equal problem.n_uavs "
                f"({self.problem.n_uavs})"
            )
        if self.layout not in LAYOUTS:
            raise ValueError(f"layout must be one of {LAYOUTS}")
        require_precision(self.precision, "precision")
        if self.lower_data_decode not in ("sample", "greedy"):
            raise ValueError("lower_data_decode must be 'sample' or 'greedy'")
        if self.threads < 0:
            raise ValueError("threads must be >= 0")
        if not DEVICE_PATTERN.fullmatch(self.device):
            raise ValueError(f"device must be 'cpu' or 'cuda[:k]', got {self.device!r}")


def resumed_config(given: ITSRunConfig, stored: ITSRunConfig, where: str) -> ITSRunConfig:
    """The config a resumed ITS run continues with: ``given`` if it equals ``stored``
    except for a larger ``its.epochs`` (the schedule of E epochs is a prefix of the
    schedule of more); anything else is a :class:`ConfigError` naming the keys."""
    if given == stored:
        return stored
    more = dataclasses.replace(stored.its, epochs=given.its.epochs)
    grown = dataclasses.replace(stored, its=more)
    if grown != given or given.its.epochs < stored.its.epochs:
        a, b = flatten(given), flatten(stored)
        diff = sorted(k for k in a if a[k] != b.get(k))
        raise ConfigError(
            f"{where}: the config differs from the stored one in {diff}; only its.epochs "
            "may change on resume, and only upwards"
        )
    return given
