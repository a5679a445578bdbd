"""``dldrl solve``: solve instances with a named method and write checked-format solutions."""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

from classical.milp import DEFAULT_MAX_TASKS as MILP_MAX_TASKS
from classical.milp import DEFAULT_TIME_LIMIT as MILP_TIME_LIMIT
from classical.pyvrp_solver import LOCAL_SEARCH_SUFFIX, refine_suffix
from models.errors import InputError
from models.precision import PRECISIONS
from models.problem.instance import label_routes
from models.problem.io import load_instances, save_solutions
from models.training.config import require_device
from pipeline.cli.argtypes import int_at_least, positive_float
from pipeline.solvers import METHODS, MODEL_METHODS, REFINERS, SolveOptions, solve

log = logging.getLogger(__name__)


def add_parser(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = subparsers.add_parser(
        "solve",
        help="solve instances with a method and write solutions",
        description="Solve every instance of INSTANCES and write one solution per instance.",
    )
    p.add_argument("instances", type=Path, metavar="INSTANCES")
    p.add_argument("--method", required=True, choices=sorted(METHODS))
    p.add_argument(
        "--model",
        help="model checkpoint path (dl-drl: any DL-DRL checkpoint; dl-drl-i: one trained "
        "with its.variant = 'independent'; am, kmeans-am: a lower-layer one), or a "
        "registry URI such as models:/dldrl-u4-n80@champion",
    )
    p.add_argument(
        "--tracking-uri",
        help="MLflow registry for models:/ URIs (default: $MLFLOW_TRACKING_URI, else the "
        "project's store under ~/.dldrl)",
    )
    p.add_argument("--decode", choices=["greedy", "sampling"], default="greedy")
    p.add_argument(
        "--samples",
        type=int_at_least(1),
        default=None,
        metavar="K",
        help="samples per instance with --decode sampling (default: the paper's, 128 for "
        "dl-drl and 1280 for am and kmeans-am)",
    )
    p.add_argument(
        "--batch-size",
        type=int_at_least(1),
        default=256,
        help="instances per forward pass (divided by K when sampling)",
    )
    p.add_argument(
        "--seed",
        type=int_at_least(0),
        default=0,
        help="seed of sampling, of K-means (kmeans-vnd, kmeans-am) and of PyVRP",
    )
    p.add_argument(
        "--time-limit",
        type=positive_float,
        metavar="SECONDS",
        help="search time per instance: pyvrp (default 1), ortools with --ortools-gls "
        f"(default 1), milp (default {MILP_TIME_LIMIT:g}); plain ortools descent has none "
        "unless given",
    )
    p.add_argument(
        "--milp-max-tasks",
        type=int_at_least(1),
        default=MILP_MAX_TASKS,
        metavar="N",
        help=f"milp: refuse instances with more tasks (default {MILP_MAX_TASKS}: beyond that "
        "the MILP does not finish)",
    )
    p.add_argument(
        "--ortools-gls",
        action="store_true",
        help="ortools: guided local search until --time-limit instead of plain descent "
        "(worse than descent at short limits)",
    )
    p.add_argument("--device", default="cpu", help="cpu or cuda[:k]")
    p.add_argument(
        "--precision",
        choices=PRECISIONS,
        default="auto",
        help="dl-drl, dl-drl-i: inference precision; auto (default) is bf16 on CPUs with "
        "AMX or AVX512-BF16 and on CUDA devices with bf16, else fp32 (lengths and "
        "feasibility are float64 either way)",
    )
    p.add_argument(
        "--polish",
        action="store_true",
        help="post-process every solution with one exhaustive pass of PyVRP's local search "
        "(node and route operators, no perturbation; never loses a task; label gets "
        "' + PyVRP LS', its time is added to time_s)",
    )
    p.add_argument(
        "--augment",
        type=int_at_least(1),
        default=1,
        metavar="K",
        help="dl-drl, dl-drl-i, am: decode K transformed copies of every instance (the 8 "
        "symmetries of the square; for dl-drl beyond 8 also random task orders) in one "
        "batch and keep the best solution (default 1: none; am: at most 8)",
    )
    p.add_argument(
        "--lower-augment",
        type=int_at_least(1),
        default=1,
        metavar="K",
        help="dl-drl, dl-drl-i: route every UAV's task subset on K symmetric copies (at "
        "most 8) and keep each UAV's best route; candidates are ranked by the sum "
        "(default 1: one greedy route per UAV, the paper's)",
    )
    p.add_argument(
        "--lower-samples",
        type=int_at_least(0),
        default=0,
        metavar="S",
        help="dl-drl, dl-drl-i: also sample S routes per UAV subset (on each "
        "--lower-augment copy, besides its greedy route) and keep the best (default 0)",
    )
    p.add_argument(
        "--lower-top",
        type=int_at_least(0),
        default=0,
        metavar="M",
        help="dl-drl, dl-drl-i: with several upper candidates (sampling, --augment), route "
        "all greedily first and give the --lower-augment/--lower-samples routes only to "
        "the M best (default 0: to all)",
    )
    p.add_argument(
        "--refine",
        choices=REFINERS,
        help="warm-start a search from every solution of the method: 'pyvrp' runs PyVRP's "
        "iterated local search for --refine-time seconds (the result never has fewer "
        "tasks than the start; label gets ' → PyVRP S s')",
    )
    p.add_argument(
        "--refine-time",
        type=positive_float,
        default=1.0,
        metavar="SECONDS",
        help="wall time of the refinement per instance, set-up included (default 1)",
    )
    p.add_argument("--out", type=Path, required=True, metavar="SOLUTIONS")


def options_from_args(args: argparse.Namespace) -> SolveOptions:
    """The typed options of a parsed ``dldrl solve`` command line."""
    if args.method in MODEL_METHODS and args.model is None:
        raise InputError(
            f"--method {args.method} needs --model CHECKPOINT (a path or a models:/ URI)"
        )
    return SolveOptions(
        method=args.method,
        model=args.model,
        tracking_uri=args.tracking_uri,
        decode=args.decode,
        samples=args.samples or 0,
        batch_size=args.batch_size,
        seed=args.seed,
        time_limit=args.time_limit,
        ortools_gls=args.ortools_gls,
        milp_max_tasks=args.milp_max_tasks,
        device=args.device,
        precision=args.precision,
        augment=args.augment,
        lower_augment=args.lower_augment,
        lower_samples=args.lower_samples,
        lower_top=args.lower_top,
        polish=args.polish,
        refine=args.refine,
        refine_time=args.refine_time,
    )


def run(args: argparse.Namespace) -> int:
    require_device(args.device, "--device")
    options = options_from_args(args)  # checked before the instances are read
    instances = load_instances(args.instances)
    solutions = solve(instances, options)
    # Echo the user's task ids (when the instances have them) next to the indices.
    solutions = [label_routes(i, s) for i, s in zip(instances, solutions, strict=True)]
    save_solutions(args.out, solutions)
    total = sum(s.time_s for s in solutions)
    mean = sum(s.objective for s in solutions) / max(len(solutions), 1)
    label = args.method + (LOCAL_SEARCH_SUFFIX if args.polish else "")
    if args.refine:
        label += refine_suffix(args.refine_time)
    print(
        f"solved {len(solutions)} instances with {label}: mean objective {mean:.4f}, "
        f"{total / max(len(solutions), 1):.4f} s per instance -> {args.out}"
    )
    return 0
