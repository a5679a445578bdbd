"""The loop shared by the equal-CPU-time baseline comparisons."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

from models.training.baselines import greedy_costs
from models.training.protocols import Dataset
from models.training.reinforce import ReinforceTrainer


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
