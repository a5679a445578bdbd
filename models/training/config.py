"""The training configs of the pure core: what one layer, pretraining or an ITS run
trains on and how. ``pipeline/config.py`` composes them with the Ray shell's own
section into the TOML file a run reads.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from typing import Literal, get_args

import torch

from models.configs import ConfigError
from models.lower.attention_model import LowerModelConfig
from models.lower.subproblems import LAYOUTS, Layout
from models.precision import PRECISIONS
from models.problem.missions import MissionSpec
from models.training.reinforce import OptimConfig
from models.upper.allocation_model import UpperModelConfig, check_temperature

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


@dataclass(frozen=True)
class ITSProblemConfig:
    """U{V}-N{N}: N uniform tasks, V UAVs, D. The lower layer pretrains on OP-n with
    n = ``pretrain_tasks`` (0: N // V, the mean subset size).

    ``instances`` names a stored instance set (``file:///abs/path/maps.zarr``, made by
    ``dldrl generate --out maps.zarr`` or ``dldrl convert``) that the upper layer
    trains on, and the lower layer's data are rolled out on, instead of the uniform
    generator; its instances keep their own D, and ``max_distance`` is then the D of
    the lower layer's pretraining on uniform OP-n only. See
    :mod:`models.training.stored_instances`.
    """

    n_tasks: int = 80
    n_uavs: int = 4
    max_distance: float = 2.0
    pretrain_tasks: int = 0
    instances: str = ""
    #: ``[problem.mission]``: train on seeded missions (:mod:`models.problem.missions`:
    #: prizes, per-UAV ranges, end depots, fleets of ``fleet[0]..fleet[1]`` UAVs)
    #: instead of the paper's uniform instances; ``n_uavs`` is then the largest fleet.
    mission: MissionSpec | None = None

    def __post_init__(self) -> None:
        if self.n_tasks < 1 or self.n_uavs < 1:
            raise ValueError("problem: n_tasks and n_uavs must be >= 1")
        if self.mission is not None:
            if self.n_uavs != self.mission.fleet[1]:
                raise ValueError(
                    f"problem: n_uavs ({self.n_uavs}) must be the largest fleet of "
                    f"problem.mission.fleet ({self.mission.fleet[1]})"
                )
            if self.instances:
                raise ValueError("problem: instances and mission cannot both be given")
        if not (self.max_distance > 0 and math.isfinite(self.max_distance)):
            raise ValueError("problem: max_distance must be > 0")
        if self.pretrain_tasks < 0:
            raise ValueError("problem: pretrain_tasks must be >= 0")
        check_instances_uri(self.instances)

    @property
    def lower_tasks(self) -> int:
        return self.pretrain_tasks or max(1, self.n_tasks // self.n_uavs)


def check_instances_uri(uri: str) -> None:
    """Raise ValueError unless ``uri`` is empty or a filesystem URI; a ``file://``
    one must name an absolute path (actors and Ray jobs run elsewhere)."""
    if not uri:
        return
    scheme, sep, rest = uri.partition("://")
    if not sep or not scheme:
        raise ValueError(
            f"problem: instances must be a URI such as 'file:///abs/path/maps.zarr', got {uri!r}"
        )
    if scheme == "file" and not rest.startswith("/"):
        raise ValueError(f"problem: instances {uri!r} must name an absolute path (file:///...)")


def upper_optim_default() -> OptimConfig:
    return OptimConfig(lr=1e-4, lr_decay=0.995, max_grad_norm=3.0)


@dataclass(frozen=True)
class LayerTrainConfig:
    """How one layer is trained inside ITS: data per epoch, batch, optimiser, baseline."""

    epoch_size: int = 1_280_000
    batch_size: int = 512
    val_size: int = 1000
    optim: OptimConfig = field(default_factory=OptimConfig)
    baseline: BaselineConfig = field(default_factory=BaselineConfig)
    #: Sampling temperature of the training rollouts (the policy they are drawn from
    #: and scored by is softmax(logits / temperature)); 1 is the paper. Only the
    #: upper layer takes another value.
    temperature: float = 1.0
    #: Weight of the entropy bonus in the REINFORCE loss (loss minus this times the
    #: mean entropy of the training rollouts, in nats summed over the N allocation
    #: steps); 0, the paper, turns it off. Only the upper layer takes another value.
    entropy_bonus: float = 0.0

    def __post_init__(self) -> None:
        for name in ("epoch_size", "batch_size", "val_size"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1")
        check_temperature(self.temperature)
        if not (self.entropy_bonus >= 0 and math.isfinite(self.entropy_bonus)):
            raise ValueError(f"entropy_bonus must be finite and >= 0, got {self.entropy_bonus}")


def upper_train_default() -> LayerTrainConfig:
    return LayerTrainConfig(optim=upper_optim_default())


@dataclass(frozen=True)
class TrainingSetup:
    """What both layers of an ITS run train with: the problem, the two architectures,
    each layer's data/optimiser/baseline, seeds, device and arithmetic.

    The pure layer logic (:mod:`models.training.layers`) takes this, not the whole
    run config: the schedule and the Ray shell's settings are not its business.
    ``lower_init``/``upper_init`` name checkpoints whose weights the caller loads
    (:mod:`storage.model_files`) and hands to :func:`~models.training.layers.build_models`.
    """

    problem: ITSProblemConfig = field(default_factory=ITSProblemConfig)
    upper_model: UpperModelConfig = field(default_factory=UpperModelConfig)
    lower_model: LowerModelConfig = field(default_factory=LowerModelConfig)
    upper: LayerTrainConfig = field(default_factory=upper_train_default)
    lower: LayerTrainConfig = field(default_factory=LayerTrainConfig)
    seed: int = 0
    val_seed: int = 4321
    device: str = "cpu"
    threads: int = 0
    #: Autocast of both layers' training forward passes (``auto``: bf16 where the
    #: CPU has AMX-BF16 or AVX512-BF16, or on a CUDA GPU with bf16; see
    #: :mod:`models.precision`). Weights, gradients and Adam stay fp32.
    precision: str = "auto"
    layout: Layout = "compact"
    #: Optional lower-layer checkpoint (from ``dldrl pretrain``) whose weights the
    #: lower model starts from; set ``its.pretrain_epochs = 0`` to skip pretraining.
    lower_init: str = ""
    #: Optional DL-DRL checkpoint whose upper weights the upper model starts from
    #: (fine-tuning a model trained at a smaller N; same architecture and V).
    upper_init: str = ""

    def __post_init__(self) -> None:
        missions = self.problem.mission is not None
        if missions != (self.upper_model.kind == "fleet"):
            raise ValueError(
                "upper_model.kind = 'fleet' trains on missions and missions train it: set "
                "both [problem.mission] and upper_model.kind = 'fleet', or neither"
            )
        if missions and not self.lower_model.mission:
            raise ValueError("[problem.mission] needs lower_model.mission = true (end depots)")
        if not missions and self.upper_model.n_uavs != self.problem.n_uavs:
            raise ValueError(
                f"upper_model.n_uavs ({self.upper_model.n_uavs}) must equal problem.n_uavs "
                f"({self.problem.n_uavs})"
            )
        if self.lower.temperature != 1.0:
            raise ValueError(
                f"lower.temperature must be 1 (only the upper layer samples at a "
                f"temperature), got {self.lower.temperature}"
            )
        if self.lower.entropy_bonus != 0.0:
            raise ValueError(
                f"lower.entropy_bonus must be 0 (only the upper layer's rollouts report "
                f"their entropy), got {self.lower.entropy_bonus}"
            )
        require_precision(self.precision, "precision")
        if self.layout not in LAYOUTS:
            raise ValueError(f"layout must be one of {LAYOUTS}")
        if self.threads < 0:
            raise ValueError("threads must be >= 0")
        if not DEVICE_PATTERN.fullmatch(self.device):
            raise ValueError(f"device must be 'cpu' or 'cuda[:k]', got {self.device!r}")
