"""REINFORCE training: exact resume, and learning on a tiny CPU budget."""

from __future__ import annotations

import dataclasses
import math

import pytest
import torch

from models.dldrl import DLDRLPolicy
from models.lower.attention_model import AttentionModel, LowerModelConfig
from models.training.baselines import ExponentialBaseline, greedy_costs
from models.training.config import BaselineConfig, PretrainConfig, ProblemConfig, TrainConfig
from models.training.pretrain import LowerPretrainer
from models.training.reinforce import OptimConfig, ReinforceTrainer
from models.upper.allocation_model import AllocationPolicy, UpperModelConfig
from models.upper.dataset import UniformInstanceDataset
from pipeline.its.pretrain import resume_pretraining, run_pretraining
from storage.checkpoints import load_checkpoint

SMALL = LowerModelConfig(embed_dim=32, n_heads=4, n_layers=2, ff_hidden=64)


def _config(kind: str = "rollout", epochs: int = 3) -> PretrainConfig:
    return PretrainConfig(
        problem=ProblemConfig(n_tasks=8),
        lower_model=SMALL,
        optim=OptimConfig(lr=1e-3),
        baseline=BaselineConfig(kind=kind, eval_size=64, samples=4),  # type: ignore[arg-type]
        train=TrainConfig(epochs=epochs, epoch_size=128, batch_size=32, val_size=64, seed=3),
    )


@pytest.mark.parametrize("kind", ["rollout", "shared", "exponential"])
def test_stopped_and_resumed_run_equals_uninterrupted(tmp_path, kind):
    cfg = _config(kind)
    full = run_pretraining(cfg, tmp_path / "full.pt", progress=False)
    first = tmp_path / "part.pt"
    run_pretraining(
        dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, epochs=1)),
        first,
        progress=False,
    )
    # Resume with the original epoch count: the checkpoint's config says epochs=1,
    # so continue the stored run by hand as a restarted process would.
    resumed = resume_pretraining(first)
    resumed.config = cfg
    while resumed.trainer.epoch < cfg.train.epochs:
        resumed.train_epoch()
    keys = ("lower/loss", "lower/objective", "lower/val_greedy_objective", "lower/grad_norm")
    assert [[r[k] for k in keys] for r in full.history] == [
        [r[k] for k in keys] for r in resumed.history
    ]
    for a, b in zip(
        full.model.state_dict().values(), resumed.model.state_dict().values(), strict=True
    ):
        torch.testing.assert_close(a, b, rtol=0, atol=0)


def test_checkpoint_holds_everything_needed_to_resume(tmp_path):
    run_pretraining(_config(epochs=1), tmp_path / "c.pt", progress=False)
    ckpt = load_checkpoint(tmp_path / "c.pt")
    assert ckpt["layer"] == "lower"
    assert set(ckpt["trainer"]) >= {
        "policy",
        "optimizer",
        "scheduler",
        "baseline",
        "generator",
        "shuffle_rng",
        "torch_rng",
        "epoch",
    }
    assert ckpt["trainer"]["epoch"] == 1
    assert len(ckpt["history"]) == 1
    assert (tmp_path / "c.curve.jsonl").read_text().count("\n") == 1


def test_tiny_training_improves_greedy_objective():
    """Under a minute on 2 CPU cores: training must beat the untrained model clearly."""
    torch.set_num_threads(2)
    cfg = PretrainConfig(
        problem=ProblemConfig(n_tasks=20),
        lower_model=SMALL,
        optim=OptimConfig(lr=1e-3),
        baseline=BaselineConfig(kind="rollout", eval_size=256),
        train=TrainConfig(epochs=10, epoch_size=1024, batch_size=64, val_size=256, seed=0),
    )
    run = LowerPretrainer.create(cfg)
    test_set = run.validation_set()
    before = -float(greedy_costs(run.model, test_set, 256).mean())
    while run.trainer.epoch < cfg.train.epochs:
        run.train_epoch()
    after = -float(greedy_costs(run.model, test_set, 256).mean())
    # Measured with these seeds (8 epochs): 5.13 before, 7.11 after, in 5-15 s.
    # Kool's AM reaches 10.27 on OP20; a random feasible route gets far less.
    assert after >= before + 1.0, (before, after)
    assert after >= 6.5, (before, after)


def test_bf16_trainer_keeps_fp32_weights_and_learns_finite_steps() -> None:
    torch.manual_seed(0)
    policy = DLDRLPolicy(AllocationPolicy(UpperModelConfig(2)), AttentionModel())
    before = [p.detach().clone() for p in policy.trainable_parameters()]
    trainer: ReinforceTrainer[object] = ReinforceTrainer(
        policy,
        ExponentialBaseline(),
        OptimConfig(1e-3),
        seed=0,
        parameters=policy.trainable_parameters(),
        precision="bf16",
    )
    assert trainer.precision == "bf16"
    stats = trainer.train_epoch(UniformInstanceDataset.generate(10, 8, 0), 4)
    assert math.isfinite(stats.loss)
    assert math.isfinite(stats.grad_norm)
    after = list(policy.trainable_parameters())
    assert all(p.dtype == torch.float32 for p in after)
    assert any(not torch.equal(a, b) for a, b in zip(after, before, strict=True))


def test_trainer_rejects_an_unknown_precision() -> None:
    with pytest.raises(ValueError, match="precision"):
        ReinforceTrainer(AttentionModel(), ExponentialBaseline(), OptimConfig(), 0, precision="fp8")
