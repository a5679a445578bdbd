"""``dldrl its``: run the whole ITS schedule locally in one process, resumably."""

from __future__ import annotations

import argparse
import dataclasses
import os
from pathlib import Path

from models.configs import flatten, load_config
from models.errors import InputError
from models.training.its_schedule import its_schedule
from pipeline.cli.argtypes import int_at_least
from pipeline.config import ITSRunConfig
from pipeline.its.local import ITSRun
from pipeline.tracking.mlflow_run import MLflowCallbacks, check_tracking_uri


def add_parser(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = subparsers.add_parser(
        "its",
        help="train both layers under the ITS schedule in one process (no cluster)",
        description="Pre-train the lower layer, then train the upper and lower layers "
        "interactively (Algorithm 1). A checkpoint is written after every step; "
        "--resume continues from it. For a cluster use pipeline/run_its.py.",
    )
    p.add_argument("--config", type=Path, help="TOML config (see configs/its_*.toml)")
    p.add_argument(
        "--instances",
        metavar="SET",
        help="train on this stored instance set (a .zarr path or URI): sets the config's "
        "[problem] instances",
    )
    p.add_argument("--out", type=Path, required=True, help="checkpoint path to write")
    p.add_argument("--resume", action="store_true", help="continue from --out if it exists")
    p.add_argument("--max-steps", type=int_at_least(1), help="stop after this many steps")
    p.add_argument(
        "--tracking-uri",
        default=os.environ.get("MLFLOW_TRACKING_URI"),
        help="MLflow store, sqlite:////abs/path.db (default: $MLFLOW_TRACKING_URI; none: "
        "the JSON Lines curve beside --out only)",
    )
    p.add_argument("--experiment", default="dldrl", help="MLflow experiment name")
    p.add_argument("--quiet", action="store_true", help="no per-step progress lines")


def with_instances(config: ITSRunConfig, given: str) -> ITSRunConfig:
    """``config`` training on the set ``given``: a URI, or a path made absolute as a
    ``file://`` URI (what ``[problem] instances`` holds)."""
    uri = given if "://" in given else f"file://{Path(given).resolve()}"
    problem = dataclasses.replace(config.problem, instances=uri)
    return dataclasses.replace(config, problem=problem)


def run(args: argparse.Namespace) -> int:
    from pipeline.its.inits import located_inits
    from pipeline.its.local import run_its_local

    if args.config is None and not (args.resume and args.out.exists()):
        raise InputError("--config is needed unless --resume finds the checkpoint --out")
    config = load_config(args.config, ITSRunConfig) if args.config else None
    if args.instances:
        if config is None:
            raise InputError("--instances goes with --config (a resume keeps the run's set)")
        config = with_instances(config, args.instances)
    if args.tracking_uri:  # before an init URI is resolved in it
        check_tracking_uri(args.tracking_uri)
    if config is not None:  # a models:/ init resolves in the run's registry (or the project's)
        config = located_inits(config, args.tracking_uri)
    tracker: list[MLflowCallbacks] = []

    def mlflow_callbacks(run: ITSRun) -> MLflowCallbacks:
        cbs = MLflowCallbacks(
            args.tracking_uri,
            args.experiment,
            run_name=args.out.stem,
            run_id=run.tracking_run_id or None,
            params=flatten(run.config),
        )
        run.tracking_run_id = cbs.run_id
        tracker.append(cbs)
        return cbs

    result = run_its_local(
        config,
        args.out,
        args.resume,
        max_steps=args.max_steps,
        progress=not args.quiet,
        make_callbacks=mlflow_callbacks if args.tracking_uri else None,
    )
    total = sum(1 for _ in its_schedule(result.config.its))
    if tracker:
        # A run stopped early (--max-steps) is KILLED until a resume finishes it.
        tracker[0].finish("FINISHED" if result.cursor == total else "KILLED")
        print(f"MLflow run {tracker[0].run_id} in {args.tracking_uri}")
    print(f"checkpoint {args.out}: step {result.cursor}/{total}, {result.wall_s:.0f} s")
    return 0
