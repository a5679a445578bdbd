"""``dldrl its``: run the whole ITS schedule locally in one process, resumably."""

from __future__ import annotations

import argparse
from pathlib import Path

from models.problem.instance import InputError
from pipeline.commands.argtypes import int_at_least
from pipeline.config import ITSRunConfig, load_config
from pipeline.its_schedule import its_schedule


def add_parser(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = subparsers.add_parser(
        "its",
        help="train both layers under the ITS schedule in one process (no cluster)",
        description="Pre-train the lower layer, then train the upper and lower layers "
        "interactively (Algorithm 1). A checkpoint is written after every step; "
        "--resume continues from it. For a cluster use pipeline/run_its.py.",
    )
    p.add_argument("--config", type=Path, help="TOML config (see configs/its_*.toml)")
    p.add_argument("--out", type=Path, required=True, help="checkpoint path to write")
    p.add_argument("--resume", action="store_true", help="continue from --out if it exists")
    p.add_argument("--max-steps", type=int_at_least(1), help="stop after this many steps")
    p.add_argument("--quiet", action="store_true", help="no per-step progress lines")


def run(args: argparse.Namespace) -> int:
    from pipeline.local_its import run_its_local

    if args.config is None and not (args.resume and args.out.exists()):
        raise InputError("--config is needed unless --resume finds the checkpoint --out")
    config = load_config(args.config, ITSRunConfig) if args.config else None
    result = run_its_local(
        config, args.out, args.resume, max_steps=args.max_steps, progress=not args.quiet
    )
    total = sum(1 for _ in its_schedule(result.config.its))
    print(f"checkpoint {args.out}: step {result.cursor}/{total}, {result.wall_s:.0f} s")
    return 0
