"""Pretrain the lower attention model on uniform OP-n (ITS pre-training).

Every epoch draws fresh instances from ``derive_seed(train.seed, epoch)``, trains,
evaluates the greedy objective on a fixed validation set, appends a line to the
learning curve and writes a checkpoint atomically. A run stopped at any point resumes
from its last checkpoint and continues exactly as if it had never stopped.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from tqdm import tqdm

from models.configs import ConfigError, flatten
from models.training.config import PretrainConfig
from models.training.pretrain import LowerPretrainer
from storage.checkpoints import CheckpointError, load_checkpoint, save_checkpoint

log = logging.getLogger(__name__)


def resume_pretraining(path: str | Path) -> LowerPretrainer:
    """The pretraining run whose checkpoint ``path`` is."""
    try:
        return LowerPretrainer.restore(load_checkpoint(path), str(path))
    except ValueError as exc:
        raise CheckpointError(str(exc)) from None


def _train_epoch(run: LowerPretrainer, progress: bool) -> dict[str, Any]:
    bar = tqdm(
        total=run.steps_per_epoch(),
        desc=f"lower epoch {run.trainer.epoch}",
        disable=not progress,
        leave=False,
    )

    def on_batch(done: int, total: int, cost: float) -> None:
        bar.update(1)
        bar.set_postfix(cost=f"{cost:.3f}")

    try:
        return run.train_epoch(on_batch)
    finally:
        bar.close()


def run_pretraining(
    config: PretrainConfig | None,
    out: str | Path,
    resume: bool = False,
    max_minutes: float | None = None,
    progress: bool = True,
    on_epoch: Callable[[dict[str, Any]], None] | None = None,
) -> LowerPretrainer:
    """Train until ``train.epochs`` or ``max_minutes``; checkpoint after each epoch.

    With ``resume`` and an existing ``out``, training continues from it. A config
    given on resume must equal the stored one except for ``train.epochs``, which may
    be raised to train further; any other difference is an error, since it would
    silently change the run. A JSON Lines learning curve is kept beside ``out`` and
    rewritten from the checkpoint's history on resume (the checkpoint is written
    first, so a crash between the two cannot lose a line for good).
    """
    out = Path(out)
    curve = out.with_suffix(".curve.jsonl")
    if resume and out.exists():
        run = resume_pretraining(out)
        if config is not None and config != run.config:
            stored = dataclasses.replace(
                run.config, train=dataclasses.replace(run.config.train, epochs=config.train.epochs)
            )
            if stored != config:
                given, kept = flatten(config), flatten(run.config)
                diff = sorted(k for k in given if given[k] != kept.get(k) and k != "train.epochs")
                raise ConfigError(
                    f"{out}: the config differs from the checkpoint's in {diff}; only "
                    "train.epochs may change on resume"
                )
            run.config = config
        with curve.open("w", encoding="utf-8") as f:
            f.writelines(json.dumps(row) + "\n" for row in run.history)
        log.info("resumed %s at epoch %d", out, run.trainer.epoch)
    else:
        if config is None:
            raise ValueError("a config is needed to start a new pretraining run")
        run = LowerPretrainer.create(config)
    start = time.perf_counter()
    while run.trainer.epoch < run.config.train.epochs:
        row = _train_epoch(run, progress)
        save_checkpoint(out, run.checkpoint_payload())
        with curve.open("a" if row["epoch"] > 0 else "w", encoding="utf-8") as f:
            f.write(json.dumps(row) + "\n")
        log.info(
            "epoch %d: seen %d, train objective %.3f, val greedy %.3f, p=%s, %.0fs",
            row["epoch"],
            row["instances_seen"],
            row["lower/objective"],
            row["lower/val_greedy_objective"],
            row.get("lower/baseline_p_value"),
            row["wall_s"],
        )
        if on_epoch is not None:
            on_epoch(row)
        if max_minutes is not None and time.perf_counter() - start > 60 * max_minutes:
            break
    return run
