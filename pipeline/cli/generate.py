"""``dldrl generate``: write seeded uniform instances (paper Section V-A) to a file.

Instance ``i`` of a seed is the same whatever ``--start``/``--count`` split is used,
so large sets can be generated in pieces.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from models.problem.generate import DEFAULT_MAX_DISTANCE, generate_instances
from models.problem.io import save_instances
from pipeline.cli.argtypes import int_at_least, positive_float


def add_parser(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = subparsers.add_parser(
        "generate",
        help="write seeded uniform random instances",
        description="Write instances with depot and tasks uniform in [0, 1]^2 and unit prizes.",
    )
    p.add_argument(
        "--tasks",
        type=int_at_least(0),
        required=True,
        metavar="N",
        help="tasks per instance (>= 0)",
    )
    p.add_argument(
        "--uavs", type=int_at_least(1), required=True, metavar="V", help="UAVs per instance (>= 1)"
    )
    p.add_argument(
        "--count",
        type=int_at_least(1),
        required=True,
        metavar="K",
        help="number of instances (>= 1)",
    )
    p.add_argument(
        "--seed", type=int_at_least(0), required=True, metavar="S", help="random seed (>= 0)"
    )
    p.add_argument(
        "--max-distance",
        type=positive_float,
        default=DEFAULT_MAX_DISTANCE,
        metavar="D",
        help=f"maximum route length (> 0, default {DEFAULT_MAX_DISTANCE})",
    )
    p.add_argument(
        "--start",
        type=int_at_least(0),
        default=0,
        metavar="I",
        help="index of the first instance (>= 0, default 0)",
    )
    p.add_argument(
        "--out",
        type=Path,
        required=True,
        metavar="FILE",
        help="output file: .jsonl for JSON Lines, otherwise a JSON list",
    )


def run(args: argparse.Namespace) -> int:
    instances = generate_instances(
        n_tasks=args.tasks,
        n_uavs=args.uavs,
        count=args.count,
        seed=args.seed,
        max_distance=args.max_distance,
        start=args.start,
    )
    save_instances(args.out, instances)
    print(f"wrote {len(instances)} instances to {args.out}")
    return 0
