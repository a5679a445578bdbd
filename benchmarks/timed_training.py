"""The loop shared by the equal-CPU-time baseline comparisons."""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable
from typing import Any

import torch

from models.dldrl import DLDRLPolicy
from models.lower.attention_model import AttentionModel
from models.lower.subproblems import Layout
from models.training.baselines import Baseline, RolloutBaseline, greedy_costs
from models.training.protocols import Dataset
from models.training.reinforce import OptimConfig, ReinforceTrainer
from models.upper.allocation_model import AllocationPolicy, UpperModelConfig
from models.upper.dataset import UniformInstanceDataset
from pipeline.its.local import load_dldrl_models

#: The upper-layer A/Bs' scenario: U4-N80 routed by the shipped U4-N80 lower model.
AB_TASKS, AB_UAVS = 80, 4


def add_upper_ab_arguments(ap: argparse.ArgumentParser, minutes: float) -> None:
    """The options every upper-layer A/B takes."""
    ap.add_argument("--minutes", type=float, default=minutes)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--samples", type=int, default=8)
    ap.add_argument("--model", default="checkpoints/dldrl-u4-n80.pt")


def fresh_upper(args: argparse.Namespace) -> tuple[AllocationPolicy, AttentionModel, Layout]:
    """A seed-0 upper policy for U4 and the frozen lower model of ``args.model``."""
    torch.set_num_threads(args.threads)
    _, lower, layout = load_dldrl_models(args.model)
    torch.manual_seed(0)
    return AllocationPolicy(UpperModelConfig(AB_UAVS)), lower, layout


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
        entropy = "" if stats.entropy is None else f" entropy={stats.entropy:.3f}"
        print(
            f"{time.time() - t0:7.1f}s seen={seen} cost={stats.cost:.3f} "
            f"p={stats.baseline_p_value} upd={stats.baseline_updated} greedy={greedy:.3f}"
            f"{entropy}",
            flush=True,
        )


def train_upper_for(
    policy: DLDRLPolicy,
    baseline: Baseline[Any],
    n_tasks: int,
    minutes: float,
    decodes_per_step: int = 128,
    precision: str = "fp32",
    entropy_bonus: float = 0.0,
) -> None:
    """The upper-layer comparisons' run: Adam (1e-4, decay 0.995, clip 3), epochs of
    2048 decodes (2048 / K instances with K samples each) from seed 2000 + epoch in
    steps of ``decodes_per_step`` decodes, the trainer in ``precision``, and the
    greedy objective (fp32) on 200 fixed seed-1234 instances after each epoch."""
    trainer: ReinforceTrainer[Any] = ReinforceTrainer(
        policy,
        baseline,
        OptimConfig(1e-4, 0.995, 3.0),
        seed=0,
        parameters=policy.trainable_parameters(),
        precision=precision,
        entropy_bonus=entropy_bonus,
    )
    k = baseline.samples
    train_for(
        trainer,
        lambda e: UniformInstanceDataset.generate(n_tasks, 2048 // k, 2000 + e),
        decodes_per_step // k,
        minutes,
        UniformInstanceDataset.generate(n_tasks, 200, 1234),
        200,
    )


def add_continue_arguments(ap: argparse.ArgumentParser) -> None:
    """The options of the A/Bs that continue a shipped upper policy."""
    ap.add_argument("--minutes", type=float, default=20.0)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--model", default="checkpoints/dldrl-u4-n80.pt")
    ap.add_argument("--tasks", type=int, default=AB_TASKS, help="N of the training instances")


def continue_shipped_upper(
    model: str, n_tasks: int, minutes: float, temperature: float, entropy_bonus: float
) -> None:
    """Continue the upper policy of the shipped ``model`` at N = ``n_tasks`` with the
    paper's rollout baseline (1 000-instance challenge sets), routed by its lower
    layer, frozen; the A/Bs of the training rollouts' temperature and entropy bonus."""
    upper, lower, layout = load_dldrl_models(model)
    policy = DLDRLPolicy(upper, lower, layout, temperature=temperature)
    baseline: RolloutBaseline[object] = RolloutBaseline(
        policy, lambda k: UniformInstanceDataset.generate(n_tasks, 1000, 10**6 + k), 0.05, 256
    )
    print(
        f"# upper training from {model}, temperature={temperature} "
        f"entropy_bonus={entropy_bonus} U{upper.n_uavs}-N{n_tasks} "
        f"threads={torch.get_num_threads()}, rollout baseline",
        flush=True,
    )
    train_upper_for(
        policy, baseline, n_tasks, minutes, decodes_per_step=256, entropy_bonus=entropy_bonus
    )
