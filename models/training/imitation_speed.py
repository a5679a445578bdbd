"""Throughput of an imitation step, to set beside the REINFORCE step's
(:mod:`models.training.step_speed`, ``dldrl bench train --imitate``).

The same fresh seed-0 models and the same B instances or subsets as the RL
step. Labels are synthetic but of the real shape, since a teacher-forced step's
cost does not depend on which labels it is forced through: the upper layer's are
a random UAV per task with a fifth unvisited; the lower layer's are the model's
own greedy routes (feasible by construction). One measured step is
:meth:`ImitationTrainer.train_epoch` over exactly one batch: the forward pass
under the trainer's autocast, the loss, backward, clipping and Adam.
"""

from __future__ import annotations

import time

import numpy as np
import torch

from models.lower.attention_model import AttentionModel
from models.lower.subproblems import pad_subproblems
from models.problem.generate import uniform_coords
from models.training.imitation import (
    ImitationTrainer,
    LowerImitation,
    UpperImitation,
    lower_imitation_loss,
    upper_imitation_loss,
)
from models.training.reinforce import OptimConfig
from models.training.step_speed import Layer, allocation_subsets
from models.upper.allocation_model import AllocationPolicy, UpperModelConfig


def imitation_inst_per_s(
    layer: Layer,
    n_tasks: int,
    n_uavs: int,
    batch: int,
    precision: str = "auto",
    steps: int = 3,
    device: str = "cpu",
) -> float:
    """Instances (upper) or subsets (lower) per second of imitation steps, after
    one warm-up step."""
    torch.manual_seed(0)
    if layer == "upper":
        policy = AllocationPolicy(UpperModelConfig(n_uavs)).to(device)
        coords = torch.from_numpy(uniform_coords(0, 0, batch, n_tasks)).to(device)
        rng = np.random.default_rng(0)
        label = rng.integers(0, n_uavs, size=(batch, n_tasks))
        label[rng.random((batch, n_tasks)) < 0.2] = -1
        labels = torch.from_numpy(label).to(device)
        trainer = ImitationTrainer(policy, OptimConfig(1e-4, 1.0, 3.0), 0, precision)

        def loss(rows: object) -> tuple[torch.Tensor, dict[str, float]]:
            return upper_imitation_loss(policy, coords, labels, UpperImitation())

    else:
        model = AttentionModel().to(device)
        subs = pad_subproblems(allocation_subsets(batch, n_tasks, n_uavs, 0), "compact").to(device)
        with torch.no_grad():
            actions = model.eval()(subs, "greedy").actions[:, 0]
        trainer = ImitationTrainer(model, OptimConfig(), 0, precision)

        def loss(rows: object) -> tuple[torch.Tensor, dict[str, float]]:
            return lower_imitation_loss(model, subs, actions, LowerImitation(), trainer.generator)

    trainer.train_epoch(batch, batch, loss)  # warm-up: allocator, autocast caches
    if device.startswith("cuda"):
        torch.cuda.synchronize()
    t0 = time.perf_counter()
    for _ in range(steps):
        trainer.train_epoch(batch, batch, loss)
    if device.startswith("cuda"):
        torch.cuda.synchronize()
    return batch * steps / (time.perf_counter() - t0)
