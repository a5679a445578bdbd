"""Polish: PyVRP's local search against a short warm-started ILS, from the same start.

Every instance starts from the same DL-DRL greedy solution. Two searches improve
it, each never losing a task:

* ``pyvrp-ls`` (``--polish``): one exhaustive pass of PyVRP's local search (no
  perturbation);
* ``ils`` (``--refine pyvrp``): PyVRP's iterated local search warm-started from the
  start, with a budget equal to the local search's own mean time, so that the two
  compare at equal time.

The hand-written insertion polish these replaced (2-opt, or-opt, insertion) was
measured by this script at commit 24fddaa; docs/BENCHMARKS.md keeps its figures.

Every objective passes the checker. One process, instances one at a time; run with
nothing else on the machine. Prints a Markdown table::

    .venv/bin/python -m benchmarks.polish_search [--sizes 80 200 500 1000] [--count 20]
"""

from __future__ import annotations

import argparse
import functools
import statistics
import time
from collections.abc import Callable

from classical.pyvrp_solver import pyvrp_local_search, refine_pyvrp
from models.dldrl import solve_dldrl
from models.problem.checker import check_solution
from models.problem.generate import generate_instances
from models.problem.instance import Instance, Solution
from pipeline.its.local import load_dldrl_models


def _timed(
    insts: list[Instance], starts: list[Solution], fn: Callable[[Instance, Solution], Solution]
) -> tuple[float, float]:
    """Mean objective and mean search time (the start's time excluded)."""
    objs, times = [], []
    for inst, start in zip(insts, starts, strict=True):
        t0 = time.perf_counter()
        sol = fn(inst, start)
        times.append(time.perf_counter() - t0)
        result = check_solution(inst, sol)
        if not result.feasible or sol.objective < start.objective:
            raise AssertionError(f"{inst.name}: {result.errors} {sol.objective}")
        objs.append(result.objective)
    return statistics.fmean(objs), statistics.fmean(times)


def _ils(inst: Instance, start: Solution, time_limit: float) -> Solution:
    return refine_pyvrp(inst, start, time_limit)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--sizes", type=int, nargs="+", default=[80, 200, 500, 1000])
    ap.add_argument("--uavs", type=int, default=4)
    ap.add_argument("--count", type=int, default=20)
    ap.add_argument("--seed", type=int, default=1234)
    ap.add_argument("--model", default="checkpoints/dldrl-u4-n80.pt")
    args = ap.parse_args()
    upper, lower, layout = load_dldrl_models(args.model)
    print("| N | start (greedy) | PyVRP LS | time | ILS at the LS's time |")
    print("|---|---|---|---|---|")
    for n in args.sizes:
        insts = generate_instances(n, args.uavs, args.count, args.seed)
        starts = solve_dldrl(upper, lower, insts, "greedy", 1, 64, None, layout)
        base = statistics.fmean(s.objective for s in starts)
        ls, t_ls = _timed(insts, starts, pyvrp_local_search)
        ils, t_ils = _timed(insts, starts, functools.partial(_ils, time_limit=t_ls))
        print(
            f"| {n} | {base:.2f} | {ls:.2f} | {t_ls:.3f} s | {ils:.2f} ({t_ils:.3f} s) |",
            flush=True,
        )


if __name__ == "__main__":
    main()
