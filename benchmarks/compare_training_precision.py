"""Equal-CPU-time A/B of the upper layer's training step: bf16 autocast vs fp32.

Both runs start the upper policy from the same seed, route with the same frozen
lower layer (the shipped U4-N80 model's), train with the shared-sample baseline
(K = 8) in steps of 512 decodes (64 instances x 8), and print the greedy objective
(always evaluated in fp32) on 200 fixed U4-N80 instances (seed 1234) after every
epoch of 2048 decodes. Run the two side by side with one thread each::

    .venv/bin/python -m benchmarks.compare_training_precision --precision bf16 --minutes 20 &
    .venv/bin/python -m benchmarks.compare_training_precision --precision fp32 --minutes 20
"""

from __future__ import annotations

import argparse

from benchmarks.timed_training import (
    AB_TASKS,
    AB_UAVS,
    add_upper_ab_arguments,
    fresh_upper,
    train_upper_for,
)
from models.dldrl import DLDRLPolicy
from models.precision import resolve_precision
from models.training.baselines import SharedSampleBaseline


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--precision", choices=["bf16", "fp32"], required=True)
    ap.add_argument("--decodes-per-step", type=int, default=512)
    add_upper_ab_arguments(ap, 20.0)
    args = ap.parse_args()
    upper, lower, layout = fresh_upper(args)
    policy = DLDRLPolicy(upper, lower, layout)
    used = resolve_precision(args.precision, "cpu")
    print(
        f"# upper training precision={used} U{AB_UAVS}-N{AB_TASKS} threads={args.threads} "
        f"shared baseline K={args.samples}, {args.decodes_per_step} decodes per step",
        flush=True,
    )
    train_upper_for(
        policy,
        SharedSampleBaseline(args.samples),
        AB_TASKS,
        args.minutes,
        args.decodes_per_step,
        used,
    )


if __name__ == "__main__":
    main()
