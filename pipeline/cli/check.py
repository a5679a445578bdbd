"""``dldrl check INSTANCES SOLUTIONS``: verify solutions with the reference checker.

Prints one line per instance (name, recomputed objective, ``ok`` or the reasons)
and a final mean-objective line. Exit status 0 when every solution is feasible and
accurately reported, 1 otherwise, 2 for unreadable input or a count mismatch.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from models.problem.checker import check_all
from models.problem.io import load_instances, load_solutions


def add_parser(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = subparsers.add_parser(
        "check",
        help="verify solutions against their instances",
        description="Recompute every solution's objective and route lengths and report "
        "infeasible or misreported ones. Solutions are matched to instances by position.",
    )
    p.add_argument("instances", type=Path, metavar="INSTANCES", help="instance file")
    p.add_argument("solutions", type=Path, metavar="SOLUTIONS", help="solution file")


def run(args: argparse.Namespace) -> int:
    instances = load_instances(args.instances)
    solutions = load_solutions(args.solutions)
    results = check_all(instances, solutions)
    for r in results:
        verdict = "ok" if r.feasible else "FAIL: " + "; ".join(r.errors)
        print(f"{r.name}\t{r.objective:.10g}\t{verdict}")
    mean = math.fsum(r.objective for r in results) / len(results)
    failed = [r.name for r in results if not r.feasible]
    print(f"mean objective {mean:.10g} over {len(results)} instances ({len(failed)} failed)")
    if failed:
        shown = ", ".join(failed[:10]) + (", ..." if len(failed) > 10 else "")
        print(
            f"dldrl check: {len(failed)} of {len(results)} solutions failed the check: {shown}",
            file=sys.stderr,
        )
        return 1
    return 0
