"""Table I's counterpart: the time of one paper-sized epoch of each ITS part here.

The paper's Table I (RTX 3090, U4-N80) gives, per epoch of 1.28 M instances:
upper training 20.6 min, lower training 6.1 min, lower data generation 13.0 min.
This measures the rates of the same three parts on this machine, with the shipped
U4-N80 model, in the training's own precision (``auto``) and in fp32, and scales
them to 1.28 M instances:

* upper training: the trainer's step (sampled allocations, lower routing, loss,
  backward, Adam) at batch 512, plus the rollout baseline's greedy pass over the
  epoch's instances and its 10 000-instance challenge, as the paper's baseline runs;
* lower training: the lower trainer's step on batches of 512 U4-N80 subsets;
* lower data generation: ``workers.rollout_worker.rollout_shard`` (sampled upper
  allocations cut into subsets and written as an Arrow table) on 1024 instances.

It runs under the allocator the training runs under: jemalloc unless
``DLDRL_ALLOCATOR=system`` (``models/allocator.py``), named in every row.

Usage (nothing else running)::

    .venv/bin/python -m benchmarks.epoch_times [--device cpu] [--out FILE]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import torch

from models import allocator
from models.dldrl import DLDRLPolicy
from models.precision import autocast, resolve_precision
from models.training.baselines import greedy_costs
from models.training.lower_data import ShardSpec
from models.training.step_speed import measure_step
from models.upper.dataset import UniformInstanceDataset
from pipeline.its.local import load_paper_models
from workers.rollout_worker import rollout_shard

EPOCH = 1_280_000
CHALLENGE = 10_000
PAPER_MIN = {"upper training": 20.6, "lower training": 6.1, "lower data generation": 13.0}


def greedy_rate(model: str, device: str, precision: str, count: int, batch: int) -> float:
    """Instances per second of the rollout baseline's greedy DL-DRL pass."""
    upper, lower, layout = load_paper_models(model, device)
    policy = DLDRLPolicy(upper, lower, layout)
    data = UniformInstanceDataset.generate(80, count, 0, device=device)
    with autocast(precision, device):
        greedy_costs(policy, UniformInstanceDataset.generate(80, 64, 1, device=device), batch)
        t0 = time.perf_counter()
        greedy_costs(policy, data, batch)
    return count / (time.perf_counter() - t0)


def generation_rate(model: str, device: str, count: int) -> float:
    upper, _, layout = load_paper_models(model, device)
    rollout_shard(upper, ShardSpec(0, 1, 0, 64, 80), layout)  # warm-up
    t0 = time.perf_counter()
    rollout_shard(upper, ShardSpec(1, 1, 0, count, 80), layout)
    return count / (time.perf_counter() - t0)


def epoch_rows(model: str, device: str, batch: int, count: int) -> list[dict[str, object]]:
    """One row per ITS part and precision: its rate here with ``batch``-sized steps
    and ``count`` instances, scaled to the paper's epoch of 1.28 M instances."""
    torch.manual_seed(0)
    rows: list[dict[str, object]] = []
    for precision in ("auto", "fp32"):
        used = resolve_precision(precision, device)
        step = measure_step("upper", 80, 4, batch, precision, 3, device).inst_per_s
        greedy = greedy_rate(model, device, precision, count, batch)
        upper_s = EPOCH / step + (EPOCH + CHALLENGE) / greedy
        lower = measure_step("lower", 80, 4, batch, precision, 3, device).inst_per_s
        gen = generation_rate(model, device, count)  # fp32 always: see lower_data
        for part, seconds, rate in (
            ("upper training", upper_s, EPOCH / upper_s),
            ("lower training", EPOCH / lower, lower),
            ("lower data generation", EPOCH / gen, gen),
        ):
            rows.append(
                {
                    "part": part,
                    "precision": "fp32" if part == "lower data generation" else used,
                    "allocator": allocator.active(),
                    "batch": batch,
                    "inst_per_s": round(rate, 1),
                    "min_per_1.28M": round(seconds / 60, 1),
                    "paper_min_per_1.28M": PAPER_MIN[part],
                    "paper_inst_per_s": round(EPOCH / (PAPER_MIN[part] * 60), 1),
                }
            )
        if used == "fp32":
            break  # no bf16 here: "auto" was already fp32
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--model", default="checkpoints/dldrl-u4-n80.pt")
    ap.add_argument("--batch", type=int, default=512, help="training and greedy batch (512)")
    ap.add_argument("--count", type=int, default=1024, help="instances timed per pass (1024)")
    ap.add_argument("--out", type=Path, help="also append the rows to this JSON Lines file")
    args = ap.parse_args()
    if args.batch < 1 or args.count < 1:
        ap.error(f"--batch {args.batch} and --count {args.count} must be at least 1")
    rows = epoch_rows(args.model, args.device, args.batch, args.count)
    for row in rows:
        print(json.dumps(row), flush=True)
    if args.out is not None:
        with args.out.open("a", encoding="utf-8") as f:
            f.writelines(json.dumps(row) + "\n" for row in rows)


if __name__ == "__main__":
    allocator.reexec_with_jemalloc()  # the training's allocator; torch is loaded again
    main()
