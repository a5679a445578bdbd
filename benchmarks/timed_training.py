"""The loop shared by the equal-CPU-time baseline comparisons."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

from models.dldrl import DLDRLPolicy
from models.training.baselines import Baseline, greedy_costs
from models.training.protocols import Dataset
from models.training.reinforce import OptimConfig, ReinforceTrainer
from models.upper.dataset import UniformInstanceDataset


def train_for(
    trainer: ReinforceTrainer[Any],
    epoch_data: Callable[[int], Dataset[Any]],
    per_step: int,
    minutes: float,
    test: Dataset[Any],
    test_batch: int,
) -> None:
    """Train epochs until ``minutes`` of wall time have passed, printing after each
    one the time, instances seen, training cost, baseline test and greedy objective."""
    print(f"init greedy {-greedy_costs(trainer.policy, test, test_batch).mean():.3f}", flush=True)
    t0, seen, epoch = time.time(), 0, 0
    while time.time() - t0 < minutes * 60:
        data = epoch_data(epoch)
        stats = trainer.train_epoch(data, per_step)
        seen += len(data)
        epoch += 1
        greedy = -greedy_costs(trainer.policy, test, test_batch).mean()
        print(
            f"{time.time() - t0:7.1f}s seen={seen} cost={stats.cost:.3f} "
            f"p={stats.baseline_p_value} upd={stats.baseline_updated} greedy={greedy:.3f}",
            flush=True,
        )


def train_upper_for(
    policy: DLDRLPolicy, baseline: Baseline[Any], n_tasks: int, minutes: float
) -> None:
    """The upper-layer comparisons' run: Adam (1e-4, decay 0.995, clip 3), epochs of
    2048 decodes (2048 / K instances with K samples each) from seed 2000 + epoch, the
    greedy objective on 200 fixed seed-1234 instances after each one."""
    trainer: ReinforceTrainer[Any] = ReinforceTrainer(
        policy,
        baseline,
        OptimConfig(1e-4, 0.995, 3.0),
        seed=0,
        parameters=policy.trainable_parameters(),
    )
    k = baseline.samples
    train_for(
        trainer,
        lambda e: UniformInstanceDataset.generate(n_tasks, 2048 // k, 2000 + e),
        128 // k,
        minutes,
        UniformInstanceDataset.generate(n_tasks, 200, 1234),
        200,
    )
