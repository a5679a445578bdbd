"""Savings in routing: finished routes leave the decoder's batch (with or without
gradients), and UAVs with no task are not routed. Both must give what the full batch
gives."""

from __future__ import annotations

import pytest
import torch

import models.lower.attention_model as am
from models.adapter import route_allocation
from models.lower.attention_model import AttentionModel, LowerModelConfig
from models.lower.subproblems import SubproblemBatch

SMALL = LowerModelConfig(embed_dim=32, n_heads=4, n_layers=2, ff_hidden=64)


def _model(seed: int, mission: bool = False) -> AttentionModel:
    torch.manual_seed(seed)
    model = AttentionModel(LowerModelConfig(**{**SMALL.__dict__, "mission": mission}))
    for m in model.modules():  # running statistics that are not the identity
        if isinstance(m, torch.nn.BatchNorm1d):
            m.running_mean.uniform_(-0.5, 0.5)
            m.running_var.uniform_(0.5, 2.0)
    return model.eval()


def _subsets(seed: int, rows: int = 40, width: int = 12, end: bool = False) -> SubproblemBatch:
    """Subsets of 0..width-1 tasks and ranges from tiny to generous, so that routes
    finish at very different steps."""
    g = torch.Generator().manual_seed(seed)
    sizes = torch.randint(0, width, (rows,), generator=g)
    slot = torch.arange(width)[None, :]
    choosable = (slot >= 1) & (slot <= sizes[:, None])
    return SubproblemBatch(
        coords=torch.rand(rows, width, 2, dtype=torch.float64, generator=g),
        prizes=torch.rand(rows, width, generator=g) * choosable,
        node_valid=choosable | (slot == 0),
        choosable=choosable,
        max_length=torch.rand(rows, dtype=torch.float64, generator=g) * 3.0,
        task_ids=torch.where(choosable[:, 1:], slot[:, 1:] - 1, -1),
        end=torch.rand(rows, 2, dtype=torch.float64, generator=g) if end else None,
    )


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("end", [False, True])
def test_greedy_decode_equals_the_full_batch(seed, end):
    model = _model(seed, mission=end)
    batch = _subsets(seed, end=end)
    with torch.no_grad():
        full = model(batch, "greedy", shrink=False)
        shrunk = model(batch, "greedy")
    assert torch.equal(shrunk.actions, full.actions)
    assert torch.equal(shrunk.cost, full.cost)
    assert torch.equal(shrunk.length, full.length)
    torch.testing.assert_close(shrunk.log_likelihood, full.log_likelihood)


@pytest.mark.parametrize("seed", range(3))
def test_gradients_through_the_shrinking_batch_equal_the_full_batch(seed):
    """REINFORCE's gradient of a greedy decode's log-likelihood, weighted per route."""
    batch = _subsets(seed)
    weight = torch.randn(batch.size, generator=torch.Generator().manual_seed(seed))
    grads = []
    for shrink in (False, True):
        model = _model(seed).train()
        roll = model(batch, "greedy", shrink=shrink)
        (weight * roll.log_likelihood[:, 0]).sum().backward()
        grads.append({k: p.grad for k, p in model.named_parameters() if p.grad is not None})
    assert grads[0].keys() == grads[1].keys()
    assert grads[0]
    # atol 1e-5: a bias just before a batch norm (each encoder layer's ff.2) has a
    # true gradient of zero, which the norm's mean subtraction cancels; what is left
    # is fp32 rounding of the order of 1e-6, and it depends on the CPU's vector width
    # and the thread count (1.2e-6 on an AVX2-only CPU at one thread). Every other
    # gradient here is of order 1, where rtol 1e-4 is what binds.
    for name, g in grads[0].items():
        torch.testing.assert_close(grads[1][name], g, rtol=1e-4, atol=1e-5, msg=name)


def test_the_batch_really_shrinks(monkeypatch):
    """Rows decoded per step fall as routes finish (the saving is real, not a no-op)."""
    model = _model(0)
    batch = _subsets(0, rows=64)
    seen: list[int] = []
    real = am.OPState.mask

    def counting(self):
        seen.append(int(self.prev.shape[0]))
        return real(self)

    monkeypatch.setattr(am.OPState, "mask", counting)
    with torch.no_grad():
        model(batch, "greedy")
    assert seen[0] == 64
    assert seen[-1] < 64 // 2
    assert seen == sorted(seen, reverse=True)


def test_sampling_without_gradients_gives_feasible_routes_and_zero_padding():
    model = _model(1)
    batch = _subsets(1, rows=48)
    with torch.no_grad():
        roll = model(batch, "sample", samples=4, generator=torch.Generator().manual_seed(3))
    acts = roll.actions  # [B, S, T]
    # After a route's first depot, every later step stays at the depot.
    first_depot = (acts == 0).int().argmax(dim=-1)
    steps = torch.arange(acts.shape[-1])
    assert torch.all(acts[steps >= first_depot[..., None]] == 0)
    assert torch.all(roll.length <= batch.max_length[:, None] + 1e-9)
    # Each route's prize is the prize of the tasks it visited.
    reps = batch.prizes.repeat_interleave(4, dim=0)
    visited = reps.gather(1, acts.view(-1, acts.shape[-1])).sum(1)
    torch.testing.assert_close(-roll.cost.view(-1), visited)


@pytest.mark.parametrize("seed", range(3))
def test_unallocated_uavs_are_not_routed_and_collect_nothing(seed, monkeypatch):
    model = _model(seed)
    g = torch.Generator().manual_seed(seed)
    b, n, v = 6, 15, 5
    coords = torch.rand(b, n + 1, 2, dtype=torch.float64, generator=g)
    prizes = torch.rand(b, n, generator=g)
    ranges = torch.full((b,), 1.5, dtype=torch.float64)
    uav = torch.randint(0, 3, (b, n), generator=g)  # UAVs 3 and 4 never get a task
    rows_routed: list[int] = []
    real = AttentionModel.forward

    def counting(self, batch, *args, **kwargs):
        rows_routed.append(batch.size)
        return real(self, batch, *args, **kwargs)

    monkeypatch.setattr(AttentionModel, "forward", counting)
    skipped = route_allocation(model, coords, prizes, ranges, uav, v)
    assert rows_routed == [int((torch.nn.functional.one_hot(uav, v).sum(1) > 0).sum())]
    assert torch.all(skipped.prize[:, 3:] == 0)
    assert torch.all(skipped.actions.view(b, v, -1)[:, 3:] == 0)
    # Against routing every subset, the idle UAVs included, in one full batch.
    monkeypatch.undo()
    with torch.no_grad():
        full = model(skipped.subproblems, "greedy", shrink=False)
    assert torch.equal(skipped.prize.view(-1), -full.cost[:, 0])
    assert torch.equal(skipped.actions, full.actions[:, 0])
