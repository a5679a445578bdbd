"""The upper allocation policy and the adapter between the layers."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from models.adapter import route_allocation, subproblems_from_allocation
from models.dldrl import DLDRLPolicy, uniform_instance_batch
from models.lower.attention_model import AttentionModel, LowerModelConfig, routes_from_actions
from models.lower.subproblems import Subproblem, pad_subproblems
from models.problem.checker import evaluate_routes
from models.problem.generate import uniform_coords
from models.problem.instance import Instance
from models.upper.allocation_model import AllocationPolicy, UpperModelConfig

SMALL_LOWER = LowerModelConfig(embed_dim=32, n_heads=4, n_layers=2, ff_hidden=64)


def small_upper(v: int = 4) -> AllocationPolicy:
    torch.manual_seed(0)
    return AllocationPolicy(
        UpperModelConfig(n_uavs=v, embed_dim=32, n_heads=4, n_layers=2, ff_hidden=64)
    )


@pytest.mark.parametrize("n", [0, 1, 2, 7, 40])
@pytest.mark.parametrize("seed", range(3))
def test_batched_score_equals_sequential_log_likelihood(n, seed):
    upper = small_upper(3).eval()
    coords = torch.as_tensor(uniform_coords(seed, 0, 5, n))
    with torch.no_grad():
        tasks = upper.encode(coords)[:, 1:]
        uav, logp = upper.decode_sequential(tasks, "sample", torch.Generator().manual_seed(seed))
        scored = upper.score(tasks, uav) if n else logp
    torch.testing.assert_close(scored, logp, rtol=1e-5, atol=1e-5)
    assert uav.shape == (5, n)
    assert bool(((uav >= 0) & (uav < 3)).all())


def test_greedy_is_deterministic_and_any_n_works():
    upper = small_upper(6).eval()
    for n in (1, 13, 300):
        coords = torch.as_tensor(uniform_coords(1, 0, 2, n))
        with torch.no_grad():
            a = upper(coords, "greedy")
            b = upper(coords, "greedy")
        assert torch.equal(a.uav, b.uav)
        assert a.uav.shape == (2, 1, n)
        assert bool((a.log_likelihood <= 0).all())


def test_first_task_probabilities_are_symmetric_in_uavs():
    # Before any allocation all UAV contexts are zero, so only the head's bias and
    # the task embedding decide: a sanity check that the context starts empty.
    upper = small_upper(4).eval()
    coords = torch.as_tensor(uniform_coords(2, 0, 1, 5))
    with torch.no_grad():
        tasks = upper.encode(coords)[:, 1:]
        _, logp = upper.decode_sequential(tasks, "greedy", None)
        ctx = torch.zeros(1, 4 * 32)
        first = upper._contexts_to_logp(ctx, upper._task_term(tasks[:, 0]))
    assert logp[0, 0].item() == pytest.approx(first.max().item(), abs=1e-6)


def _slow_subproblems(coords, uav, v, layout):
    """Reference: Python loops over instances and UAVs."""
    subs = []
    for b in range(coords.shape[0]):
        for k in range(v):
            ids = np.flatnonzero(uav[b] == k)
            subs.append(Subproblem(coords[b, 0], coords[b, 1:][ids], np.ones(len(ids)), 2.0, ids))
    return pad_subproblems(subs, layout, coords.shape[1] - 1 if layout == "nslot" else None)


@pytest.mark.parametrize("layout", ["compact", "nslot"])
@pytest.mark.parametrize("seed", range(4))
def test_vectorised_adapter_equals_loop_reference(layout, seed):
    rng = np.random.default_rng(seed)
    n, v, b = int(rng.integers(1, 25)), int(rng.integers(1, 6)), 4
    coords = uniform_coords(seed, 0, b, n)
    uav = rng.integers(0, v, size=(b, n))
    uav[0] = 0  # one instance where every UAV but the first is empty
    fast = subproblems_from_allocation(
        torch.as_tensor(coords),
        torch.ones(b, n),
        torch.full((b,), 2.0, dtype=torch.float64),
        torch.as_tensor(uav),
        v,
        layout,
    )
    slow = _slow_subproblems(coords, uav, v, layout)
    for name in ("coords", "prizes", "node_valid", "choosable", "max_length", "task_ids"):
        torch.testing.assert_close(
            getattr(fast, name), getattr(slow, name).to(getattr(fast, name).dtype), msg=name
        )
    # every task is in exactly one UAV subset, the one it was allocated to
    ids = fast.task_ids.view(b, v, -1)
    for i in range(b):
        got = ids[i][ids[i] >= 0]
        assert sorted(got.tolist()) == list(range(n))
        for k in range(v):
            assert all(uav[i, t] == k for t in ids[i, k][ids[i, k] >= 0].tolist())


@pytest.mark.parametrize("layout", ["compact", "nslot"])
def test_reward_is_sum_of_checked_route_objectives(layout):
    torch.manual_seed(0)
    lower = AttentionModel(SMALL_LOWER).eval()
    b, n, v = 6, 30, 4
    coords = uniform_coords(5, 0, b, n)
    uav = torch.as_tensor(np.random.default_rng(0).integers(0, v, size=(b, n)))
    routing = route_allocation(
        lower,
        torch.as_tensor(coords),
        torch.ones(b, n),
        torch.full((b,), 2.0, dtype=torch.float64),
        uav,
        v,
        layout,
    )
    routes = routes_from_actions(routing.actions, routing.subproblems.task_ids)
    for i in range(b):
        inst = Instance(coords[i, 0], coords[i, 1:], v, 2.0, name=str(i))
        objective, lengths = evaluate_routes(inst, routes[i * v : (i + 1) * v])
        assert objective == routing.reward[i].item()
        assert all(length <= 2.0 + 1e-9 for length in lengths)
        for k in range(v):  # routes only use tasks allocated to their UAV
            assert all(uav[i, t].item() == k for t in routes[i * v + k])


def test_upper_loss_gives_no_gradient_to_the_lower_model():
    torch.manual_seed(0)
    policy = DLDRLPolicy(small_upper(4), AttentionModel(SMALL_LOWER)).train()
    batch = uniform_instance_batch(uniform_coords(0, 0, 8, 12), 2.0)
    roll = policy(batch, "sample", 2, torch.Generator().manual_seed(0))
    ((roll.cost - roll.cost.mean()) * roll.log_likelihood).mean().backward()
    assert all(p.grad is None for p in policy.lower.parameters())
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in policy.upper.parameters())
    assert not policy.lower.training  # the lower layer stays frozen in eval mode


@pytest.mark.parametrize("layout", ["compact", "nslot"])
def test_zero_task_instances_route_in_both_layouts(layout):
    torch.manual_seed(0)
    lower = AttentionModel(SMALL_LOWER).eval()
    coords = torch.as_tensor(uniform_coords(0, 0, 3, 0))
    routing = route_allocation(
        lower,
        coords,
        torch.ones(3, 0),
        torch.full((3,), 2.0, dtype=torch.float64),
        torch.zeros(3, 0, dtype=torch.long),
        2,
        layout,
    )
    assert routing.reward.tolist() == [0.0, 0.0, 0.0]


def test_masked_batchnorm_survives_a_lone_valid_node_in_training():
    # A training batch holding one empty UAV subset has only the depot valid.
    torch.manual_seed(0)
    lower = AttentionModel(SMALL_LOWER).train()
    sub = Subproblem(np.zeros(2), np.zeros((0, 2)), np.zeros(0), 2.0, np.zeros(0, dtype=int))
    batch = pad_subproblems([sub])
    roll = lower(batch, "sample", 1, torch.Generator().manual_seed(0))
    assert roll.cost.item() == 0.0
    assert torch.isfinite(lower.encode(batch)).all()
