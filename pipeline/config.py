"""The ITS run's configuration: the training configs of the core plus the Ray shell's.

An ``its_*.toml`` file is one :class:`ITSRunConfig`. Its training sections are the
pure core's (:mod:`models.training.config`); ``[pipeline]`` says how the Ray
executor spreads the run over actors. Loading and validation are
:mod:`models.configs`: unknown keys and wrong types are errors that name the file,
section and key.
"""

from __future__ import annotations

import dataclasses
import re
from dataclasses import dataclass, field

from models.configs import ConfigError, flatten
from models.training.config import (
    TrainingSetup,
)
from models.training.imitation import ImitationSettings, LowerImitation, UpperImitation
from models.training.its_schedule import ITSConfig
from models.training.reinforce import OptimConfig
from pipeline.labels.teacher import Teacher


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
    #: Also register a version at every upper-baseline improvement, not only at the
    #: end (false keeps a short demo run to one version per run).
    register_improvements: bool = True
    #: Also register the pair with the best greedy validation so far, under the
    #: ``best-val`` alias (RL4CO's and Lightning's best checkpoint). ``@champion``
    #: stays the rollout baseline's choice.
    register_best_val: bool = True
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
class ImitateConfig:
    """The ``[imitate]`` section: who teaches, on what, and how each layer imitates.

    The schedule's ``its.imitate_upper_epochs`` / ``imitate_lower_epochs`` say how
    long (0, the default: the paper's ITS, and this section is unused). ``teacher``
    solves ``instances`` uniform instances of ``seed`` (the upper labels);
    ``subset_teacher`` routes each UAV's subset of the upper policy's own greedy
    allocations of ``lower_instances`` instances (the lower labels). Label shards
    hold ``shard_instances`` instances; they go to ``label_store`` (a directory or
    filesystem URI; empty: beside the run), where a ``dldrl labels`` run with the
    same settings has already written them. ``workers`` Ray label workers write
    them in a distributed run (0: as many as ``pipeline.rollout_workers``).
    """

    teacher: Teacher = field(default_factory=Teacher)
    subset_teacher: Teacher = field(default_factory=lambda: Teacher(time_limit=0.02))
    seed: int = 9101
    instances: int = 3000
    lower_instances: int = 1000
    shard_instances: int = 100
    label_store: str = ""
    workers: int = 0
    upper: UpperImitation = field(default_factory=UpperImitation)
    lower: LowerImitation = field(default_factory=LowerImitation)
    upper_optim: OptimConfig = field(default_factory=lambda: ImitationSettings().upper_optim)
    lower_optim: OptimConfig = field(default_factory=lambda: ImitationSettings().lower_optim)
    upper_batch_size: int = 64
    lower_batch_size: int = 256
    #: Add the subsets of the teacher's own allocations of the upper labels, with its
    #: routes, to the lower labels (no extra solving).
    lower_teacher_subsets: bool = False

    def __post_init__(self) -> None:
        for name in ("instances", "lower_instances", "shard_instances"):
            if getattr(self, name) < 1:
                raise ValueError(f"imitate: {name} must be >= 1")
        if self.seed < 0 or self.workers < 0:
            raise ValueError("imitate: seed and workers must be >= 0")
        _ = self.settings  # the batch sizes' checks

    @property
    def settings(self) -> ImitationSettings:
        """What the layers' trainers need (the pure core's view of this section)."""
        return ImitationSettings(
            self.upper,
            self.lower,
            self.upper_optim,
            self.lower_optim,
            self.upper_batch_size,
            self.lower_batch_size,
            self.lower_teacher_subsets,
        )


@dataclass(frozen=True)
class ITSRunConfig(TrainingSetup):
    """A whole DL-DRL training: both layers under the ITS schedule.

    The fields the layers train with are :class:`TrainingSetup`'s (one flat TOML
    file: ``seed``, ``[problem]``, ``[upper]`` ...); a run adds the schedule, how the
    lower-layer data are decoded, and the Ray shell's section.
    """

    its: ITSConfig = field(default_factory=ITSConfig)
    lower_data_decode: str = "sample"
    pipeline: PipelineConfig = field(default_factory=PipelineConfig)
    imitate: ImitateConfig = field(default_factory=ImitateConfig)

    @property
    def training(self) -> TrainingSetup:
        """The run's :class:`TrainingSetup` alone, without the schedule, the
        lower-data decode and the Ray shell's section (what the learners get)."""
        names = [f.name for f in dataclasses.fields(TrainingSetup)]
        return TrainingSetup(**{name: getattr(self, name) for name in names})

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.lower_data_decode not in ("sample", "greedy"):
            raise ValueError("lower_data_decode must be 'sample' or 'greedy'")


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
