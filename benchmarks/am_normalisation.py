"""``--method am``'s recall on PyVRP-flown single-UAV sets: extent or range normalisation.

PyVRP (1 s) solves U{V}-N{N} uniform instances (seed 1234, ``uniform_coords``,
D = 2); each route's visited tasks become one single-UAV instance with the same
depot and D. PyVRP flew every such set in full, so a tour through all of its
tasks exists and the recall (tasks collected / tasks in the set) of a perfect
router is 1. The lower layer of ``--model`` routes every set greedily twice:

* **extent**: each set scaled by its bounding box (:func:`normalise`, what
  ``--method am`` did before): a set spanning half the square is shown at D = 4;
* **range**: ``dldrl solve --method am`` (:func:`pipeline.solvers.solve`), which
  shows each set at the model's training D where it then fits the unit square
  (:func:`normalise_to_range`).

Both are timed on the loaded model (``solve_single_uav``), and the range row's routes
must equal what :func:`pipeline.solvers.solve` gives. Every solution passes the
checker first. The table also gives the mean D the model was shown. PyVRP's time
limit makes the sets depend a little on the machine's load (one task in 1 384 moved
between two runs); ``--pyvrp-iterations`` gives sets that every run builds alike.
Usage (under a minute on 2 cores; nothing else running for timings)::

    .venv/bin/python -m benchmarks.am_normalisation --model checkpoints/dldrl-cont2-u4-n80.pt
"""

from __future__ import annotations

import argparse
import subprocess
import time
from collections.abc import Callable

import numpy as np
import torch

from classical.pyvrp_solver import solve_pyvrp
from models.lower.solve import solve_single_uav
from models.problem.checker import check_solution
from models.problem.generate import generate_instances
from models.problem.instance import Instance, Solution
from models.problem.normalise import normalise, normalise_to_range
from pipeline.solvers import SolveOptions, solve
from storage.model_files import load_lower_router


def cpu_model() -> str:
    """lscpu's model name (the timings depend on it)."""
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        return "unknown (no lscpu)"
    for line in out.splitlines():
        if line.startswith("Model name:"):
            return line.split(":", 1)[1].strip()
    return "unknown"


def _checked(instance: Instance, solution: Solution) -> float:
    """The objective of ``solution``, which must pass the checker."""
    result = check_solution(instance, solution)
    if not result.feasible:
        raise RuntimeError(f"{instance.name}: infeasible solution: {result.errors}")
    return float(result.objective)


def flown_sets(
    n_tasks: int, n_uavs: int, count: int, seed: int, limit: float, iterations: int | None
) -> list[Instance]:
    """One single-UAV instance per non-empty PyVRP route of each instance: the tasks it
    visited (in index order: the model must not see PyVRP's order), depot and D kept."""
    out = []
    for inst in generate_instances(n_tasks, n_uavs, count, seed):
        solution = solve_pyvrp(inst, limit, iterations=iterations)
        _checked(inst, solution)
        for k, route in enumerate(solution.routes):
            if not route:
                continue
            mine = np.sort(np.asarray(route))
            out.append(
                Instance(
                    depot=inst.depot,
                    tasks=inst.tasks[mine],
                    n_uavs=1,
                    max_distance=inst.max_distance,
                    name=f"{inst.name}-uav{k}",
                )
            )
    return out


def recall(sets: list[Instance], solutions: list[Solution]) -> tuple[float, float]:
    """(mean recall over the sets, tasks collected / tasks in all sets), unit prizes."""
    got = np.array([_checked(i, s) for i, s in zip(sets, solutions, strict=True)])
    size = np.array([i.n_tasks for i in sets], dtype=float)
    return float(np.mean(got / size)), float(got.sum() / size.sum())


def timed(run: Callable[[], list[Solution]]) -> tuple[list[Solution], float]:
    t0 = time.perf_counter()
    solutions = run()
    return solutions, time.perf_counter() - t0


def report(path: str, sets: list[Instance]) -> None:
    """The recall table of model ``path`` on ``sets``, both normalisations."""
    model, train_d = load_lower_router(path)
    old, old_s = timed(lambda: solve_single_uav(model, sets, "greedy"))
    new, new_s = timed(lambda: solve_single_uav(model, sets, "greedy", train_distance=train_d))
    cli = solve(sets, SolveOptions(method="am", model=path))
    if [s.routes for s in cli] != [s.routes for s in new]:
        raise RuntimeError("--method am's routes differ from solve_single_uav's at the training D")
    fits = sum(normalise_to_range(s, train_d)[1] == train_d / s.max_distance for s in sets)
    rows = [
        ("extent (normalise)", old, old_s, [normalise(s)[0].max_distance for s in sets]),
        ("range (--method am)", new, new_s, [normalise_to_range(s, train_d)[0].max_distance
                                             for s in sets]),
    ]  # fmt: skip
    print(f"\nmodel {path}, greedy, training D {train_d:g}; {fits} of {len(sets)} sets fit")
    print("| normalisation | mean recall | pooled recall | mean D shown | s per set |")
    print("|---|---:|---:|---:|---:|")
    for label, solutions, seconds, shown in rows:
        mean, pooled = recall(sets, solutions)
        print(
            f"| {label} | {mean:.4f} | {pooled:.4f} | {np.mean(shown):.2f} | "
            f"{seconds / len(sets):.4f} |"
        )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument(
        "--model", nargs="+", default=["checkpoints/dldrl-cont2-u4-n80.pt"],
        help="one or more models, each measured on the same sets",
    )  # fmt: skip
    parser.add_argument("--tasks", type=int, default=80)
    parser.add_argument("--uavs", type=int, default=4)
    parser.add_argument("--count", type=int, default=20)
    parser.add_argument("--seed", type=int, default=1234)
    parser.add_argument("--pyvrp-time", type=float, default=1.0, help="PyVRP s per instance")
    parser.add_argument(
        "--pyvrp-iterations", type=int, default=None, help="stop PyVRP after N iterations instead"
    )
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    print(f"CPU: {cpu_model()}; torch threads 1")
    t0 = time.perf_counter()
    sets = flown_sets(
        args.tasks, args.uavs, args.count, args.seed, args.pyvrp_time, args.pyvrp_iterations
    )
    budget = f"{args.pyvrp_time:g} s"
    if args.pyvrp_iterations:
        budget = f"{args.pyvrp_iterations} iterations"
    print(
        f"{len(sets)} PyVRP-flown sets ({np.mean([s.n_tasks for s in sets]):.1f} tasks on "
        f"average) from {args.count} U{args.uavs}-N{args.tasks} instances, seed {args.seed}, "
        f"PyVRP {budget}: {time.perf_counter() - t0:.1f} s"
    )
    for path in args.model:
        report(path, sets)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
