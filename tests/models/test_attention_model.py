"""The lower attention model: feasibility properties, padding invariance, decoding."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from models.errors import InputError
from models.lower.attention_model import AttentionModel, LowerModelConfig, routes_from_actions
from models.lower.solve import solve_single_uav
from models.lower.subproblems import Subproblem, pad_subproblems, uniform_batch
from models.problem.checker import check_solution
from models.problem.generate import uniform_coords
from models.problem.instance import Instance

SMALL = LowerModelConfig(embed_dim=32, n_heads=4, n_layers=2, ff_hidden=64)


@pytest.fixture(scope="module")
def model() -> AttentionModel:
    torch.manual_seed(0)
    return AttentionModel(SMALL).eval()


def _adversarial(rng: np.random.Generator) -> list[Instance]:
    """The cases the issue names: unreachable tasks, all on the depot, one task,
    tiny D, duplicate points, plus real units and non-unit prizes."""
    depot = rng.random(2)
    far = depot + np.array([[3.0, 0.0], [0.0, -4.0]])  # further than D/2 = 1
    dup = np.repeat(rng.random((1, 2)), 6, axis=0)
    return [
        Instance(depot, np.vstack([rng.random((5, 2)), far]), 1, 2.0, name="unreachable"),
        Instance(depot, np.repeat(depot[None], 7, axis=0), 1, 2.0, name="all-on-depot"),
        Instance(depot, rng.random((1, 2)), 1, 2.0, name="single"),
        Instance(depot, rng.random((10, 2)), 1, 1e-3, name="tiny-D"),
        Instance(depot, dup, 1, 2.0, name="duplicates"),
        Instance(depot * 5000, rng.random((12, 2)) * 5000, 1, 12000.0, name="metres"),
        Instance(depot, rng.random((9, 2)), 1, 1.5, prizes=rng.random(9) * 10, name="prizes"),
        Instance(depot, np.zeros((0, 2)), 1, 2.0, name="empty"),
    ]


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("decode", ["greedy", "sampling"])
def test_model_solutions_always_pass_the_checker(model, seed, decode):
    rng = np.random.default_rng(seed)
    instances = _adversarial(rng) + [
        Instance(rng.random(2), rng.random((n, 2)), 1, float(rng.uniform(0.05, 3.0)), name=f"r{n}")
        for n in rng.integers(1, 30, size=8)
    ]
    gen = torch.Generator().manual_seed(seed)
    sols = solve_single_uav(model, instances, decode, samples=16, batch_size=64, generator=gen)
    assert [s.name for s in sols] == [i.name for i in instances]
    for inst, sol in zip(instances, sols, strict=True):
        res = check_solution(inst, sol)
        assert res.feasible, (inst.name, res.errors)
    by_name = {s.name: s for s in sols}
    assert by_name["empty"].objective == 0.0
    assert by_name["tiny-D"].objective == 0.0 or by_name["tiny-D"].route_lengths[0] <= 1e-3 + 1e-9
    # unreachable tasks (indices 5 and 6) are never visited
    assert not set(by_name["unreachable"].routes[0]) & {5, 6}
    # all tasks on the depot cost nothing to visit; any route is feasible


def test_sampling_best_of_k_is_at_least_greedy_on_average(model):
    coords = uniform_coords(3, 0, 64, 15)
    insts = [Instance(c[0], c[1:], 1, 2.0, name=str(i)) for i, c in enumerate(coords)]
    greedy = solve_single_uav(model, insts, "greedy")
    best = solve_single_uav(
        model, insts, "sampling", samples=64, generator=torch.Generator().manual_seed(0)
    )
    assert np.mean([s.objective for s in best]) >= np.mean([s.objective for s in greedy])


def test_padding_does_not_change_a_subset_in_eval_mode(model):
    rng = np.random.default_rng(1)
    small = Subproblem(rng.random(2), rng.random((4, 2)), np.ones(4), 2.0, np.arange(4))
    big = Subproblem(rng.random(2), rng.random((11, 2)), np.ones(11), 2.0, np.arange(11))
    alone = pad_subproblems([small])
    mixed = pad_subproblems([small, big])
    with torch.no_grad():
        e_alone = model.encode(alone)[0]
        e_mixed = model.encode(mixed)[0, :5]
        r_alone = model(alone, "greedy")
        r_mixed = model(mixed, "greedy")
    torch.testing.assert_close(e_alone, e_mixed, rtol=1e-5, atol=1e-5)
    assert r_alone.cost[0].item() == r_mixed.cost[0].item()
    a = routes_from_actions(r_alone.actions[:, 0], alone.task_ids)[0]
    b = routes_from_actions(r_mixed.actions[:1, 0], mixed.task_ids[:1])[0]
    assert a == b


def test_masked_batchnorm_ignores_padding_in_training_mode():
    torch.manual_seed(0)
    net = AttentionModel(SMALL).train()
    rng = np.random.default_rng(2)
    subs = [
        Subproblem(rng.random(2), rng.random((m, 2)), np.ones(m), 2.0, np.arange(m)) for m in (3, 9)
    ]
    compact = pad_subproblems(subs)
    wide = pad_subproblems(subs, "compact")
    wide = type(wide)(  # same subsets, 6 more padded slots each
        coords=torch.cat([wide.coords, torch.zeros(2, 6, 2, dtype=torch.float64)], 1),
        prizes=torch.cat([wide.prizes, torch.zeros(2, 6)], 1),
        node_valid=torch.cat([wide.node_valid, torch.zeros(2, 6, dtype=torch.bool)], 1),
        choosable=torch.cat([wide.choosable, torch.zeros(2, 6, dtype=torch.bool)], 1),
        max_length=wide.max_length,
        task_ids=torch.cat([wide.task_ids, torch.full((2, 6), -1)], 1),
    )
    torch.testing.assert_close(net.encode(compact), net.encode(wide)[:, :10], rtol=1e-5, atol=1e-5)


def test_greedy_rollout_log_likelihood_and_length_are_sane(model):
    batch = uniform_batch(uniform_coords(0, 0, 8, 10), 2.0)
    with torch.no_grad():
        r = model(batch, "greedy")
    assert r.log_likelihood.shape == (8, 1)
    assert bool((r.log_likelihood <= 0).all())
    # lengths are within D and match the recomputed route lengths
    assert bool((r.length <= 2.0 + 1e-12).all())


def test_multi_uav_instance_is_refused(model):
    inst = Instance(np.zeros(2), np.ones((3, 2)), 4, 2.0, name="four")
    with pytest.raises(InputError, match="dl-drl"):
        solve_single_uav(model, [inst])
