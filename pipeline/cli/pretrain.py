"""``dldrl pretrain``: pretrain the lower attention model on uniform OP-n, resumably."""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

from models.configs import load_config
from models.errors import InputError
from models.training.config import PretrainConfig
from pipeline.cli.argtypes import positive_float

log = logging.getLogger(__name__)


def add_parser(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = subparsers.add_parser(
        "pretrain",
        help="pretrain the lower-layer attention model (resumable)",
        description="Train the lower attention model on uniform orienteering instances. "
        "A checkpoint is written after every epoch; --resume continues from it.",
    )
    p.add_argument("--config", type=Path, help="TOML config (see configs/pretrain_*.toml)")
    p.add_argument("--out", type=Path, required=True, help="checkpoint path to write")
    p.add_argument("--resume", action="store_true", help="continue from --out if it exists")
    p.add_argument("--max-minutes", type=positive_float, help="stop after this many minutes")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    from pipeline.its.pretrain import run_pretraining

    if args.config is None and not (args.resume and args.out.exists()):
        raise InputError("--config is needed unless --resume finds the checkpoint --out")
    config = load_config(args.config, PretrainConfig) if args.config else None
    logging.getLogger("pipeline.its.pretrain").setLevel(logging.INFO)
    run_ = run_pretraining(
        config,
        args.out,
        args.resume,
        args.max_minutes,
        not args.no_progress,
        on_epoch=lambda row: print(
            f"epoch {row['epoch']}: seen {row['instances_seen']}, "
            f"val greedy {row['lower/val_greedy_objective']:.3f}, "
            f"{row['wall_s']:.0f} s",
            flush=True,
        ),
    )
    print(f"checkpoint {args.out}: epoch {run_.trainer.epoch}, {run_.instances_seen} instances")
    return 0
