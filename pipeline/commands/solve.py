"""``dldrl solve``: solve instances with a named method and write checked-format solutions."""

from __future__ import annotations

import argparse
import logging
from collections.abc import Callable
from pathlib import Path

import torch

from baselines.milp import DEFAULT_MAX_TASKS as MILP_MAX_TASKS
from baselines.milp import DEFAULT_TIME_LIMIT as MILP_TIME_LIMIT
from models.lower.attention_model import AttentionModel
from models.problem.instance import InputError, Instance, Solution, label_routes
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


def _its_variant(path: str) -> str:
    """The ``its.variant`` a DL-DRL checkpoint was trained with."""
    from storage.checkpoints import CheckpointError, load_checkpoint

    ckpt = load_checkpoint(path)
    try:
        return str(ckpt["run_config"]["its"]["variant"])
    except (KeyError, TypeError):
        raise CheckpointError(f"{path}: DL-DRL checkpoint has no run_config.its.variant") from None


def _solve_dldrl(
    instances: list[Instance], args: argparse.Namespace, variant: str | None = None
) -> list[Solution]:
    """DL-DRL; with ``variant``, the checkpoint must have been trained with that ITS variant."""
    from models.dldrl import solve_dldrl
    from pipeline.local_its import load_dldrl_models

    if args.model is None:
        raise InputError(f"--method {args.method} needs --model CHECKPOINT")
    upper, lower, layout = load_dldrl_models(args.model, args.device)
    _check_fleet_size(instances, upper.n_uavs, args)
    if variant is not None:
        found = _its_variant(args.model)
        if found != variant:
            raise InputError(
                f"--method {args.method} takes a checkpoint trained with its.variant = "
                f"{variant!r}, but {args.model} was trained with its.variant = {found!r}; "
                "use --method dl-drl for it"
            )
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
        method=args.method,
    )


def _resolve_registry_model(args: argparse.Namespace) -> None:
    """Turn ``--model models:/<name>@<alias>`` into the checkpoint it registers."""
    from pipeline.registry import is_model_uri, resolve_model

    args.model_uri = args.model
    if args.model is not None and is_model_uri(args.model):
        args.model = str(resolve_model(args.model, args.tracking_uri))


def _check_fleet_size(instances: list[Instance], n_uavs: int, args: argparse.Namespace) -> None:
    """A model allocates to the V it was trained for; never solve another V silently."""
    wrong = next((i for i in instances if i.n_uavs != n_uavs), None)
    if wrong is None:
        return
    from pipeline.registry import describe_models

    try:
        known = describe_models(args.tracking_uri)
    except Exception as exc:  # the registry is optional for path models
        known = f"(registry not readable: {type(exc).__name__})"
    raise InputError(
        f"instance {wrong.name!r}: n_uavs is {wrong.n_uavs} but {args.model_uri} allocates to "
        f"{n_uavs} UAVs; choose a model trained for V={wrong.n_uavs}. Registered models: {known}"
    )


def _solve_dldrl_i(instances: list[Instance], args: argparse.Namespace) -> list[Solution]:
    """DL-DRL-I (paper V-C): the same solver on a checkpoint whose layers were trained
    independently (``dldrl its`` with ``its.variant = "independent"``)."""
    return _solve_dldrl(instances, args, variant="independent")


def _solve_milp(instances: list[Instance], args: argparse.Namespace) -> list[Solution]:
    """The MILP of eqs. 1-8 under HiGHS; prints each instance's proven bound and gap."""
    from baselines.milp import check_size, solve_milp

    check_size(instances, args.milp_max_tasks)  # refuse before any work
    limit = MILP_TIME_LIMIT if args.time_limit is None else args.time_limit
    solutions = []
    for inst in instances:
        result = solve_milp(inst, time_limit=limit, max_tasks=args.milp_max_tasks)
        print(result.summary())
        solutions.append(result.solution)
    return solutions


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
DEFAULT_SAMPLES = {"dl-drl": 128, "dl-drl-i": 128, "am": 1280, "kmeans-am": 1280}

#: Method name -> solver. Later layers and baselines register here.
METHODS: dict[str, Solver] = {
    "am": _solve_am,
    "dl-drl": _solve_dldrl,
    "dl-drl-i": _solve_dldrl_i,
    "milp": _solve_milp,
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
        "--polish",
        action="store_true",
        help="post-process every solution: 2-opt/or-opt each route, then insert unvisited "
        "tasks that fit (method label gets '+polish'; its time is added to time_s)",
    )
    p.add_argument(
        "--polish-time-limit",
        type=positive_float,
        default=1.0,
        metavar="SECONDS",
        help="polish time cap per instance (default 1)",
    )
    p.add_argument("--out", type=Path, required=True, metavar="SOLUTIONS")


def run(args: argparse.Namespace) -> int:
    require_device(args.device, "--device")
    if args.samples is None:
        args.samples = DEFAULT_SAMPLES.get(args.method, 1)
    instances = load_instances(args.instances)
    _resolve_registry_model(args)
    solutions = METHODS[args.method](instances, args)
    if args.polish:
        from baselines.polish import polish

        solutions = [
            polish(inst, sol, args.polish_time_limit)
            for inst, sol in zip(instances, solutions, strict=True)
        ]
    # Echo the user's task ids (when the instances have them) next to the indices.
    solutions = [label_routes(i, s) for i, s in zip(instances, solutions, strict=True)]
    save_solutions(args.out, solutions)
    total = sum(s.time_s for s in solutions)
    mean = sum(s.objective for s in solutions) / max(len(solutions), 1)
    label = args.method + ("+polish" if args.polish else "")
    print(
        f"solved {len(solutions)} instances with {label}: mean objective {mean:.4f}, "
        f"{total / max(len(solutions), 1):.4f} s per instance -> {args.out}"
    )
    return 0
