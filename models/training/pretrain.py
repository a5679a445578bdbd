"""Lower-layer pretraining on uniform OP-n (ITS pre-training, Algorithm 1 l.1-3).

Every epoch draws fresh instances from ``derive_seed(train.seed, epoch)``, trains,
evaluates the greedy objective on a fixed validation set and appends a row to the
learning curve. Pure: :mod:`pipeline.its.pretrain` writes the checkpoints and
the curve file, and resumes from them.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import torch

from models.configs import from_dict, to_dict
from models.lower.attention_model import AttentionModel
from models.lower.dataset import UniformOPDataset
from models.seeding import derive_seed
from models.training.baseline_factory import build_baseline
from models.training.baselines import Baseline, greedy_costs
from models.training.config import BaselineConfig, PretrainConfig, ProblemConfig, require_device
from models.training.metrics import migrate_row
from models.training.reinforce import EpochStats, ReinforceTrainer

EVAL_SET_KEY = 1_000_003  # keeps baseline evaluation sets apart from training epochs

#: ``(steps done, steps in the epoch, last step's cost)``
OnBatch = Callable[[int, int, float], None]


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
    def restore(cls, ckpt: dict[str, Any], where: str) -> LowerPretrainer:
        """The run a :meth:`checkpoint_payload` (read back from ``where``) describes."""
        if ckpt.get("layer") != "lower" or "trainer" not in ckpt:
            raise ValueError(f"{where}: not a lower-layer training checkpoint")
        config = from_dict(PretrainConfig, ckpt["train_config"], f"{where}: train_config")
        run = cls.create(config)
        run.trainer.load_state_dict(ckpt["trainer"])
        run.history = [migrate_row(r) for r in ckpt["history"]]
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

    def steps_per_epoch(self) -> int:
        return -(-self.config.train.epoch_size // self._per_step())

    def _per_step(self) -> int:
        return max(1, self.config.train.batch_size // self.trainer.baseline.samples)

    def train_epoch(self, on_batch: OnBatch | None = None) -> dict[str, Any]:
        """One epoch, then the greedy validation; ``on_batch(done, total, cost)``
        after every step (a progress bar)."""
        t0 = time.perf_counter()
        epoch = self.trainer.epoch
        data = self.epoch_data(epoch)
        stats: EpochStats = self.trainer.train_epoch(data, self._per_step(), on_batch)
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
