"""Imitation inside ITS: each layer's imitation trainer, kept beside its REINFORCE one.

:class:`LayerImitation` is created with its layer and builds its
:class:`~models.training.imitation.ImitationTrainer` on first use (the run's
``[imitate]`` settings arrive with the first imitation step); a checkpoint written
before that holds no imitation state, one written after holds the trainer's, which
a resumed layer takes back as soon as it builds the trainer. The two epoch
functions are what :class:`~models.training.layers.UpperLayer` and
:class:`~models.training.layers.LowerLayer` run for the ``imitate_upper`` and
``imitate_lower`` steps; both report the pair's greedy objective on the run's
validation set, the quantity REINFORCE epochs report too, so the curves compare.
"""

from __future__ import annotations

from typing import Any

from torch import nn

from models.lower.attention_model import AttentionModel
from models.training.imitation import (
    ImitationSettings,
    ImitationTrainer,
    LowerLabels,
    UpperLabels,
    lower_loss_fn,
    upper_loss_fn,
)
from models.training.reinforce import OptimConfig
from models.upper.allocation_model import AllocationPolicy


class LayerImitation:
    """The imitation trainer of one layer's ``module`` (made on first use)."""

    def __init__(self, module: nn.Module, seed: int, precision: str) -> None:
        self.module, self.seed, self.precision = module, seed, precision
        self.trainer: ImitationTrainer | None = None
        self.pending: dict[str, Any] | None = None

    def trainer_for(self, optim: OptimConfig) -> ImitationTrainer:
        if self.trainer is None:
            self.trainer = ImitationTrainer(self.module, optim, self.seed, self.precision)
            if self.pending is not None:
                self.trainer.load_state_dict(self.pending)
                self.pending = None
        return self.trainer

    def state_dict(self) -> dict[str, Any] | None:
        return self.trainer.state_dict() if self.trainer is not None else self.pending

    def load_state_dict(self, state: dict[str, Any] | None) -> None:
        if state is None:
            return
        if self.trainer is not None:
            self.trainer.load_state_dict(state)
        else:
            self.pending = state


def imitate_upper_epoch(
    imitation: LayerImitation, upper: nn.Module, labels: UpperLabels, settings: ImitationSettings
) -> dict[str, float]:
    """One epoch of the upper layer on teacher allocations; its metrics (``upper/``)."""
    if not isinstance(upper, AllocationPolicy):
        raise ValueError(
            "imitate: the upper layer imitates with the paper's allocation policy only; "
            "the V-agnostic fleet model is not supported"
        )
    trainer = imitation.trainer_for(settings.upper_optim)
    stats = trainer.train_epoch(
        len(labels), settings.upper_batch_size, upper_loss_fn(upper, labels, settings.upper)
    )
    upper.eval()
    return stats.metrics("upper")


def imitate_lower_epoch(
    imitation: LayerImitation,
    lower: AttentionModel,
    labels: LowerLabels,
    settings: ImitationSettings,
) -> dict[str, float]:
    """One epoch of the lower layer on teacher routes; its metrics (``lower/``)."""
    trainer = imitation.trainer_for(settings.lower_optim)
    loss = lower_loss_fn(lower, labels, settings.lower, trainer.generator)
    stats = trainer.train_epoch(len(labels), settings.lower_batch_size, loss)
    lower.eval()
    return stats.metrics("lower")
