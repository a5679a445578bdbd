"""Equal-CPU-time comparison of REINFORCE baselines for the lower layer on OP-n.

Trains the full-size lower attention model from the same initial weights with one
baseline for a fixed wall-clock budget, printing after every epoch the greedy
objective on 2000 fixed OP-n instances (seed 1234). Run two baselines side by side
with ``--threads 1`` each so they get equal CPU time::

    .venv/bin/python -m benchmarks.compare_baselines --baseline rollout --minutes 5 --threads 1 &
    .venv/bin/python -m benchmarks.compare_baselines --baseline shared --minutes 5 --threads 1

Each epoch holds 25 600 sampled routes (rollout: 25 600 instances; shared with K
samples: 25 600 / K instances), 512 routes per gradient step.
"""

from __future__ import annotations

import argparse

import torch

from benchmarks.timed_training import train_for
from models.lower.attention_model import AttentionModel
from models.lower.dataset import UniformOPDataset
from models.training.baselines import (
    Baseline,
    ExponentialBaseline,
    RolloutBaseline,
    SharedSampleBaseline,
    WarmupBaseline,
)
from models.training.reinforce import OptimConfig, ReinforceTrainer


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--baseline", choices=["rollout", "shared", "exponential"], required=True)
    ap.add_argument("--samples", type=int, default=8, help="K for the shared baseline")
    ap.add_argument("--lr", type=float, default=1e-4)
    ap.add_argument("--minutes", type=float, default=5.0)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--tasks", type=int, default=20)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    n = args.tasks
    model = AttentionModel()
    test = UniformOPDataset.generate(n, 2000, 1234)
    bl: Baseline[object]
    if args.baseline == "rollout":
        bl = WarmupBaseline(
            RolloutBaseline(model, lambda k: UniformOPDataset.generate(n, 2000, 10**6 + k)), 1, 0.8
        )
    elif args.baseline == "exponential":
        bl = ExponentialBaseline(0.8)
    else:
        bl = SharedSampleBaseline(args.samples)
    trainer: ReinforceTrainer[object] = ReinforceTrainer(model, bl, OptimConfig(args.lr), seed=0)
    print(f"# baseline={args.baseline} lr={args.lr} threads={args.threads} OP{n}")
    train_for(
        trainer,
        lambda e: UniformOPDataset.generate(n, 25600 // bl.samples, 1000 + e),
        512 // bl.samples,
        args.minutes,
        test,
        1000,
    )


if __name__ == "__main__":
    main()
