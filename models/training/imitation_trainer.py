"""The trainer of the imitation losses (:mod:`models.training.imitation`).

:class:`ImitationTrainer` owns Adam, clipping, the learning-rate decay and the
random generators, and its :meth:`ImitationTrainer.state_dict` resumes a run
exactly, like :class:`~models.training.reinforce.ReinforceTrainer`'s. It knows no
loss: it is handed ``loss_fn(rows)``, the loss of the examples at ``rows``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn

from models.allocator import release_freed_memory
from models.precision import autocast, resolve_precision
from models.training.reinforce import OptimConfig, adam_with_decay

__all__ = ["BatchCallback", "ImitationStats", "ImitationTrainer", "LossFn"]


@dataclass(frozen=True)
class ImitationStats:
    """One epoch of imitation; :meth:`metrics` names it for MLflow."""

    epoch: int
    loss: float
    grad_norm: float
    lr: float
    examples: int
    seconds: float
    extra: tuple[tuple[str, float], ...] = ()

    def metrics(self, prefix: str) -> dict[str, float]:
        m = {
            f"{prefix}/imitation_loss": self.loss,
            f"{prefix}/imitation_grad_norm": self.grad_norm,
            f"{prefix}/imitation_lr": self.lr,
            f"{prefix}/imitation_examples": float(self.examples),
            f"{prefix}/imitation_examples_per_s": self.examples / max(self.seconds, 1e-9),
        }
        m.update({f"{prefix}/imitation_{k}": v for k, v in self.extra})
        return m


LossFn = Callable[[Sequence[int]], tuple[Tensor, dict[str, float]]]
BatchCallback = Callable[[int, int, float], None]  # (batches done, batches total, loss)


class ImitationTrainer:
    """Adam on a teacher-forced loss, with the REINFORCE trainer's optimiser settings.

    ``loss_fn(rows)`` computes the loss of the examples at ``rows`` (with the module
    in training mode); the trainer shuffles, batches, clips and steps. The
    learning rate decays by ``optim.lr_decay`` once an epoch.
    """

    def __init__(
        self,
        module: nn.Module,
        optim: OptimConfig,
        seed: int,
        precision: str = "fp32",
        parameters: list[nn.Parameter] | None = None,
    ) -> None:
        self.module = module
        self.optim_config = optim
        self.parameters = list(module.parameters()) if parameters is None else parameters
        self.optimizer, self.scheduler = adam_with_decay(self.parameters, optim)
        device = next(module.parameters()).device
        self._device = device
        self.precision = resolve_precision(precision, device)
        # Augmentation draws on the CPU (the symmetries are picked there).
        self.generator = torch.Generator()
        self.generator.manual_seed(seed)
        self.shuffle_rng = np.random.default_rng(seed)
        self.epoch = 0
        self.batches_done = 0

    def train_epoch(
        self,
        n_examples: int,
        batch_size: int,
        loss_fn: LossFn,
        on_batch: BatchCallback | None = None,
    ) -> ImitationStats:
        """One shuffled pass over ``n_examples`` examples in batches of ``batch_size``."""
        if batch_size < 1:
            raise ValueError("batch_size must be >= 1")
        if n_examples < 1:
            raise ValueError("imitation needs at least one labelled example")
        start = time.perf_counter()
        self.module.train()
        lr = float(self.optimizer.param_groups[0]["lr"])
        order = self.shuffle_rng.permutation(n_examples)
        batches = math.ceil(n_examples / batch_size)
        sum_loss = sum_norm = 0.0
        extra: dict[str, float] = {}
        for k in range(batches):
            rows = [int(i) for i in order[k * batch_size : (k + 1) * batch_size]]
            with autocast(self.precision, self._device):
                loss, stats = loss_fn(rows)
            self.optimizer.zero_grad(set_to_none=True)
            torch.autograd.backward(loss.float())
            norm = torch.nn.utils.clip_grad_norm_(self.parameters, self.optim_config.max_grad_norm)
            self.optimizer.step()
            sum_loss += float(loss.detach()) * len(rows)
            sum_norm += float(norm)
            for key, value in stats.items():
                extra[key] = extra.get(key, 0.0) + value * len(rows)
            self.batches_done += 1
            if on_batch is not None:
                on_batch(k + 1, batches, float(loss))
        release_freed_memory()
        self.scheduler.step()
        stats_out = ImitationStats(
            epoch=self.epoch,
            loss=sum_loss / n_examples,
            grad_norm=sum_norm / batches,
            lr=lr,
            examples=n_examples,
            seconds=time.perf_counter() - start,
            extra=tuple((k, v / n_examples) for k, v in sorted(extra.items())),
        )
        self.epoch += 1
        return stats_out

    def state_dict(self) -> dict[str, Any]:
        return {
            "optimizer": self.optimizer.state_dict(),
            "scheduler": self.scheduler.state_dict(),
            "generator": self.generator.get_state(),
            "shuffle_rng": self.shuffle_rng.bit_generator.state,
            "epoch": self.epoch,
            "batches_done": self.batches_done,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.optimizer.load_state_dict(state["optimizer"])
        self.scheduler.load_state_dict(state["scheduler"])
        self.generator.set_state(state["generator"])
        self.shuffle_rng.bit_generator.state = state["shuffle_rng"]
        self.epoch = int(state["epoch"])
        self.batches_done = int(state["batches_done"])
