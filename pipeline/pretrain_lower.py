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
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from tqdm import tqdm

from models.lower.attention_model import AttentionModel, LowerModelConfig
from models.lower.dataset import UniformOPDataset
from models.seeding import derive_seed
from models.training.baselines import (
    Baseline,
    greedy_costs,
)
from models.training.reinforce import EpochStats, ReinforceTrainer
from pipeline.baseline_factory import build_baseline
from pipeline.config import (
    BaselineConfig,
    ConfigError,
    PretrainConfig,
    ProblemConfig,
    flatten,
    from_dict,
    require_device,
    to_dict,
)
from storage.checkpoints import CheckpointError, load_checkpoint, save_checkpoint

log = logging.getLogger(__name__)

EVAL_SET_KEY = 1_000_003  # keeps baseline evaluation sets apart from training epochs


def make_baseline(
    cfg: BaselineConfig,
    problem: ProblemConfig,
    model: AttentionModel,
    seed: int,
    device: str = "cpu",
) -> Baseline[Any]:
    def eval_set(k: int) -> UniformOPDataset:
        return UniformOPDataset.generate(
            problem.n_tasks,
            cfg.eval_size,
            derive_seed(seed, EVAL_SET_KEY, k),
            problem.max_distance,
            device,
        )

    return build_baseline(cfg, model, eval_set)


@dataclass
class LowerPretrainer:
    """Holds the model, trainer and learning curve of one pretraining run."""

    config: PretrainConfig
    model: AttentionModel
    trainer: ReinforceTrainer[Any]
    history: list[dict[str, Any]]
    wall_s: float = 0.0

    @classmethod
    def create(cls, config: PretrainConfig) -> LowerPretrainer:
        require_device(config.train.device, "train.device")
        if config.train.threads:
            torch.set_num_threads(config.train.threads)
        torch.manual_seed(config.train.seed)  # initial weights only
        model = AttentionModel(config.lower_model).to(config.train.device)
        baseline = make_baseline(
            config.baseline, config.problem, model, config.train.seed, config.train.device
        )
        trainer: ReinforceTrainer[Any] = ReinforceTrainer(
            model, baseline, config.optim, config.train.seed, precision=config.train.precision
        )
        return cls(config, model, trainer, [])

    @classmethod
    def resume(cls, path: str | Path) -> LowerPretrainer:
        ckpt = load_checkpoint(path)
        if ckpt.get("layer") != "lower" or "trainer" not in ckpt:
            raise CheckpointError(f"{path}: not a lower-layer training checkpoint")
        config = from_dict(PretrainConfig, ckpt["train_config"], "checkpoint.train_config")
        run = cls.create(config)
        run.trainer.load_state_dict(ckpt["trainer"])
        run.history = list(ckpt["history"])
        run.wall_s = float(ckpt["wall_s"])
        return run

    @property
    def instances_seen(self) -> int:
        return self.trainer.epoch * self.config.train.epoch_size

    def validation_set(self) -> UniformOPDataset:
        p, t = self.config.problem, self.config.train
        return UniformOPDataset.generate(
            p.n_tasks, t.val_size, t.val_seed, p.max_distance, t.device
        )

    def epoch_data(self, epoch: int) -> UniformOPDataset:
        p, t = self.config.problem, self.config.train
        return UniformOPDataset.generate(
            p.n_tasks, t.epoch_size, derive_seed(t.seed, epoch), p.max_distance, t.device
        )

    def train_epoch(self, progress: bool = True) -> dict[str, Any]:
        t0 = time.perf_counter()
        epoch = self.trainer.epoch
        data = self.epoch_data(epoch)
        per_step = max(1, self.config.train.batch_size // self.trainer.baseline.samples)
        bar = tqdm(
            total=-(-len(data) // per_step),
            desc=f"lower epoch {epoch}",
            disable=not progress,
            leave=False,
        )

        def on_batch(done: int, total: int, cost: float) -> None:
            bar.update(1)
            bar.set_postfix(cost=f"{cost:.3f}")

        stats: EpochStats = self.trainer.train_epoch(data, per_step, on_batch)
        bar.close()
        greedy = 0.0 - float(greedy_costs(self.model, self.validation_set(), 1024).mean())
        self.wall_s += time.perf_counter() - t0
        row = {
            **stats.metrics("lower"),
            "epoch": epoch,
            "instances_seen": self.instances_seen,
            "wall_s": self.wall_s,
            "lower/val_greedy_objective": greedy,
        }
        self.history.append(row)
        return row

    def checkpoint_payload(self) -> dict[str, Any]:
        return {
            "layer": "lower",
            "model_config": to_dict(self.config.lower_model),
            "model": self.model.state_dict(),
            "train_config": to_dict(self.config),
            "trainer": self.trainer.state_dict(),
            "history": self.history,
            "wall_s": self.wall_s,
            "instances_seen": self.instances_seen,
        }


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
        run = LowerPretrainer.resume(out)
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
        row = run.train_epoch(progress)
        save_checkpoint(out, run.checkpoint_payload())
        with curve.open("a" if row["epoch"] > 0 else "w", encoding="utf-8") as f:
            f.write(json.dumps(row) + "\n")
        log.info(
            "epoch %d: seen %d, train cost %.3f, val greedy %.3f, p=%s, %.0fs",
            row["epoch"],
            row["instances_seen"],
            row["lower/cost"],
            row["lower/val_greedy_objective"],
            row.get("lower/baseline_p_value"),
            row["wall_s"],
        )
        if on_epoch is not None:
            on_epoch(row)
        if max_minutes is not None and time.perf_counter() - start > 60 * max_minutes:
            break
    return run


def load_lower_model(path: str | Path, device: str = "cpu") -> AttentionModel:
    """The lower model of a (training or exported) checkpoint, in eval mode.

    A DL-DRL solver checkpoint (layer "dldrl") gives its lower layer: a lower model
    trained inside ITS routes the subsets an upper policy makes, which is a better
    start for another fleet size than one pretrained on uniform OP20.
    """
    ckpt = load_checkpoint(path, device)
    if ckpt.get("layer") == "dldrl" and "lower_config" in ckpt and "lower" in ckpt:
        ckpt = {"layer": "lower", "model_config": ckpt["lower_config"], "model": ckpt["lower"]}
    if ckpt.get("layer") != "lower":
        raise CheckpointError(
            f"{path}: not a lower-layer or DL-DRL checkpoint (layer={ckpt.get('layer')!r})"
        )
    if "model_config" not in ckpt or "model" not in ckpt:
        raise CheckpointError(f"{path}: lower-layer checkpoint without 'model_config' or 'model'")
    cfg = from_dict(LowerModelConfig, ckpt["model_config"], "checkpoint.model_config")
    model = AttentionModel(cfg).to(device)
    try:
        model.load_state_dict(ckpt["model"])
    except RuntimeError as exc:  # missing, unexpected or mis-shaped weights
        # torch lists every key on its own line; the command line reports one line.
        detail = " ".join(str(exc).split())
        if len(detail) > 300:
            detail = detail[:300] + " ..."
        raise CheckpointError(f"{path}: weights do not fit its model_config: {detail}") from None
    return model.eval()
