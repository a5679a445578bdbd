"""Training-step throughput of either layer, in the trainer's own precision.

One measured step is :meth:`ReinforceTrainer._step` exactly as training runs it
(sampled rollouts under the trainer's autocast, the loss, backward, gradient
clipping, Adam), with the exponential baseline so that no per-epoch rollout
pass is mixed into the timing (the rollout baseline's greedy pass runs once per
epoch, under the same autocast).

* upper: B uniform U{V}-N{N} instances, the allocation policy plus a frozen
  lower model (random weights: speed does not depend on them).
* lower: B single-UAV subsets, those of uniformly random V-way allocations of
  N-task instances, padded as the ITS lower data is (compact layout).

Both are measured with fresh, identically seeded models, so the fast and the
reference step see the same work. ``dldrl bench train`` prints the result.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import torch

from models.dldrl import DLDRLPolicy
from models.lower.attention_model import AttentionModel
from models.lower.subproblems import Subproblem, SubproblemBatch, pad_subproblems
from models.precision import resolve_precision
from models.problem.generate import uniform_coords
from models.training.baselines import ExponentialBaseline
from models.training.reinforce import OptimConfig, ReinforceTrainer
from models.upper.allocation_model import AllocationPolicy, UpperModelConfig
from models.upper.dataset import UniformInstanceDataset

Layer = Literal["upper", "lower"]
LAYERS: tuple[Layer, ...] = ("upper", "lower")


@dataclass(frozen=True)
class StepSpeed:
    """Instances (upper) or subsets (lower) per second of training steps."""

    layer: Layer
    precision: Literal["fp32", "bf16"]
    inst_per_s: float
    steps: int


def allocation_subsets(batch: int, n_tasks: int, n_uavs: int, seed: int) -> list[Subproblem]:
    """``batch`` UAV subsets of uniformly random allocations of ``n_tasks`` tasks."""
    rng = np.random.default_rng(seed)
    coords = uniform_coords(seed, 0, -(-batch // n_uavs), n_tasks)
    subs = []
    for c in coords:
        owner = rng.integers(0, n_uavs, size=n_tasks)
        for v in range(n_uavs):
            ids = np.flatnonzero(owner == v)
            subs.append(Subproblem(c[0], c[1:][ids], np.ones(len(ids)), 2.0, ids))
    return subs[:batch]


class _Subsets:
    """A fixed padded subset batch as a trainer dataset."""

    def __init__(self, batch: SubproblemBatch) -> None:
        self._batch = batch

    def __len__(self) -> int:
        return self._batch.size

    def batch(self, idx: np.ndarray) -> SubproblemBatch:
        return self._batch.index(torch.as_tensor(idx, device=self._batch.coords.device))


def _trainer(
    layer: Layer, n_tasks: int, n_uavs: int, batch: int, precision: str, device: str
) -> tuple[ReinforceTrainer[Any], Any]:
    """A fresh seed-0 trainer of ``layer`` and the ``batch`` instances one step trains on."""
    torch.manual_seed(0)
    lower = AttentionModel().to(device)
    if layer == "upper":
        upper = AllocationPolicy(UpperModelConfig(n_uavs)).to(device)
        policy = DLDRLPolicy(upper, lower)
        trainer: ReinforceTrainer[Any] = ReinforceTrainer(
            policy,
            ExponentialBaseline(),
            OptimConfig(1e-4, 0.995, 3.0),
            seed=0,
            parameters=policy.trainable_parameters(),
            precision=precision,
        )
        return trainer, UniformInstanceDataset.generate(n_tasks, batch, 0, device=device)
    trainer = ReinforceTrainer(
        lower, ExponentialBaseline(), OptimConfig(), seed=0, precision=precision
    )
    padded = pad_subproblems(allocation_subsets(batch, n_tasks, n_uavs, 0), "compact")
    return trainer, _Subsets(padded.to(device))


def measure_step(
    layer: Layer,
    n_tasks: int,
    n_uavs: int,
    batch: int,
    precision: str,
    steps: int = 3,
    device: str = "cpu",
) -> StepSpeed:
    """Mean throughput over ``steps`` training steps after one warm-up step."""
    if layer not in LAYERS:
        raise ValueError(f"layer must be one of {LAYERS}, got {layer!r}")
    for name, value in (("n_tasks", n_tasks), ("n_uavs", n_uavs), ("batch", batch)):
        if value < 1:
            raise ValueError(f"{name} must be >= 1, got {value}")
    if steps < 1:
        raise ValueError(f"steps must be >= 1, got {steps}")
    trainer, data = warm_trainer(layer, n_tasks, n_uavs, batch, precision, device)
    seconds = time_steps(trainer, data, steps, device)
    return StepSpeed(layer, trainer.precision, len(data) * steps / seconds, steps)


def warm_trainer(
    layer: Layer, n_tasks: int, n_uavs: int, batch: int, precision: str, device: str
) -> tuple[ReinforceTrainer[Any], Any]:
    """:func:`_trainer` in training mode after one warm-up step (allocator, autocast
    caches), so that the next steps run at their steady rate."""
    trainer, data = _trainer(layer, n_tasks, n_uavs, batch, precision, device)
    trainer.policy.train()
    trainer._step(data, np.arange(len(data)), None)
    return trainer, data


def time_steps(trainer: ReinforceTrainer[Any], data: Any, steps: int, device: str) -> float:
    """Wall seconds of ``steps`` training steps of ``trainer`` on all of ``data``."""
    idx = np.arange(len(data))
    if device.startswith("cuda"):
        torch.cuda.synchronize()
    t0 = time.perf_counter()
    for _ in range(steps):
        trainer._step(data, idx, None)
    if device.startswith("cuda"):
        torch.cuda.synchronize()
    return time.perf_counter() - t0


def compare_steps(
    layer: Layer, n_tasks: int, n_uavs: int, batch: int, steps: int = 3, device: str = "cpu"
) -> dict[str, Any]:
    """The shipped step (``auto`` precision) and the fp32 reference, side by side."""
    fast = measure_step(layer, n_tasks, n_uavs, batch, "auto", steps, device)
    reference = measure_step(layer, n_tasks, n_uavs, batch, "fp32", steps, device)
    return {
        "layer": layer,
        "tasks": n_tasks,
        "uavs": n_uavs,
        "batch": batch,
        "device": device,
        "fast_inst_per_s": round(fast.inst_per_s, 1),
        "reference_inst_per_s": round(reference.inst_per_s, 1),
        "threads": torch.get_num_threads(),
        "bf16": resolve_precision("auto", device) == "bf16",
    }
