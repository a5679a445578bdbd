"""Teacher labels per CPU-second, and what they are worth, at each PyVRP budget.

For each N and budget, the same K uniform U{V} instances (seed 2024, D = 2) are
labelled by the pipeline's own shard builder (``pipeline.labels.teacher.
InstanceLabelShard``: PyVRP, then the checker) in this process, one core. It
reports labels per CPU-second (user + system time of this process, which is what
a label worker spends), labels per wall-second, and the mean objective and share of
tasks visited, the labels' quality.

Usage (nothing else running)::

    .venv/bin/python -m benchmarks.label_rate --tasks 80 200 --budgets 0.05 0.1 0.2 0.5 1 --count 20
"""

from __future__ import annotations

import argparse
import json
import platform
import subprocess
import time

from pipeline.labels.teacher import InstanceLabelShard, Teacher
from storage.label_store import table_to_instance_labels


def cpu_name() -> str:
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        return platform.processor()
    for line in out.splitlines():
        if line.startswith("Model name:"):
            return line.split(":", 1)[1].strip()
    return platform.processor()


def measure(n_tasks: int, n_uavs: int, budget: float, count: int) -> dict[str, float]:
    build = InstanceLabelShard(Teacher("pyvrp", budget), 2024, count, count, n_tasks, n_uavs)
    cpu0, wall0 = time.process_time(), time.perf_counter()
    rows = table_to_instance_labels(build(0))
    cpu, wall = time.process_time() - cpu0, time.perf_counter() - wall0
    return {
        "tasks": n_tasks,
        "uavs": n_uavs,
        "budget_s": budget,
        "count": count,
        "labels_per_cpu_s": round(count / cpu, 3),
        "labels_per_wall_s": round(count / wall, 3),
        "objective": round(float(rows.objective.mean()), 2),
        "visited_share": round(float(rows.objective.mean()) / n_tasks, 4),
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--tasks", type=int, nargs="+", default=[80, 200])
    p.add_argument("--uavs", type=int, default=4)
    p.add_argument("--budgets", type=float, nargs="+", default=[0.05, 0.1, 0.2, 0.5, 1.0])
    p.add_argument("--count", type=int, default=20)
    args = p.parse_args()
    print(json.dumps({"cpu": cpu_name()}), flush=True)
    for n in args.tasks:
        for b in args.budgets:
            print(json.dumps(measure(n, args.uavs, b, args.count)), flush=True)


if __name__ == "__main__":
    main()
