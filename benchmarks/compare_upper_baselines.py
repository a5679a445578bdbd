"""Equal-CPU-time comparison of REINFORCE baselines for the *upper* layer.

Both runs start from the same weights: an upper policy at init and a lower model
pretrained for ``--pretrain-epochs`` epochs on OP-(N/V) (identical in both runs,
same seed). The lower model is then frozen and only the upper layer learns, with
the paper's rollout baseline or the shared-sample baseline (K allocations per
instance, their mean reward as the baseline). After every epoch the greedy
objective on 200 fixed U{V}-N{N} instances (seed 1234) is printed. Run the two
side by side with one thread each::

    .venv/bin/python -m benchmarks.compare_upper_baselines --baseline rollout --minutes 5 &
    .venv/bin/python -m benchmarks.compare_upper_baselines --baseline shared --minutes 5
"""

from __future__ import annotations

import argparse

import torch

from benchmarks.timed_training import train_upper_for
from models.dldrl import DLDRLPolicy
from models.lower.attention_model import AttentionModel
from models.lower.dataset import UniformOPDataset
from models.training.baselines import (
    Baseline,
    RolloutBaseline,
    SharedSampleBaseline,
    WarmupBaseline,
)
from models.training.reinforce import OptimConfig, ReinforceTrainer
from models.upper.allocation_model import AllocationPolicy, UpperModelConfig
from models.upper.dataset import UniformInstanceDataset


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--baseline", choices=["rollout", "shared"], required=True)
    ap.add_argument("--samples", type=int, default=8)
    ap.add_argument("--tasks", type=int, default=40)
    ap.add_argument("--uavs", type=int, default=4)
    ap.add_argument("--minutes", type=float, default=5.0)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--pretrain-epochs", type=int, default=3)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    n, v = args.tasks, args.uavs
    lower = AttentionModel()
    lower_trainer: ReinforceTrainer[object] = ReinforceTrainer(
        lower, SharedSampleBaseline(8), OptimConfig(1e-4), seed=0
    )
    for e in range(args.pretrain_epochs):
        lower_trainer.train_epoch(UniformOPDataset.generate(n // v, 3200, 500 + e), 64)
    upper = AllocationPolicy(UpperModelConfig(v))
    policy = DLDRLPolicy(upper, lower)
    bl: Baseline[object]
    if args.baseline == "rollout":
        bl = WarmupBaseline(
            RolloutBaseline(
                policy, lambda k: UniformInstanceDataset.generate(n, 1000, 10**6 + k), 0.05, 256
            )
        )
    else:
        bl = SharedSampleBaseline(args.samples)
    print(f"# upper baseline={args.baseline} U{v}-N{n} threads={args.threads}")
    train_upper_for(policy, bl, n, args.minutes)


if __name__ == "__main__":
    main()
