"""Equal-CPU-time A/B of the upper layer's sampling temperature (issue 12 §0).

By the end of its training the shipped U4-N80 upper policy is nearly deterministic
(sampled allocations score about what greedy ones score), so the rollout baseline's
advantage is near zero on most instances. Both runs continue that policy from the
shipped weights with the paper's rollout baseline (1 000-instance challenge sets),
Adam (1e-4, decay 0.995, clip 3), steps of 256 instances and epochs of 2 048, and
route with the shipped lower layer, frozen. The only difference is the temperature
the training rollouts are sampled and scored at. After every epoch the greedy
objective on 200 fixed U4-N80 instances (seed 1234) is printed. Run the two side by
side with one thread each::

    .venv/bin/python -m benchmarks.compare_upper_temperature --temperature 1 --minutes 20 &
    .venv/bin/python -m benchmarks.compare_upper_temperature --temperature 2 --minutes 20
"""

from __future__ import annotations

import argparse

import torch

from benchmarks.timed_training import add_continue_arguments, continue_shipped_upper


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--temperature", type=float, required=True)
    add_continue_arguments(ap)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    continue_shipped_upper(args.model, args.tasks, args.minutes, args.temperature, 0.0)


if __name__ == "__main__":
    main()
