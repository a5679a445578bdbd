"""``dldrl solve``: solve instances with a named method and write checked-format solutions."""

from __future__ import annotations

import argparse
import logging
from collections.abc import Callable
from pathlib import Path

import torch

from models.lower.attention_model import AttentionModel
from models.problem.instance import InputError, Instance, Solution
from models.problem.io import load_instances, save_solutions
from pipeline.commands.argtypes import int_at_least, positive_float
from pipeline.config import require_device

log = logging.getLogger(__name__)

Solver = Callable[[list[Instance], argparse.Namespace], list[Solution]]


def _lower_model(args: argparse.Namespace) -> tuple[AttentionModel, torch.Generator]:
    """The lower-layer checkpoint of ``--model`` and a sampling generator from ``--seed``."""
    from pipeline.pretrain_lower import load_lower_model

    if args.model is None:
        raise InputError(f"--method {args.method} needs --model CHECKPOINT (a lower-layer one)")
    gen = torch.Generator(device=args.device)
    gen.manual_seed(args.seed)
    return load_lower_model(args.model, args.device), gen


def _solve_am(instances: list[Instance], args: argparse.Namespace) -> list[Solution]:
    from models.lower.solve import solve_single_uav

    model, gen = _lower_model(args)
    return solve_single_uav(
        model, instances, args.decode, args.samples, args.batch_size, gen, method="am"
    )


def _solve_dldrl(instances: list[Instance], args: argparse.Namespace) -> list[Solution]:
    from models.dldrl import solve_dldrl
    from pipeline.local_its import load_dldrl_models

    if args.model is None:
        raise InputError("--method dl-drl needs --model CHECKPOINT")
    upper, lower, layout = load_dldrl_models(args.model, args.device)
    gen = torch.Generator(device=args.device)
    gen.manual_seed(args.seed)
    return solve_dldrl(
        upper,
        lower,
        instances,
        args.decode,
        args.samples,
        max(1, args.batch_size // upper.n_uavs),  # B instances route B*V subsets
        gen,
        layout,
    )


def _solve_ortools(instances: list[Instance], args: argparse.Namespace) -> list[Solution]:
    from baselines.ortools_solver import solve_ortools

    limit = args.time_limit
    if args.ortools_gls and limit is None:
        limit = 1.0
    return [solve_ortools(inst, gls=args.ortools_gls, time_limit=limit) for inst in instances]


def _solve_pyvrp(instances: list[Instance], args: argparse.Namespace) -> list[Solution]:
    from baselines.pyvrp_solver import DEFAULT_TIME_LIMIT, solve_pyvrp

    limit = DEFAULT_TIME_LIMIT if args.time_limit is None else args.time_limit
    return [solve_pyvrp(inst, time_limit=limit, seed=args.seed) for inst in instances]


def _solve_kmeans_vnd(instances: list[Instance], args: argparse.Namespace) -> list[Solution]:
    from baselines.vnd import solve_kmeans_vnd

    return [solve_kmeans_vnd(inst, seed=args.seed) for inst in instances]


def _solve_kmeans_am(instances: list[Instance], args: argparse.Namespace) -> list[Solution]:
    from baselines.kmeans_am import solve_kmeans_am

    model, gen = _lower_model(args)
    return solve_kmeans_am(
        model, instances, args.decode, args.samples, args.batch_size, gen, seed=args.seed
    )


#: Samples per instance with --decode sampling when --samples is not given (paper).
DEFAULT_SAMPLES = {"dl-drl": 128, "am": 1280, "kmeans-am": 1280}

#: Method name -> solver. Later layers and baselines register here.
METHODS: dict[str, Solver] = {
    "am": _solve_am,
    "dl-drl": _solve_dldrl,
    "ortools": _solve_ortools,
    "pyvrp": _solve_pyvrp,
    "kmeans-vnd": _solve_kmeans_vnd,
    "kmeans-am": _solve_kmeans_am,
}


def add_parser(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = subparsers.add_parser(
        "solve",
        help="solve instances with a method and write solutions",
        description="Solve every instance of INSTANCES and write one solution per instance.",
    )
    p.add_argument("instances", type=Path, metavar="INSTANCES")
    p.add_argument("--method", required=True, choices=sorted(METHODS))
    p.add_argument("--model", help="model checkpoint path")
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
        "(default 1); plain ortools descent has none unless given",
    )
    p.add_argument(
        "--ortools-gls",
        action="store_true",
        help="ortools: guided local search until --time-limit instead of plain descent "
        "(worse than descent at short limits)",
    )
    p.add_argument("--device", default="cpu", help="cpu or cuda[:k]")
    p.add_argument("--out", type=Path, required=True, metavar="SOLUTIONS")


def run(args: argparse.Namespace) -> int:
    require_device(args.device, "--device")
    if args.samples is None:
        args.samples = DEFAULT_SAMPLES.get(args.method, 1)
    instances = load_instances(args.instances)
    solutions = METHODS[args.method](instances, args)
    save_solutions(args.out, solutions)
    total = sum(s.time_s for s in solutions)
    mean = sum(s.objective for s in solutions) / max(len(solutions), 1)
    print(
        f"solved {len(solutions)} instances with {args.method}: mean objective {mean:.4f}, "
        f"{total / max(len(solutions), 1):.4f} s per instance -> {args.out}"
    )
    return 0
