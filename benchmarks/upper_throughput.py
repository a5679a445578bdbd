"""Upper-layer training throughput (instances/s) at U4 N=80, compact vs N-slot lower layout.

One training step = sample allocations for B instances, route all B*V subsets with
the (frozen) lower model, REINFORCE loss, backward, Adam step. Usage::

    .venv/bin/python -m benchmarks.upper_throughput [--batch 512] [--repeats 2]
"""

from __future__ import annotations

import argparse
import time

import torch

from models.adapter import route_allocation
from models.dldrl import DLDRLPolicy, InstanceBatch, uniform_instance_batch
from models.lower.attention_model import AttentionModel
from models.problem.generate import uniform_coords
from models.upper.allocation_model import AllocationPolicy, UpperModelConfig


def train_step(
    policy: DLDRLPolicy, opt: torch.optim.Optimizer, gen: torch.Generator, batch: InstanceBatch
) -> None:
    roll = policy(batch, "sample", 1, gen)
    loss = ((roll.cost - roll.cost.mean()) * roll.log_likelihood).mean()
    opt.zero_grad()
    loss.backward()
    opt.step()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--batch", type=int, default=512)
    ap.add_argument("--tasks", type=int, default=80)
    ap.add_argument("--uavs", type=int, default=4)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--threads", type=int, default=0)
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    batch = uniform_instance_batch(uniform_coords(0, 0, args.batch, args.tasks), 2.0)
    print(
        f"# U{args.uavs} N={args.tasks} B={args.batch}, torch {torch.__version__}, "
        f"{torch.get_num_threads()} threads"
    )
    print(f"{'layout':<8} {'train inst/s':>13} {'of which routing s':>19}")
    results = {}
    for layout in ("compact", "nslot"):
        policy = DLDRLPolicy(
            AllocationPolicy(UpperModelConfig(args.uavs)), AttentionModel(), layout
        ).train()
        opt = torch.optim.Adam(policy.trainable_parameters(), lr=1e-4)
        gen = torch.Generator().manual_seed(0)

        train_step(policy, opt, gen, batch)  # warm-up
        t0 = time.perf_counter()
        for _ in range(args.repeats):
            train_step(policy, opt, gen, batch)
        dt = (time.perf_counter() - t0) / args.repeats
        # Time of the lower-layer routing alone, to show where the difference lies.
        with torch.no_grad():
            alloc = policy.upper(batch.coords, "sample", 1, gen)
            t1 = time.perf_counter()
            route_allocation(
                policy.lower,
                batch.coords,
                batch.prizes,
                batch.max_length,
                alloc.uav[:, 0],
                args.uavs,
                layout,
            )
            routing = time.perf_counter() - t1
        results[layout] = args.batch / dt
        print(f"{layout:<8} {args.batch / dt:>13.1f} {routing:>19.2f}", flush=True)
    print(f"compact / nslot = {results['compact'] / results['nslot']:.2f}x")


if __name__ == "__main__":
    main()
