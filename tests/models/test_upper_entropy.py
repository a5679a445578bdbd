"""An entropy bonus for the upper layer's REINFORCE loss (issue 12 §0).

The re-scoring pass reports, for every sampled allocation, the sum over its N steps
of the entropy of the step's distribution over UAVs; the trainer subtracts
``entropy_bonus`` times its mean from the loss. Off (0) by default, as in the paper."""

from __future__ import annotations

import math
from collections.abc import Callable

import pytest
import torch

from models.configs import ConfigError
from models.dldrl import DLDRLPolicy
from models.lower.attention_model import AttentionModel, LowerModelConfig
from models.lower.dataset import UniformOPDataset
from models.training.baselines import ExponentialBaseline, SharedSampleBaseline
from models.training.layers import UpperLayer, build_models
from models.training.reinforce import EpochStats, OptimConfig, ReinforceTrainer
from models.upper.allocation_model import AllocationPolicy, UpperModelConfig, step_entropy
from models.upper.dataset import UniformInstanceDataset
from models.upper.fleet_model import FleetAllocationPolicy
from pipeline.config import ITSRunConfig

PAPER = UpperModelConfig(n_uavs=3, embed_dim=16, n_heads=2, n_layers=1, ff_hidden=32)
FLEET = UpperModelConfig(embed_dim=16, n_heads=2, n_layers=1, ff_hidden=32, kind="fleet")
LOWER = LowerModelConfig(embed_dim=16, n_heads=2, n_layers=1, ff_hidden=32)


def test_step_entropy_by_hand() -> None:
    uniform = torch.log(torch.full((4,), 0.25))
    assert step_entropy(uniform).item() == pytest.approx(math.log(4))
    half = torch.log(torch.tensor([0.5, 0.5, 0.0]))  # an absent UAV: log p = -inf
    assert step_entropy(half).item() == pytest.approx(math.log(2))
    certain = torch.tensor([0.0, float("-inf")])
    assert step_entropy(certain).item() == 0.0
    p = torch.tensor([0.7, 0.2, 0.1])
    expected = -(0.7 * math.log(0.7) + 0.2 * math.log(0.2) + 0.1 * math.log(0.1))
    assert step_entropy(p.log()).item() == pytest.approx(expected, rel=1e-6)


def test_an_absent_uav_gives_no_nan_gradient() -> None:
    logits = torch.tensor([0.3, -0.2, 0.0], requires_grad=True)
    alive = torch.tensor([True, True, False])
    logp = torch.log_softmax(logits.masked_fill(~alive, float("-inf")), -1)
    step_entropy(logp).backward()
    assert logits.grad is not None
    assert torch.isfinite(logits.grad).all()
    assert logits.grad[2] == 0.0


def _paper(seed: int) -> tuple[AllocationPolicy, torch.Tensor]:
    torch.manual_seed(seed)
    model = AllocationPolicy(PAPER)
    return model, model.encode(torch.rand(4, 13, 2))[:, 1:]


@pytest.mark.parametrize("seed", range(3))
def test_the_rescoring_reports_the_sum_of_the_step_entropies(seed: int) -> None:
    model, tasks = _paper(seed)
    alloc = model.allocate(tasks.detach(), "sample", 2, torch.Generator().manual_seed(seed))
    assert alloc.entropy is not None
    assert alloc.entropy.shape == (4, 2)
    uav = alloc.uav.view(8, 12)
    steps = model.step_log_probs(tasks.detach().repeat_interleave(2, 0), uav)
    # The chosen entries are the log-likelihood; every row a distribution over V.
    torch.testing.assert_close(steps.exp().sum(-1), torch.ones(8, 12))
    torch.testing.assert_close(
        steps.gather(2, uav[..., None]).squeeze(2).sum(1).view(4, 2), alloc.log_likelihood
    )
    per_step = -(steps.exp() * steps).sum(-1)
    torch.testing.assert_close(per_step.sum(1).view(4, 2), alloc.entropy)
    # Between 0 (deterministic) and N log V (uniform) for every allocation.
    assert bool((alloc.entropy > 0).all())
    assert bool((alloc.entropy < 12 * math.log(3)).all())


def test_the_entropy_follows_the_temperature() -> None:
    model, tasks = _paper(4)
    hot = model.allocate(tasks, "sample", 1, torch.Generator(), temperature=1e4).entropy
    cold = model.allocate(tasks, "sample", 1, torch.Generator(), temperature=1e-4).entropy
    assert hot is not None
    assert cold is not None
    torch.testing.assert_close(hot, torch.full_like(hot, 12 * math.log(3)), atol=1e-3, rtol=0)
    assert float(cold.detach().max()) < 1e-3


def test_no_entropy_without_autograd() -> None:
    model, tasks = _paper(5)
    with torch.no_grad():
        assert model.allocate(tasks, "sample", 2, torch.Generator()).entropy is None


def test_the_fleet_model_reports_entropy_over_its_present_uavs_only() -> None:
    torch.manual_seed(6)
    fleet = FleetAllocationPolicy(FLEET)
    tasks = fleet.encode(torch.rand(3, 10, 2), torch.rand(3, 9), None)[:, 1:]
    ranges = torch.tensor([[1.0, 2.0, 0.0, 0.0], [1.0, 1.0, 1.0, 1.0], [3.0, 0.0, 0.0, 0.0]])
    alloc = fleet.allocate(tasks, ranges, "sample", 1, torch.Generator().manual_seed(0), 1e4)
    assert alloc.entropy is not None
    # Uniform over the present UAVs at a high temperature: 9 steps of log(present).
    expected = 9 * torch.log(torch.tensor([2.0, 4.0, 1.0]))
    torch.testing.assert_close(alloc.entropy[:, 0], expected, atol=1e-3, rtol=0)
    alloc.entropy.sum().backward()
    grads = [p.grad for p in fleet.parameters() if p.grad is not None]
    assert grads
    assert all(torch.isfinite(g).all() for g in grads)


def _trainer(bonus: float, seed: int = 0) -> tuple[ReinforceTrainer[object], DLDRLPolicy]:
    torch.manual_seed(seed)
    policy = DLDRLPolicy(AllocationPolicy(PAPER), AttentionModel(LOWER))
    trainer: ReinforceTrainer[object] = ReinforceTrainer(
        policy,
        SharedSampleBaseline(4),
        OptimConfig(lr=3e-3),
        seed,
        parameters=policy.trainable_parameters(),
        entropy_bonus=bonus,
    )
    return trainer, policy


def _mean_entropy(policy: DLDRLPolicy, data: UniformInstanceDataset) -> float:
    batch = data.batch(torch.arange(len(data)).numpy())
    rollout = policy(batch, "sample", 4, torch.Generator().manual_seed(0))
    assert rollout.entropy is not None
    return float(rollout.entropy.detach().mean())


def test_a_large_bonus_raises_the_entropy_and_the_epoch_reports_it() -> None:
    data = UniformInstanceDataset.generate(12, 32, 7)
    runs = {}
    for bonus in (0.0, 5.0):
        trainer, policy = _trainer(bonus)
        before = _mean_entropy(policy, data)
        stats = [trainer.train_epoch(data, 8) for _ in range(3)]
        runs[bonus] = (before, _mean_entropy(policy, data))
        assert all(s.entropy is not None and s.entropy > 0 for s in stats)
        assert "upper/entropy" in stats[-1].metrics("upper")
    (b0, a0), (b5, a5) = runs[0.0], runs[5.0]
    assert b0 == pytest.approx(b5)  # the same start
    assert a5 > b5
    assert a5 > a0
    assert a5 <= 12 * math.log(3) + 1e-6


def test_the_bonus_enters_the_loss() -> None:
    """Same seeds and data, one step: the loss differs by bonus x the mean entropy."""
    data = UniformInstanceDataset.generate(12, 8, 8)
    losses = {}
    for bonus in (0.0, 0.5):
        trainer, _ = _trainer(bonus, seed=1)
        stats = trainer.train_epoch(data, 8)
        assert stats.entropy is not None
        losses[bonus] = (stats.loss, stats.entropy)
    (l0, e0), (l5, e5) = losses[0.0], losses[0.5]
    assert e0 == pytest.approx(e5)
    assert l5 == pytest.approx(l0 - 0.5 * e0, rel=1e-5, abs=1e-6)


def test_a_bonus_needs_rollouts_that_report_entropy() -> None:
    lower = AttentionModel(LOWER)
    with pytest.raises(ValueError, match="entropy_bonus"):
        ReinforceTrainer(lower, ExponentialBaseline(), OptimConfig(), 0, entropy_bonus=-0.1)
    trainer: ReinforceTrainer[object] = ReinforceTrainer(
        lower, ExponentialBaseline(), OptimConfig(), 0, entropy_bonus=0.1
    )
    with pytest.raises(ValueError, match="entropy_bonus needs rollouts"):
        trainer.train_epoch(UniformOPDataset.generate(6, 4, 0), 4)


def test_no_bonus_no_entropy_metric_for_the_lower_layer() -> None:
    stats = EpochStats(0, 1.0, 0.0, 0.0, 1e-4, 4, 1.0, False, None, None)
    assert "lower/entropy" not in stats.metrics("lower")


def test_the_config_sets_the_upper_layers_entropy_bonus(
    its_config: Callable[[str], ITSRunConfig],
) -> None:
    cfg = its_config("[upper]\nentropy_bonus = 0.05\n")
    assert cfg.upper.entropy_bonus == 0.05
    upper, lower = build_models(cfg)
    assert UpperLayer(cfg, upper, lower).trainer.entropy_bonus == 0.05
    assert its_config("").upper.entropy_bonus == 0.0  # the paper's


@pytest.mark.parametrize(
    ("text", "where"),
    [
        ("[upper]\nentropy_bonus = -0.1\n", "entropy_bonus"),
        ("[upper]\nentropy_bonus = inf\n", "entropy_bonus"),
        ("[lower]\nentropy_bonus = 0.1\n", "lower.entropy_bonus"),
    ],
)
def test_bad_entropy_bonuses_are_refused_by_name(
    its_config: Callable[[str], ITSRunConfig], text: str, where: str
) -> None:
    with pytest.raises(ConfigError, match=where):
        its_config(text)
