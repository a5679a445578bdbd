"""Equal-CPU-time A/B of an entropy bonus in the upper layer's loss (issue 12 §0).

By the end of its training an upper policy is nearly deterministic, so the rollout
baseline's advantage is near zero on most instances. An entropy bonus (the loss
minus ``--entropy-bonus`` times the sampled allocations' entropy, in nats summed
over their N steps) keeps it from collapsing. Both runs continue the upper policy of
a shipped model with the paper's rollout baseline (1 000-instance challenge sets),
Adam (1e-4, decay 0.995, clip 3), steps of 256 instances and epochs of 2 048, and
route with its lower layer, frozen; only the bonus differs. After every epoch the
greedy objective on 200 fixed instances (seed 1234) and the epoch's mean entropy
are printed. Run the two side by side with one thread each::

    .venv/bin/python -m benchmarks.compare_upper_entropy --entropy-bonus 0 --minutes 20 &
    .venv/bin/python -m benchmarks.compare_upper_entropy --entropy-bonus 0.05 --minutes 20
"""

from __future__ import annotations

import argparse

import torch

from benchmarks.timed_training import add_continue_arguments, continue_shipped_upper


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--entropy-bonus", type=float, required=True)
    add_continue_arguments(ap)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    continue_shipped_upper(args.model, args.tasks, args.minutes, 1.0, args.entropy_bonus)


if __name__ == "__main__":
    main()
