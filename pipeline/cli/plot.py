"""``dldrl plot INSTANCES SOLUTIONS --out routes.png``: draw routes as in the paper's Fig. 3.

Solutions are matched to instances by position, as ``dldrl check`` does, and every
drawn solution must pass the checker (the title shows the recomputed objective).
``--index K`` draws instance K (default 0); ``--all`` draws every instance of a
small file on one grid. The image format follows the ``--out`` suffix (png, pdf,
svg, ...).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from models.errors import InputError
from models.problem.checker import check_solution
from models.problem.io import load_instances, load_solutions
from pipeline.cli.argtypes import int_at_least
from pipeline.plots.routes import MAX_PANELS, route_figure


def add_parser(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = subparsers.add_parser(
        "plot",
        help="draw solution routes (paper Fig. 3)",
        description="Draw the depot, the tasks and each UAV's route of a solution; "
        "unvisited tasks are grey crosses. Solutions are matched to instances by position.",
    )
    p.add_argument("instances", type=Path, metavar="INSTANCES", help="instance file")
    p.add_argument("solutions", type=Path, metavar="SOLUTIONS", help="solution file")
    which = p.add_mutually_exclusive_group()
    which.add_argument(
        "--index",
        type=int_at_least(0),
        default=0,
        metavar="K",
        help="draw the K-th instance (0-based; default 0)",
    )
    which.add_argument(
        "--all",
        action="store_true",
        help=f"draw every instance on one grid (at most {MAX_PANELS})",
    )
    p.add_argument("--dpi", type=int_at_least(10), default=150, help="resolution (default 150)")
    p.add_argument("--out", type=Path, required=True, metavar="IMAGE", help="e.g. routes.png")


def run(args: argparse.Namespace) -> int:
    instances = load_instances(args.instances)
    solutions = load_solutions(args.solutions)
    if len(instances) != len(solutions):
        raise InputError(
            f"{args.instances} has {len(instances)} instances but {args.solutions} has "
            f"{len(solutions)} solutions: there must be one solution per instance, in order"
        )
    if args.all:
        if len(instances) > MAX_PANELS:
            raise InputError(
                f"--all draws at most {MAX_PANELS} instances and {args.instances} has "
                f"{len(instances)}; pick one with --index K"
            )
        picked = list(range(len(instances)))
    else:
        if args.index >= len(instances):
            raise InputError(
                f"--index {args.index}: {args.instances} has {len(instances)} instances "
                f"(valid: 0..{len(instances) - 1})"
            )
        picked = [args.index]
    for k in picked:
        result = check_solution(instances[k], solutions[k])
        if not result.feasible:
            raise InputError(
                f"{args.solutions}, solution {k} ({solutions[k].name!r}) fails the check "
                f"against {args.instances}, instance {k} ({instances[k].name!r}): "
                + "; ".join(result.errors)
            )
    fig = route_figure(
        [instances[k] for k in picked],
        [solutions[k] for k in picked],
        legend=len(picked) <= 4,  # legends crowd out small panels
    )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    try:
        fig.savefig(args.out, dpi=args.dpi)
    except ValueError as exc:  # an unknown image format, e.g. --out routes.xyz
        raise InputError(f"--out {args.out}: {exc}") from None
    print(f"drew {len(picked)} solution(s) -> {args.out}")
    return 0
