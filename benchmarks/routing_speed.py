"""The reward of an upper training step: routing sampled allocations, three ways.

For one batch of sampled allocations (the rollouts an upper training step routes),
in one process and on the same subsets, the lower model routes every UAV subset

* **full**: the whole batch at every decoding step (the code before this change);
* **shrink**: finished routes leave the decoder's batch;
* **shipped**: ``route_allocation``, which also leaves UAVs given no task unrouted.

All three must give the same prizes (checked). Prints one JSON line per scenario,
with the median of ``--repeats`` timings after a warm-up. Usage, with nothing else
running::

    .venv/bin/python -m benchmarks.routing_speed
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from collections.abc import Callable

import torch
from torch import Tensor

from models.adapter import route_allocation, subproblems_from_allocation
from models.dldrl import InstanceBatch, allocate_tasks, encode_tasks, fleet_size
from models.problem.missions import MissionSpec
from models.upper.dataset import MissionInstanceDataset, UniformInstanceDataset
from pipeline.its.local import load_dldrl_models

#: (name, checkpoint, instances per batch, batch maker)
SCENARIOS: dict[str, tuple[str, Callable[[int], InstanceBatch]]] = {
    "u4-n80": (
        "checkpoints/dldrl-u4-n80.pt",
        lambda b: UniformInstanceDataset.generate(80, b, 2000).batch(torch.arange(b).numpy()),
    ),
    "missions-n100": (
        "checkpoints/dldrl-top-n100.pt",
        lambda b: MissionInstanceDataset.generate(
            100, b, 2000, MissionSpec(fleet=(2, 8), ranges=(0.5, 3.5))
        ).batch(torch.arange(b).numpy()),
    ),
}


def _median_time(fn: Callable[[], Tensor], repeats: int) -> tuple[float, Tensor]:
    out = fn()  # warm-up
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), out


def measure(name: str, batch_size: int, repeats: int) -> dict[str, object]:
    path, make = SCENARIOS[name]
    upper, lower, layout = load_dldrl_models(path)
    batch = make(batch_size)
    v = fleet_size(upper, batch)
    with torch.no_grad():
        alloc = allocate_tasks(
            upper, encode_tasks(upper, batch), batch, "sample", 1, torch.Generator().manual_seed(0)
        )
        uav = alloc.uav[:, 0]
        args = (batch.coords, batch.prizes, batch.route_lengths(), uav, v, layout, batch.end)
        subs = subproblems_from_allocation(*args)

        def full() -> Tensor:
            prize: Tensor = -lower(subs, "greedy", shrink=False).cost[:, 0]
            return prize

        def shrink() -> Tensor:
            prize: Tensor = -lower(subs, "greedy").cost[:, 0]
            return prize

        def shipped() -> Tensor:
            return route_allocation(lower, *args).prize.reshape(-1)

        t_full, p_full = _median_time(full, repeats)
        t_shrink, p_shrink = _median_time(shrink, repeats)
        t_ship, p_ship = _median_time(shipped, repeats)
    if not (torch.equal(p_full, p_shrink) and torch.equal(p_full, p_ship)):
        raise SystemExit(f"{name}: the three routings disagree")
    idle = int((~subs.choosable.any(dim=1)).sum())
    return {
        "scenario": name,
        "instances": batch_size,
        "subsets": subs.size,
        "idle_subsets": idle,
        "threads": torch.get_num_threads(),
        "full_s": round(t_full, 4),
        "shrink_s": round(t_shrink, 4),
        "shipped_s": round(t_ship, 4),
        "speedup": round(t_full / t_ship, 2),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--scenarios", nargs="+", choices=sorted(SCENARIOS), default=list(SCENARIOS))
    ap.add_argument("--batch", type=int, default=512, help="instances per batch")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    for name in args.scenarios:
        print(json.dumps(measure(name, args.batch, args.repeats)), flush=True)


if __name__ == "__main__":
    main()
