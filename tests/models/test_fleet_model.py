"""The V-agnostic upper model, end depots in the lower layer, and DL-DRL on missions."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from models.dldrl import DLDRLPolicy, normalised_batch, solve_dldrl
from models.lower.attention_model import AttentionModel, LowerModelConfig
from models.lower.subproblems import Subproblem, pad_subproblems
from models.problem.checker import check_solution, route_length
from models.problem.instance import Instance
from models.upper.allocation_model import UpperModelConfig
from models.upper.fleet_model import FleetAllocationPolicy

SMALL = UpperModelConfig(embed_dim=16, n_heads=2, n_layers=1, ff_hidden=32, kind="fleet")
LOWER = LowerModelConfig(embed_dim=16, n_heads=2, n_layers=1, ff_hidden=32, mission=True)


def _mission(seed: int, n_tasks: int, n_uavs: int) -> Instance:
    rng = np.random.default_rng(seed)
    ranges = tuple(float(r) for r in rng.uniform(1.0, 2.5, n_uavs))
    return Instance(
        depot=rng.random(2),
        tasks=rng.random((n_tasks, 2)),
        n_uavs=n_uavs,
        max_distance=max(ranges),
        prizes=rng.integers(1, 10, n_tasks).astype(float),
        name=f"m{seed}",
        end_depot=rng.random(2) if seed % 2 else None,
        uav_ranges=ranges,
    )


@pytest.mark.parametrize("v", [2, 3, 4, 6])
def test_one_model_allocates_to_any_fleet_and_rescoring_matches(v: int) -> None:
    torch.manual_seed(v)
    model = FleetAllocationPolicy(SMALL)
    coords = torch.rand(3, 11, 2)
    prizes = torch.rand(3, 10)
    ranges = torch.rand(3, v) + 1.0
    tasks = model.encode(coords, prizes, torch.rand(3, 2))[:, 1:]
    with torch.no_grad():
        uav, logp = model.decode_sequential(
            tasks, ranges, "sample", torch.Generator().manual_seed(1)
        )
    assert uav.shape == (3, 10)
    assert int(uav.max()) < v
    assert int(uav.min()) >= 0
    # The one-pass re-score gives the sequential decoder's log-likelihood.
    torch.testing.assert_close(model.score(tasks, uav, ranges), logp, atol=1e-5, rtol=1e-5)


def test_the_decoder_is_equivariant_to_the_order_of_the_uavs() -> None:
    torch.manual_seed(0)
    model = FleetAllocationPolicy(SMALL).eval()
    tasks = model.encode(torch.rand(2, 9, 2), torch.rand(2, 8), None)[:, 1:]
    ranges = torch.tensor([[1.0, 2.0, 1.5], [0.5, 2.5, 1.2]])
    perm = torch.tensor([2, 0, 1])
    with torch.no_grad():
        uav, _ = model.decode_sequential(tasks, ranges, "greedy", None)
        uav_p, _ = model.decode_sequential(tasks, ranges[:, perm], "greedy", None)
    # UAV k of the permuted fleet is UAV perm[k] of the original.
    torch.testing.assert_close(perm[uav_p], uav)


def test_the_lower_model_routes_to_the_end_depot_within_each_range() -> None:
    torch.manual_seed(3)
    lower = AttentionModel(LOWER).eval()
    rng = np.random.default_rng(3)
    subs = [
        Subproblem(
            rng.random(2), rng.random((7, 2)), np.ones(7), float(d), np.arange(7), rng.random(2)
        )
        for d in (0.8, 1.5, 2.5, 4.0)
    ]
    batch = pad_subproblems(subs)
    with torch.no_grad():
        roll = lower(batch, "sample", 16, torch.Generator().manual_seed(0))
    for b, sub in enumerate(subs):
        for s in range(16):
            route = [int(a) - 1 for a in roll.actions[b, s] if a > 0]
            length = route_length(sub.depot, sub.tasks, route, sub.end)
            assert length == pytest.approx(float(roll.length[b, s]), abs=1e-9)
            assert length <= sub.max_distance + 1e-9
            assert -float(roll.cost[b, s]) == len(route)


@pytest.mark.parametrize("v", [2, 3, 4, 6])
def test_dldrl_with_the_fleet_model_solves_missions_of_any_fleet(v: int) -> None:
    torch.manual_seed(0)
    upper, lower = FleetAllocationPolicy(SMALL), AttentionModel(LOWER)
    insts = [_mission(seed, 12, v) for seed in range(4)]
    for decode, samples in (("greedy", 1), ("sampling", 8)):
        sols = solve_dldrl(upper, lower, insts, decode, samples, generator=torch.Generator())
        for inst, sol in zip(insts, sols, strict=True):
            assert len(sol.routes) == v
            result = check_solution(inst, sol)
            assert result.feasible, result.errors


def test_the_policy_trains_through_the_rescored_log_likelihood() -> None:
    torch.manual_seed(0)
    policy = DLDRLPolicy(FleetAllocationPolicy(SMALL), AttentionModel(LOWER))
    batch = normalised_batch([_mission(s, 10, 3) for s in range(4)], ranges=True)
    out = policy(batch, "sample", 2, torch.Generator().manual_seed(0))
    assert out.cost.shape == (4, 2)
    assert out.uav.shape == (4, 2, 10)
    (out.log_likelihood.sum()).backward()
    grads = [p.grad for p in policy.upper.parameters() if p.grad is not None]
    assert grads
    assert all(torch.isfinite(g).all() for g in grads)
    assert all(p.grad is None for p in policy.lower.parameters())


def test_padded_fleets_share_a_batch_and_absent_uavs_get_nothing() -> None:
    torch.manual_seed(1)
    model = FleetAllocationPolicy(SMALL).eval()
    tasks = model.encode(torch.rand(2, 13, 2), torch.rand(2, 12), None)[:, 1:]
    # Instance 0 has 2 UAVs, instance 1 has 4, padded to 4 slots with range 0.
    ranges = torch.tensor([[1.5, 2.0, 0.0, 0.0], [1.5, 2.0, 1.7, 2.2]])
    with torch.no_grad():
        uav, logp = model.decode_sequential(
            tasks, ranges, "sample", torch.Generator().manual_seed(2)
        )
        alone, _ = model.decode_sequential(tasks[:1], ranges[:1, :2], "greedy", None)
        padded, _ = model.decode_sequential(tasks[:1], ranges[:1], "greedy", None)
    assert int(uav[0].max()) <= 1
    assert torch.isfinite(logp).all()
    # Padding changes nothing for the small fleet.
    torch.testing.assert_close(padded, alone)
    torch.testing.assert_close(model.score(tasks, uav, ranges), logp, atol=1e-5, rtol=1e-5)


def test_weights_from_paper_models_start_where_the_paper_models_are() -> None:
    from models.lower.attention_model import mission_weights
    from models.problem.generate import generate_instances
    from models.upper.allocation_model import AllocationPolicy
    from models.upper.fleet_model import fleet_weights

    torch.manual_seed(0)
    cfg = UpperModelConfig(embed_dim=16, n_heads=2, n_layers=1, ff_hidden=32)
    paper_upper = AllocationPolicy(cfg).eval()
    fleet = FleetAllocationPolicy(SMALL)
    fleet.load_state_dict(fleet_weights(paper_upper.state_dict(), fleet.state_dict()))
    fleet.eval()
    coords = torch.rand(2, 9, 2)
    with torch.no_grad():
        torch.testing.assert_close(
            fleet.encode(coords, torch.rand(2, 8), torch.rand(2, 2)), paper_upper.encode(coords)
        )
    plain = AttentionModel(LowerModelConfig(embed_dim=16, n_heads=2, n_layers=1, ff_hidden=32))
    mission = AttentionModel(LOWER)
    mission.load_state_dict(mission_weights(plain.state_dict()))
    insts = generate_instances(8, 1, 3, seed=4)
    batch = pad_subproblems(
        [Subproblem(i.depot, i.tasks, i.prizes, 2.0, np.arange(8)) for i in insts]
    )
    with torch.no_grad():
        a, b = plain.eval()(batch), mission.eval()(batch)
    torch.testing.assert_close(a.actions, b.actions)
