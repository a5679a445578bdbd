"""Each layer's training inside ITS, as one object per layer (pure: no Ray, no MLflow).

:class:`UpperLayer` holds the allocation policy, a frozen copy of the lower model
that routes its allocations, and its REINFORCE trainer. :class:`LowerLayer` holds
the routing model, a copy of the upper policy (to draw allocation-based evaluation
sets for its baseline) and its trainer. The single-process executor
(:mod:`pipeline.its.local`) keeps one of each in memory and shares the lower model
between them; the Ray learners (:mod:`workers.learner`) keep one each and exchange
weights at the schedule's synchronisation points (``refresh_baseline`` and
``generate_lower_data``), which is where the shared model would have changed.

Both layers draw their upper instances (epochs, baseline evaluation sets,
validation) from the uniform generator, or, when the setup names a stored set
(``problem.instances``), from the :class:`~models.training.stored_instances.
StoredInstances` the caller opened and passes in.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from typing import Any, cast

import numpy as np
import torch
from torch import nn

from models.dldrl import DLDRLPolicy, UpperPolicy, allocated_subsets
from models.lower.attention_model import AttentionModel, mission_weights
from models.lower.dataset import UniformOPDataset
from models.lower.subproblems import Layout, SubproblemBatch
from models.seeding import derive_seed
from models.training.baseline_factory import build_baseline
from models.training.baselines import RolloutBaseline, WarmupBaseline, greedy_costs
from models.training.config import TrainingSetup, require_device
from models.training.imitation import ImitationSettings, LowerLabels, UpperLabels
from models.training.imitation_layers import (
    LayerImitation,
    imitate_lower_epoch,
    imitate_upper_epoch,
)
from models.training.protocols import Dataset
from models.training.reinforce import ReinforceTrainer
from models.training.stored_instances import StoredInstances
from models.upper.dataset import MissionInstanceDataset, UniformInstanceDataset
from models.upper.fleet_model import FleetAllocationPolicy, build_upper, fleet_weights

#: The upper layer's instances: the paper's uniform ones (also the stored sets'), or missions.
UpperData = UniformInstanceDataset | MissionInstanceDataset

# Stream keys for derive_seed: each kind of data has its own stream.
PRETRAIN, UPPER, UPPER_EVAL, LOWER_EVAL, SHUFFLE = 11, 12, 13, 14, 15


def build_models(
    setup: TrainingSetup,
    lower_init: dict[str, torch.Tensor] | None = None,
    upper_init: dict[str, torch.Tensor] | None = None,
) -> tuple[UpperPolicy, AttentionModel]:
    """Both layers' initial weights: the same on every process for the same setup.

    ``lower_init``/``upper_init`` are the weights of ``setup.lower_init`` and
    ``setup.upper_init`` when the caller loaded them (``storage.model_files.
    init_weights``); they are left out when a checkpoint is restored over the
    weights anyway.
    """
    if setup.threads:
        torch.set_num_threads(setup.threads)
    require_device(setup.device, "device")
    torch.manual_seed(setup.seed)
    upper = build_upper(setup.upper_model).to(setup.device)
    lower = AttentionModel(setup.lower_model).to(setup.device)
    if lower_init is not None:
        if setup.lower_model.mission:  # a paper model's weights start a mission model
            lower_init = mission_weights(lower_init)
        lower.load_state_dict(lower_init)
    if upper_init is not None:
        if isinstance(upper, FleetAllocationPolicy) and "project_subsets.weight" in upper_init:
            upper_init = fleet_weights(upper_init, upper.state_dict())  # its encoder only
        upper.load_state_dict(upper_init)
    return upper, lower


def upper_instances(config: TrainingSetup, count: int, seed: int) -> UpperData:
    """``count`` instances of the run's distribution: uniform, or missions."""
    p = config.problem
    if p.mission is not None:
        return MissionInstanceDataset.generate(p.n_tasks, count, seed, p.mission, config.device)
    return UniformInstanceDataset.generate(p.n_tasks, count, seed, p.max_distance, config.device)


def upper_epoch_data(
    config: TrainingSetup, epoch: int, stored: StoredInstances | None = None
) -> UpperData:
    """Upper epoch ``epoch``'s instances; the rollout shards of that epoch are the
    same instances (both use the block-seeded generator with this seed, or the same
    stream positions of the stored set)."""
    if stored is not None:
        return stored.epoch(epoch, config.upper.epoch_size, config.device)
    return upper_instances(config, config.upper.epoch_size, upper_epoch_seed(config, epoch))


def check_stored(config: TrainingSetup, stored: StoredInstances | None) -> None:
    """A setup that names a stored set trains on it, and only then: never silently
    on the uniform generator instead."""
    if bool(config.problem.instances) != (stored is not None):
        raise ValueError(
            f"problem.instances is {config.problem.instances!r} but the layer was given "
            f"{'no' if stored is None else 'a'} stored instance set"
        )
    if stored is not None and (
        stored.n_tasks != config.problem.n_tasks or stored.val_size != config.upper.val_size
    ):
        raise ValueError(
            f"{stored.where}: N = {stored.n_tasks} and val_size = {stored.val_size} "
            f"disagree with problem.n_tasks = {config.problem.n_tasks} and "
            f"upper.val_size = {config.upper.val_size}"
        )


def upper_epoch_seed(config: TrainingSetup, epoch: int) -> int:
    return derive_seed(config.seed, UPPER, epoch)


def allocate_subsets(
    upper: UpperPolicy,
    data: UpperData,
    layout: Layout,
    limit: int | None = None,
    decode: str = "greedy",
    seed: int = 0,
) -> SubproblemBatch:
    """Roll ``upper`` over ``data`` and return the V*len(data) UAV subsets."""
    device = next(upper.parameters()).device
    gen = torch.Generator(device=device).manual_seed(seed)
    upper.eval()
    parts = []
    with torch.no_grad():
        for start in range(0, len(data), 256):
            b = data.batch(np.arange(start, min(start + 256, len(data))))
            parts.append(allocated_subsets(upper, b, decode, gen, layout))
    merged = concat_subsets(parts, layout)
    if limit is not None and merged.size > limit:
        merged = merged.index(torch.arange(limit, device=merged.coords.device))
    return merged


def concat_subsets(parts: list[SubproblemBatch], layout: Layout) -> SubproblemBatch:
    """Concatenate padded batches, re-padding compact ones to a common width."""
    width = max(p.n_slots for p in parts)

    def pad(t: torch.Tensor, w: int, value: float | int | bool) -> torch.Tensor:
        extra = w - t.shape[1]
        if extra == 0:
            return t
        fill = torch.full((t.shape[0], extra, *t.shape[2:]), value, dtype=t.dtype, device=t.device)
        return torch.cat([t, fill], dim=1)

    return SubproblemBatch(
        coords=torch.cat([pad(p.coords, width + 1, 0.0) for p in parts]),
        prizes=torch.cat([pad(p.prizes, width + 1, 0.0) for p in parts]),
        node_valid=torch.cat([pad(p.node_valid, width + 1, layout == "nslot") for p in parts]),
        choosable=torch.cat([pad(p.choosable, width + 1, False) for p in parts]),
        max_length=torch.cat([p.max_length for p in parts]),
        task_ids=torch.cat([pad(p.task_ids, width, -1) for p in parts]),
        end=None if any(p.end is None for p in parts) else torch.cat([p.ends() for p in parts]),
    )


def batch_tensors(b: SubproblemBatch) -> dict[str, torch.Tensor]:
    return {
        "coords": b.coords,
        "prizes": b.prizes,
        "node_valid": b.node_valid,
        "choosable": b.choosable,
        "max_length": b.max_length,
        "task_ids": b.task_ids,
        **({} if b.end is None else {"end": b.end}),
    }


class TensorDataset:
    """A fixed, padded batch of lower subproblems usable as a trainer dataset."""

    def __init__(self, batch: SubproblemBatch) -> None:
        self.data = batch

    def __len__(self) -> int:
        return self.data.size

    def batch(self, idx: np.ndarray) -> SubproblemBatch:
        return self.data.index(torch.from_numpy(idx).to(self.data.coords.device))

    def state_dict(self) -> dict[str, torch.Tensor]:
        """The tensors; a baseline stores them because they cannot be redrawn."""
        return batch_tensors(self.data)

    @classmethod
    def from_state_dict(cls, state: dict[str, torch.Tensor]) -> TensorDataset:
        return cls(SubproblemBatch(**state))


class StoredUniformOP(UniformOPDataset):
    """A uniform OP evaluation set that a baseline stores whole in its checkpoint.

    The lower layer's evaluation set is uniform OP until the upper layer has
    produced allocations, and allocation-based after; which one the k-th set is
    depends on *when* it was drawn, so it cannot be redrawn from k on resume.
    """

    def state_dict(self) -> dict[str, Any]:
        return {"coords": torch.from_numpy(self.coords), "max_distance": self.max_distance}


def restore_eval_set(state: dict[str, Any], device: str) -> Dataset[Any]:
    if "max_distance" in state:
        return StoredUniformOP(state["coords"].numpy(), float(state["max_distance"]), device)
    return TensorDataset.from_state_dict({k: v.to(device) for k, v in state.items()})


def _per_step(batch_size: int, trainer: ReinforceTrainer[Any]) -> int:
    """Instances per step: a baseline with K samples per instance divides the batch."""
    return max(1, batch_size // trainer.baseline.samples)


class UpperLayer:
    """The allocation policy and its trainer; the lower model inside is frozen.

    ``wrap`` turns the trained module into the one that computes training rollouts
    (a data-parallel learner passes DistributedDataParallel) on ``rank`` of ``world``;
    ``instances`` is the stored set that ``config.problem.instances`` names.
    """

    def __init__(
        self,
        config: TrainingSetup,
        upper: UpperPolicy,
        lower: AttentionModel,
        wrap: Callable[[nn.Module], nn.Module] | None = None,
        rank: int = 0,
        world: int = 1,
        instances: StoredInstances | None = None,
    ) -> None:
        check_stored(config, instances)
        self.config = config
        self.instances = instances
        self.upper, self.lower = upper, lower
        self.policy = DLDRLPolicy(upper, lower, config.layout, config.upper.temperature)
        self.trainer: ReinforceTrainer[Any] = ReinforceTrainer(
            self.policy,
            build_baseline(config.upper.baseline, self.policy, self._eval_set, 256),
            config.upper.optim,
            config.seed,
            parameters=self.policy.trainable_parameters(),
            forward=None if wrap is None else wrap(self.policy),
            rank=rank,
            world=world,
            precision=config.precision,
            entropy_bonus=config.upper.entropy_bonus,
        )
        self.imitation = LayerImitation(upper, config.seed + 2, config.precision)

    def _eval_set(self, k: int) -> UpperData:
        size, seed = (
            self.config.upper.baseline.eval_size,
            derive_seed(self.config.seed, UPPER_EVAL, k),
        )
        if self.instances is not None:
            return self.instances.eval_set(seed, size, self.config.device)
        return upper_instances(self.config, size, seed)

    def validation(self) -> UpperData:
        """The validation set: the uniform one of ``val_seed``, or the stored set's
        held-out tail."""
        if self.instances is not None:
            return self.instances.validation(self.config.device)
        return upper_instances(self.config, self.config.upper.val_size, self.config.val_seed)

    def train_epoch(self, epoch: int) -> dict[str, float]:
        stats = self.trainer.train_epoch(
            upper_epoch_data(self.config, epoch, self.instances),
            _per_step(self.config.upper.batch_size, self.trainer),
        )
        metrics = stats.metrics("upper")
        metrics["upper/val_greedy_objective"] = -float(
            greedy_costs(self.policy, self.validation(), 256).mean()
        )
        rollout = self._rollout()
        if stats.baseline_updated and rollout is not None:
            # The new baseline (this epoch's policy) on its new evaluation set: what a
            # later refresh with a retrained lower layer must beat (pipeline.tracking).
            metrics["baseline/upper_eval_objective"] = -float(rollout.values.mean())
        return metrics

    def imitate_epoch(self, labels: UpperLabels, settings: ImitationSettings) -> dict[str, float]:
        """One imitation epoch on teacher allocations, then the greedy validation."""
        metrics = imitate_upper_epoch(self.imitation, self.upper, labels, settings)
        metrics["upper/val_greedy_objective"] = -float(
            greedy_costs(self.policy, self.validation(), 256).mean()
        )
        return metrics

    def adopt_baseline(self) -> dict[str, float]:
        """Make the current pair (the imitated one) the rollout baseline: the REINFORCE
        epochs after imitation must beat it, not the policy from before."""
        rollout = self._rollout()
        if rollout is None:
            return {}
        rollout.set_policy(self.policy, -1)
        return {"baseline/upper_eval_objective": -float(rollout.values.mean())}

    def _rollout(self) -> RolloutBaseline[Any] | None:
        bl = self.trainer.baseline
        rollout = bl.rollout if isinstance(bl, WarmupBaseline) else bl
        return rollout if isinstance(rollout, RolloutBaseline) else None

    def baseline_upper(self) -> nn.Module:
        """The upper policy the rollout baseline holds (the last one it accepted), or
        the trained one when the baseline is not a rollout."""
        rollout = self._rollout()
        if rollout is None:
            return self.upper
        return cast(nn.Module, rollout.policy.upper)  # type: ignore[attr-defined]

    def set_lower(self, state: dict[str, torch.Tensor]) -> None:
        self.lower.load_state_dict(state)
        self.lower.eval()

    def refresh_baseline(self) -> dict[str, float]:
        """Give the baseline's frozen policy the current lower model, and revalue."""
        rollout = self._rollout()
        if rollout is None:
            return {}
        rollout.policy.load_lower(self.lower.state_dict())  # type: ignore[attr-defined]
        rollout.revalue()
        return {"baseline/upper_eval_objective": -float(rollout.values.mean())}

    def allocate(self, data: UpperData, limit: int, seed: int) -> SubproblemBatch:
        return allocate_subsets(self.upper, data, self.config.layout, limit, "greedy", seed)

    def state_dict(self) -> dict[str, Any]:
        return {
            "upper": self.upper.state_dict(),
            "lower": self.lower.state_dict(),
            "trainer": self.trainer.state_dict(),
            "imitation": self.imitation.state_dict(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.lower.load_state_dict(state["lower"])
        self.trainer.load_state_dict(state["trainer"])  # also the upper's weights
        self.imitation.load_state_dict(state.get("imitation"))
        self.lower.eval()


class LowerLayer:
    """The routing model and its trainer.

    Its baseline evaluates on uniform OP until the lower layer first trains on the
    upper policy's allocations (``use_allocations``), and on allocations of the
    current upper policy after that, as the paper's ITS asks (allocations of the
    stored set's training instances when ``instances`` is given).
    """

    def __init__(
        self,
        config: TrainingSetup,
        lower: AttentionModel,
        upper: UpperPolicy,
        wrap: Callable[[nn.Module], nn.Module] | None = None,
        rank: int = 0,
        world: int = 1,
        instances: StoredInstances | None = None,
    ) -> None:
        check_stored(config, instances)
        self.config = config
        self.instances = instances
        self.lower, self.upper = lower, upper
        self.use_allocations = False
        dev = config.device
        self.trainer: ReinforceTrainer[Any] = ReinforceTrainer(
            lower,
            build_baseline(
                config.lower.baseline,
                lower,
                self._eval_set,
                1024,
                lambda state: restore_eval_set(state, dev),
            ),
            config.lower.optim,
            config.seed + 1,
            forward=None if wrap is None else wrap(lower),
            rank=rank,
            world=world,
            precision=config.precision,
        )
        self.imitation = LayerImitation(lower, config.seed + 3, config.precision)

    def _eval_set(self, k: int) -> Dataset[Any]:
        cfg, p = self.config, self.config.problem
        size = cfg.lower.baseline.eval_size
        if not self.use_allocations:
            return StoredUniformOP.generate(
                p.lower_tasks,
                size,
                derive_seed(cfg.seed, LOWER_EVAL, k),
                p.max_distance,
                cfg.device,
            )
        seed = derive_seed(cfg.seed, UPPER_EVAL, 10_000 + k)
        data = (
            self.instances.eval_set(seed, size, cfg.device)
            if self.instances is not None
            else upper_instances(cfg, size, seed)
        )
        return TensorDataset(allocate_subsets(self.upper, data, cfg.layout, size))

    def pretrain_epoch(self, lower_epoch: int) -> dict[str, float]:
        cfg, p = self.config, self.config.problem
        data = UniformOPDataset.generate(
            p.lower_tasks,
            cfg.lower.epoch_size,
            derive_seed(cfg.seed, PRETRAIN, lower_epoch),
            p.max_distance,
            cfg.device,
        )
        return self.train_chunks([data])

    def train_chunks(self, chunks: Iterable[Dataset[Any]]) -> dict[str, float]:
        stats = self.trainer.train_chunks(
            chunks, _per_step(self.config.lower.batch_size, self.trainer)
        )
        self.lower.eval()
        return stats.metrics("lower")

    def set_upper(self, state: dict[str, torch.Tensor]) -> None:
        self.upper.load_state_dict(state)
        self.upper.eval()

    def imitate_epoch(self, labels: LowerLabels, settings: ImitationSettings) -> dict[str, float]:
        """One imitation epoch on teacher routes, then the pair's greedy validation
        objective (this layer's copy of the upper policy allocates)."""
        metrics = imitate_lower_epoch(self.imitation, self.lower, labels, settings)
        cfg = self.config
        val = (
            self.instances.validation(cfg.device)
            if self.instances is not None
            else upper_instances(cfg, cfg.upper.val_size, cfg.val_seed)
        )
        pair = DLDRLPolicy(self.upper, self.lower, cfg.layout)
        metrics["lower/val_greedy_objective"] = -float(greedy_costs(pair, val, 256).mean())
        return metrics

    def state_dict(self) -> dict[str, Any]:
        return {
            "lower": self.lower.state_dict(),
            "upper": self.upper.state_dict(),
            "trainer": self.trainer.state_dict(),
            "use_allocations": self.use_allocations,
            "imitation": self.imitation.state_dict(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.upper.load_state_dict(state["upper"])
        self.use_allocations = bool(state["use_allocations"])
        self.trainer.load_state_dict(state["trainer"])
        self.imitation.load_state_dict(state.get("imitation"))
        self.lower.eval()
