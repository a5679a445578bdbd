"""REINFORCE with a baseline (paper eq. 19), for either layer.

loss = mean over instances and samples of (cost - baseline) * log p(solution),
minus ``entropy_bonus`` times the mean entropy of the sampled solutions' steps when
that bonus is on (not in the paper; off by default).

The trainer owns the optimiser (Adam with a per-epoch exponential learning-rate
decay and gradient-norm clipping), the baseline and every random generator it uses,
so that :meth:`ReinforceTrainer.state_dict` captures everything needed to resume an
interrupted training exactly. It never reseeds a generator: the authors' code
reseeds inside its cost function, which makes every epoch reuse the same instances.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any, Generic

import numpy as np
import torch
from torch import nn

from models.allocator import release_freed_memory
from models.precision import autocast, resolve_precision
from models.training.baselines import Baseline
from models.training.protocols import BatchT, Dataset


@dataclass(frozen=True)
class OptimConfig:
    """Adam settings of one layer (paper V-A: lower 1e-4/1.0/1.0, upper 1e-4/0.995/3.0)."""

    lr: float = 1e-4
    lr_decay: float = 1.0
    max_grad_norm: float = 1.0

    def __post_init__(self) -> None:
        if not (self.lr > 0 and math.isfinite(self.lr)):
            raise ValueError(f"optim: lr must be > 0, got {self.lr}")
        if not 0 < self.lr_decay <= 1:
            raise ValueError(f"optim: lr_decay must be in (0, 1], got {self.lr_decay}")
        if not self.max_grad_norm > 0:  # also rejects NaN, which makes every gradient NaN
            raise ValueError(f"optim: max_grad_norm must be > 0, got {self.max_grad_norm}")


def adam_with_decay(
    parameters: list[nn.Parameter], optim: OptimConfig
) -> tuple[torch.optim.Adam, torch.optim.lr_scheduler.LambdaLR]:
    """Adam at ``optim.lr`` and its per-epoch decay by ``optim.lr_decay`` (step the
    scheduler once an epoch)."""
    optimizer = torch.optim.Adam(parameters, lr=optim.lr)
    decay = optim.lr_decay
    return optimizer, torch.optim.lr_scheduler.LambdaLR(optimizer, lambda epoch: decay**epoch)


@dataclass(frozen=True)
class EpochStats:
    """One epoch of training, in the trainer's costs; :meth:`metrics` emits the vocabulary."""

    epoch: int
    cost: float
    loss: float
    grad_norm: float
    lr: float
    instances: int
    seconds: float
    baseline_updated: bool
    baseline_p_value: float | None
    candidate_cost: float | None
    #: Mean entropy (nats) of a training rollout, summed over its steps; None when
    #: the policy's rollouts do not report it (the lower layer).
    entropy: float | None = None

    def metrics(self, prefix: str) -> dict[str, float]:
        """Namespaced scalar metrics, e.g. ``lower/objective``, ``lower/baseline_p_value``.

        Objectives are minus the trainer's costs (:mod:`models.training.metrics`).
        """
        m = {
            f"{prefix}/objective": -self.cost,
            f"{prefix}/loss": self.loss,
            f"{prefix}/grad_norm": self.grad_norm,
            f"{prefix}/lr": self.lr,
            f"{prefix}/instances_per_s": self.instances / max(self.seconds, 1e-9),
            f"{prefix}/baseline_updated": float(self.baseline_updated),
        }
        if self.baseline_p_value is not None:
            m[f"{prefix}/baseline_p_value"] = self.baseline_p_value
        if self.candidate_cost is not None:
            m[f"{prefix}/candidate_eval_objective"] = -self.candidate_cost
        if self.entropy is not None:
            m[f"{prefix}/entropy"] = self.entropy
        return m


BatchCallback = Callable[[int, int, float], None]  # (batches done, batches total, cost)


class ReinforceTrainer(Generic[BatchT]):
    def __init__(
        self,
        policy: nn.Module,
        baseline: Baseline[BatchT],
        optim: OptimConfig,
        seed: int,
        parameters: list[nn.Parameter] | None = None,
        forward: nn.Module | None = None,
        rank: int = 0,
        world: int = 1,
        precision: str = "fp32",
        entropy_bonus: float = 0.0,
    ) -> None:
        """``parameters`` defaults to all of the policy's; the upper layer passes only
        its own so that the frozen lower model is not in the optimiser.

        ``forward`` is what computes the training rollouts, by default the policy
        itself; a data-parallel learner passes the policy wrapped in
        DistributedDataParallel, with its ``rank`` among ``world`` replicas. The
        baseline and the checkpoints always see the unwrapped policy.

        ``precision`` (``auto``, ``fp32`` or ``bf16``, see :mod:`models.precision`)
        is the autocast of every forward pass the trainer runs: the training
        rollouts and the baseline's rollouts. The loss, its backward and the
        optimiser step are always fp32.

        ``entropy_bonus`` (>= 0) subtracts that multiple of the rollouts' mean
        entropy from the loss, which keeps a policy from turning deterministic
        before the baseline's advantages stop carrying a signal; it needs rollouts
        that report their entropy (the upper layer's).
        """
        if not 0 <= rank < world:
            raise ValueError(f"rank {rank} must be in 0..{world - 1}")
        if not (entropy_bonus >= 0 and math.isfinite(entropy_bonus)):
            raise ValueError(f"entropy_bonus must be finite and >= 0, got {entropy_bonus}")
        self.entropy_bonus = entropy_bonus
        self.policy = policy
        self.forward: Any = policy if forward is None else forward
        self.rank, self.world = rank, world
        self.baseline = baseline
        self.optim_config = optim
        self.parameters = list(policy.parameters()) if parameters is None else parameters
        self.optimizer, self.scheduler = adam_with_decay(self.parameters, optim)
        device = next(policy.parameters()).device
        self.precision = resolve_precision(precision, device)
        self._device = device
        self.generator = torch.Generator(device=device)
        # Replicas sample different solutions for their different rows.
        self.generator.manual_seed(seed + 7919 * rank)
        self.shuffle_rng = np.random.default_rng(seed)
        self.epoch = 0
        self.batches_done = 0

    def train_epoch(
        self,
        dataset: Dataset[BatchT],
        batch_size: int,
        on_batch: BatchCallback | None = None,
    ) -> EpochStats:
        """One pass over ``dataset`` in shuffled mini-batches, then the baseline's epoch end."""
        return self.train_chunks([dataset], batch_size, on_batch)

    def train_chunks(
        self,
        chunks: Iterable[Dataset[BatchT]],
        batch_size: int,
        on_batch: BatchCallback | None = None,
    ) -> EpochStats:
        """One epoch over a sequence of datasets, each shuffled within itself.

        This is how the lower layer starts training on the first finished shards of a
        dataset that is still being generated: ``chunks`` may be a generator that
        blocks until its next shard is written. The baseline values are computed per
        chunk (they depend only on the chunk), and the baseline's epoch end runs once.
        With one chunk this is exactly :meth:`train_epoch`.
        """
        if batch_size < 1:
            raise ValueError("batch_size must be >= 1")
        start_t = time.perf_counter()
        self.policy.train()
        lr = self.optimizer.param_groups[0]["lr"]
        sum_cost = sum_loss = sum_norm = sum_entropy = 0.0
        n_rows = n_batches = 0
        has_entropy = True
        for dataset in chunks:
            with autocast(self.precision, self._device):
                precomputed = self.baseline.prepare_epoch(dataset, batch_size)
            self.policy.train()  # the baseline's greedy rollout may have set eval mode
            order = self.shuffle_rng.permutation(len(dataset))
            chunk_batches = math.ceil(len(order) / batch_size)
            for k in range(chunk_batches):
                idx = order[k * batch_size : (k + 1) * batch_size]
                c, loss, norm, entropy = self._step(dataset, idx, precomputed)
                if entropy is None:
                    has_entropy = False
                else:
                    sum_entropy += entropy * len(idx)
                sum_cost += c * len(idx)
                sum_loss += loss * len(idx)
                sum_norm += norm
                n_batches += 1
                self.batches_done += 1
                if on_batch is not None:
                    on_batch(k + 1, chunk_batches, c)
            n_rows += len(order)
        release_freed_memory()  # bounds jemalloc's kept fragments (see its docstring)
        with autocast(self.precision, self._device):
            report = self.baseline.epoch_end(self.policy, self.epoch)
        self.scheduler.step()
        stats = EpochStats(
            epoch=self.epoch,
            cost=sum_cost / max(n_rows, 1),
            loss=sum_loss / max(n_rows, 1),
            grad_norm=sum_norm / max(n_batches, 1),
            lr=lr,
            instances=n_rows,
            seconds=time.perf_counter() - start_t,
            baseline_updated=report.updated,
            baseline_p_value=report.p_value,
            candidate_cost=report.candidate_cost,
            entropy=sum_entropy / max(n_rows, 1) if has_entropy and n_batches else None,
        )
        self.epoch += 1
        return stats

    def _step(
        self, dataset: Dataset[BatchT], idx: np.ndarray, precomputed: torch.Tensor | None
    ) -> tuple[float, float, float, float | None]:
        """One gradient step on ``idx``; under data parallelism, on this rank's share.

        Returns the batch's mean cost, its loss, the gradient norm before clipping and
        the rollouts' mean entropy (None when they do not report it).

        Every rank draws the same shuffled order (same seed) and takes every
        ``world``-th row of each batch; the wrapped ``forward`` module (torch's
        DistributedDataParallel) averages the gradients in ``backward``.
        """
        if self.world > 1:
            idx = idx[self.rank :: self.world]
        batch = dataset.batch(idx)
        with autocast(self.precision, self._device):
            rollout = self.forward(batch, "sample", self.baseline.samples, self.generator)
        cost, ll = rollout.cost, rollout.log_likelihood.float()
        bl = self.baseline.eval(
            cost, None if precomputed is None else precomputed[torch.from_numpy(idx)]
        )
        loss = ((cost - bl).detach() * ll).mean()
        entropy: torch.Tensor | None = getattr(rollout, "entropy", None)
        if self.entropy_bonus > 0:
            if entropy is None:
                raise ValueError(
                    "entropy_bonus needs rollouts that report their entropy; "
                    f"{type(rollout).__name__} does not (only the upper layer's do)"
                )
            loss = loss - self.entropy_bonus * entropy.float().mean()
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        norm = nn.utils.clip_grad_norm_(self.parameters, self.optim_config.max_grad_norm)
        self.optimizer.step()
        mean_entropy = None if entropy is None else float(entropy.detach().float().mean())
        return float(cost.mean()), float(loss.detach()), float(norm), mean_entropy

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to resume: weights, optimiser, baseline, RNGs, epoch."""
        return {
            "policy": self.policy.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "scheduler": self.scheduler.state_dict(),
            "baseline": self.baseline.state_dict(),
            "generator": self.generator.get_state(),
            "shuffle_rng": self.shuffle_rng.bit_generator.state,
            "torch_rng": torch.get_rng_state(),
            "epoch": self.epoch,
            "batches_done": self.batches_done,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.policy.load_state_dict(state["policy"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.scheduler.load_state_dict(state["scheduler"])
        self.baseline.load_state_dict(state["baseline"])
        self.generator.set_state(state["generator"])
        self.shuffle_rng.bit_generator.state = state["shuffle_rng"]
        torch.set_rng_state(state["torch_rng"])
        self.epoch = int(state["epoch"])
        self.batches_done = int(state["batches_done"])
