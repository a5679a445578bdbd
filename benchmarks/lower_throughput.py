"""Lower-layer training and inference throughput, compact vs N-slot layout.

Cases (B subproblems per batch, default 512):
  * ``subset20-compact``: UAV subsets of a random 4-way allocation of N=80 tasks
    (about 20 tasks each), padded to the largest subset in the batch (about n=21..30).
  * ``subset20-nslot``: the same subsets in the authors' layout, 80 slots (n=81).
  * ``op20`` / ``op80``: full uniform OP instances with n=21 and n=81 nodes, where
    the two layouts coincide (no padding at all).

Prints instances/s for one training step (sampled decode + backward) and for greedy
inference. Usage::

    .venv/bin/python -m benchmarks.lower_throughput [--batch 512] [--repeats 3]
"""

from __future__ import annotations

import argparse
import platform
import time
from collections.abc import Callable

import torch

from models.lower.attention_model import AttentionModel
from models.lower.subproblems import SubproblemBatch, pad_subproblems, uniform_batch
from models.problem.generate import uniform_coords
from models.training.step_speed import allocation_subsets


def time_it(fn: Callable[[], None], repeats: int) -> float:
    fn()  # warm-up
    t0 = time.perf_counter()
    for _ in range(repeats):
        fn()
    return (time.perf_counter() - t0) / repeats


def measure(model: AttentionModel, batch: SubproblemBatch, repeats: int) -> tuple[float, float]:
    opt = torch.optim.Adam(model.parameters(), lr=1e-4)
    gen = torch.Generator().manual_seed(0)

    def train_step() -> None:
        model.train()
        r = model(batch, "sample", 1, gen)
        loss = (r.cost.detach() * r.log_likelihood).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()

    def infer() -> None:
        model.eval()
        with torch.no_grad():
            model(batch, "greedy")

    b = batch.size
    return b / time_it(train_step, repeats), b / time_it(infer, repeats)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--batch", type=int, default=512)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--threads", type=int, default=0)
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    model = AttentionModel()
    subs = allocation_subsets(args.batch, 80, 4, seed=0)
    cases = {
        "subset20-compact": pad_subproblems(subs, "compact"),
        "subset20-nslot": pad_subproblems(subs, "nslot", n_slots=80),
        "op20": uniform_batch(uniform_coords(0, 0, args.batch, 20), 2.0),
        "op80": uniform_batch(uniform_coords(0, 0, args.batch, 80), 2.0),
    }
    print(
        f"# {platform.processor() or platform.machine()}, torch {torch.__version__}, "
        f"{torch.get_num_threads()} threads, B={args.batch}"
    )
    print(f"{'case':<18} {'nodes':>5} {'train inst/s':>13} {'infer inst/s':>13}")
    for name, batch in cases.items():
        train, infer = measure(model, batch, args.repeats)
        print(f"{name:<18} {batch.n_slots + 1:>5} {train:>13.1f} {infer:>13.1f}", flush=True)


if __name__ == "__main__":
    main()
