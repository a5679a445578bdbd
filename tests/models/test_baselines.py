"""REINFORCE baselines on hand-worked values."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch import nn

from models.training.baselines import (
    ExponentialBaseline,
    RolloutBaseline,
    SharedSampleBaseline,
    WarmupBaseline,
)


class _Rollout:
    def __init__(self, cost):
        self.cost = cost
        self.log_likelihood = torch.zeros_like(cost)


class ConstantPolicy(nn.Module):
    """Greedy cost of instance i is offset + values[i]; 'training' moves the offset."""

    def __init__(self, offset: float) -> None:
        super().__init__()
        self.offset = nn.Parameter(torch.tensor(offset))

    def forward(self, batch, decode="greedy", samples=1, generator=None):
        return _Rollout((batch + self.offset.detach())[:, None].expand(-1, samples))


class ArrayDataset:
    def __init__(self, values):
        self.values = torch.as_tensor(values, dtype=torch.float32)

    def __len__(self):
        return len(self.values)

    def batch(self, idx):
        return self.values[torch.from_numpy(idx)]


def _eval_sets(k: int) -> ArrayDataset:
    rng = np.random.default_rng(k)
    return ArrayDataset(rng.normal(size=200))


def test_exponential_baseline_hand_values():
    bl = ExponentialBaseline(beta=0.8)
    assert bl.eval(torch.tensor([[1.0], [3.0]]), None).tolist() == [[2.0], [2.0]]
    # 0.8 * 2 + 0.2 * 7
    assert bl.eval(torch.tensor([[7.0]]), None).item() == pytest.approx(3.0)


def test_shared_sample_baseline_is_the_per_instance_mean():
    bl = SharedSampleBaseline(samples=3)
    cost = torch.tensor([[1.0, 2.0, 6.0], [0.0, 0.0, 3.0]])
    assert bl.eval(cost, None).tolist() == [[3.0] * 3, [1.0] * 3]
    with pytest.raises(ValueError, match="2 samples"):
        SharedSampleBaseline(samples=1)


def test_rollout_baseline_replaces_only_on_significant_improvement():
    policy = ConstantPolicy(0.0)
    bl = RolloutBaseline(policy, _eval_sets, alpha=0.05)
    assert bl.eval_index == 0
    # A worse candidate: no test, no update.
    policy.offset.data.fill_(0.5)
    report = bl.epoch_end(policy, epoch=0)
    assert not report.updated
    assert report.p_value is None
    # A uniformly better candidate (cost lower by 1 everywhere): replaced.
    policy.offset.data.fill_(-1.0)
    report = bl.epoch_end(policy, epoch=1)
    assert report.updated
    assert report.p_value == 0.0
    assert bl.policy.offset.item() == -1.0
    assert bl.eval_index == 1  # a fresh evaluation set after the replacement
    assert bl.replaced_at_epoch == 1


def test_rollout_baseline_t_test_p_value_matches_scipy():
    from scipy.stats import ttest_rel

    class NoisyPolicy(ConstantPolicy):
        def forward(self, batch, decode="greedy", samples=1, generator=None):
            # per-instance noise that changes with the weights, so the paired
            # differences are not constant
            noise = torch.sin(batch * 37.0 + self.offset.detach() * 101.0) * 0.5
            return _Rollout((batch + self.offset.detach() + noise)[:, None])

    policy = NoisyPolicy(0.0)
    bl = RolloutBaseline(policy, _eval_sets, alpha=1e-12)
    base = bl.values.copy()
    policy.offset.data.fill_(-0.03)
    cand = policy(bl.dataset.values).cost[:, 0].double().numpy()
    assert cand.mean() < base.mean()
    report = bl.epoch_end(policy, epoch=0)
    t, p = ttest_rel(cand, base)
    assert t < 0
    assert 0 < p / 2 < 0.5
    assert report.p_value == pytest.approx(p / 2, rel=1e-6)
    assert report.updated == (p / 2 < 1e-12)


def test_rollout_precomputes_epoch_values_and_requires_them():
    policy = ConstantPolicy(2.0)
    bl = RolloutBaseline(policy, _eval_sets)
    ds = ArrayDataset([1.0, 2.0, 3.0])
    values = bl.prepare_epoch(ds, batch_size=2)
    assert values.tolist() == [3.0, 4.0, 5.0]
    cost = torch.zeros(2, 1)
    assert bl.eval(cost, values[:2]).tolist() == [[3.0], [4.0]]
    with pytest.raises(ValueError, match="precomputed"):
        bl.eval(cost, None)


def test_warmup_alpha_saturates_at_one_and_mixes_correctly():
    # Kool #51: alpha used to keep growing past 1 after the warm-up epochs.
    policy = ConstantPolicy(0.0)
    bl = WarmupBaseline(RolloutBaseline(policy, _eval_sets), warmup_epochs=2, beta=0.8)
    ds = ArrayDataset([1.0, 1.0])
    assert bl.prepare_epoch(ds, 2) is None  # epoch 0: exponential only
    assert bl.eval(torch.tensor([[4.0], [2.0]]), None).tolist() == [[3.0], [3.0]]
    bl.epoch_end(policy, 0)
    assert bl.alpha == 0.5
    pre = bl.prepare_epoch(ds, 2)  # rollout values are 1.0
    mixed = bl.eval(torch.tensor([[3.0], [3.0]]), pre)
    # 0.5 * rollout(1.0) + 0.5 * exp(0.8*3 + 0.2*3 = 3.0) = 2.0 (PR #56 parentheses)
    assert mixed.tolist() == [[2.0], [2.0]]
    for epoch in range(1, 6):
        bl.epoch_end(policy, epoch)
        assert bl.alpha == 1.0
    assert bl.eval(torch.tensor([[9.0], [9.0]]), pre).tolist() == [[1.0], [1.0]]


def test_baseline_state_round_trip():
    policy = ConstantPolicy(0.0)
    bl = WarmupBaseline(RolloutBaseline(policy, _eval_sets), 1)
    bl.eval(torch.tensor([[1.0]]), None)
    policy.offset.data.fill_(-1.0)
    bl.epoch_end(policy, 0)
    state = bl.state_dict()
    fresh = WarmupBaseline(RolloutBaseline(ConstantPolicy(5.0), _eval_sets), 1)
    fresh.load_state_dict(state)
    assert fresh.alpha == 1.0
    assert fresh.rollout.policy.offset.item() == -1.0
    assert fresh.rollout.eval_index == bl.rollout.eval_index
    np.testing.assert_array_equal(fresh.rollout.values, bl.rollout.values)
    assert fresh.exponential.value == bl.exponential.value


class StoredArrayDataset(ArrayDataset):
    """An evaluation set that cannot be redrawn from its index, so it is stored."""

    def state_dict(self):
        return {"values": self.values.clone()}


def test_rollout_baseline_stores_an_eval_set_that_cannot_be_redrawn():
    drawn = []

    def make(k):
        drawn.append(k)
        return StoredArrayDataset(np.random.default_rng(len(drawn) * 100 + k).normal(size=50))

    policy = ConstantPolicy(0.0)
    bl = RolloutBaseline(policy, make, restore_dataset=lambda st: StoredArrayDataset(st["values"]))
    state = bl.state_dict()
    assert state["dataset"] is not None
    # A fresh baseline whose factory would now draw a *different* set for the same k.
    fresh = RolloutBaseline(
        ConstantPolicy(0.0), make, restore_dataset=lambda st: StoredArrayDataset(st["values"])
    )
    assert not torch.equal(fresh.dataset.values, bl.dataset.values)
    fresh.load_state_dict(state)
    assert torch.equal(fresh.dataset.values, bl.dataset.values)
    no_restore = RolloutBaseline(ConstantPolicy(0.0), make)
    with pytest.raises(ValueError, match="restore_dataset"):
        no_restore.load_state_dict(state)
