"""Where a DL-DRL model loses against PyVRP: its allocation or its routing.

On fresh instances of each fleet size, four numbers per instance, each solution
checked:

* **DL-DRL greedy**: the model's greedy allocation routed by its lower layer;
* **same allocation, best of 8 lower routes**: that allocation, each UAV's subset
  routed greedily on its 8 symmetric copies and the best route kept
  (``dldrl solve --lower-augment 8``);
* **same allocation, PyVRP routes**: each UAV's allocated tasks routed by PyVRP
  alone (one UAV, its own range, the end depot), so only the routing changes;
* **PyVRP**: PyVRP on the whole instance, allocating and routing.

The gap to the third is the lower layer's, from the third to the fourth the upper
layer's. It also counts how many UAVs the greedy allocation leaves with at most one
task (a fleet model that cannot tell its UAVs apart piles the tasks onto a few).

The instances are missions of N = 100 (``models/problem/missions.py``) for a
V-agnostic model, or with ``--tasks N`` the paper's uniform instances (unit prizes,
D = 2) of N tasks for the model's own V.

Usage (nothing else running)::

    .venv/bin/python -m benchmarks.allocation_gap --model checkpoints/dldrl-top-n100.pt
    .venv/bin/python -m benchmarks.allocation_gap --model checkpoints/dldrl-cont2-u4-n200.pt \
        --tasks 200
"""

from __future__ import annotations

import argparse
import json
from dataclasses import replace

import numpy as np
import torch

from classical.pyvrp_solver import solve_pyvrp
from models.adapter import LowerDecode
from models.dldrl import UpperPolicy, allocate_tasks, encode_tasks, normalised_batch, solve_dldrl
from models.lower.attention_model import AttentionModel
from models.lower.subproblems import Layout
from models.problem.checker import check_solution
from models.problem.generate import generate_instances
from models.problem.instance import Instance, Solution
from models.problem.missions import MissionSpec, mission_instances
from models.upper.fleet_model import FleetAllocationPolicy
from pipeline.its.local import load_dldrl_models


def _checked(instance: Instance, solution: Solution) -> float:
    """The objective of ``solution``, which must pass the checker."""
    result = check_solution(instance, solution)
    if not result.feasible:
        raise RuntimeError(f"{instance.name}: infeasible solution: {result.errors}")
    return float(result.objective)


def uav_missions(instance: Instance, allocation: np.ndarray) -> list[Instance]:
    """One single-UAV instance per UAV of ``instance``: its allocated tasks, its range."""
    out = []
    for k in range(instance.n_uavs):
        mine = np.flatnonzero(allocation == k)
        out.append(
            replace(
                instance,
                tasks=instance.tasks[mine],
                prizes=instance.prizes[mine],
                n_uavs=1,
                max_distance=instance.range_of(k),
                uav_ranges=None,
                task_ids=None,
                name=f"{instance.name}-uav{k}",
            )
        )
    return out


def measure(
    models: tuple[UpperPolicy, AttentionModel, Layout],
    v: int,
    count: int,
    seed: int,
    time_limit: float,
    tasks: int = 0,
) -> dict[str, float]:
    """Mean of each number over ``count`` instances: missions of 100 tasks, or with
    ``tasks`` uniform instances of that many."""
    upper, lower, layout = models
    if tasks:
        instances = generate_instances(tasks, v, count, seed)
    else:
        instances = mission_instances(
            100, count, seed, MissionSpec(fleet=(v, v), ranges=(0.5, 3.5))
        )
    agnostic = isinstance(upper, FleetAllocationPolicy)
    greedy = solve_dldrl(upper, lower, instances, "greedy", layout=layout)
    copies = solve_dldrl(
        upper, lower, instances, "greedy", layout=layout, lower_decode=LowerDecode(8)
    )
    batch = normalised_batch(instances, ranges=agnostic)
    with torch.no_grad():
        alloc = allocate_tasks(upper, encode_tasks(upper, batch), batch, "greedy", 1, None)
    allocation = alloc.uav[:, 0].numpy()
    rows: dict[str, list[float]] = {
        "dldrl": [],
        "lower_aug8": [],
        "rerouted": [],
        "pyvrp": [],
        "idle": [],
    }
    for i, inst in enumerate(instances):
        rows["dldrl"].append(_checked(inst, greedy[i]))
        rows["lower_aug8"].append(_checked(inst, copies[i]))
        total = 0.0
        for sub in uav_missions(inst, allocation[i]):
            total += _checked(sub, solve_pyvrp(sub, time_limit))
        rows["rerouted"].append(total)
        rows["pyvrp"].append(_checked(inst, solve_pyvrp(inst, 1.0)))
        rows["idle"].append(float(sum(len(r) <= 1 for r in greedy[i].routes)))
    return {"uavs": v, **{k: float(np.mean(x)) for k, x in rows.items()}}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--model", required=True, help="a DL-DRL checkpoint")
    parser.add_argument("--uavs", type=int, nargs="+", help="default: 2 4 6, or the model's V")
    parser.add_argument("--tasks", type=int, default=0, help="uniform instances of N tasks")
    parser.add_argument("--count", type=int, default=20)
    parser.add_argument("--seed", type=int, default=1234)
    parser.add_argument("--subset-time", type=float, default=0.3, help="PyVRP s per UAV")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    models = load_dldrl_models(args.model)
    fleet = models[0].n_uavs
    if fleet is None:
        uavs = args.uavs or [2, 4, 6]
    elif not args.tasks:
        raise SystemExit(f"{args.model}: allocates to V = {fleet}; give --tasks N")
    elif args.uavs not in (None, [fleet]):
        raise SystemExit(f"{args.model}: allocates to V = {fleet} only, not --uavs {args.uavs}")
    else:
        uavs = [fleet]
    print(
        "| V | DL-DRL greedy | same allocation, best of 8 lower routes | "
        "same allocation, PyVRP routes | PyVRP 1 s | UAVs with <= 1 task |"
    )
    print("|---|---:|---:|---:|---:|---:|")
    for v in uavs:
        r = measure(models, v, args.count, args.seed, args.subset_time, args.tasks)
        print(
            f"| {v} | {r['dldrl']:.2f} | {r['lower_aug8']:.2f} | {r['rerouted']:.2f} | "
            f"{r['pyvrp']:.2f} | {r['idle']:.2f} of {v} |",
            flush=True,
        )
        print(json.dumps(r), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
