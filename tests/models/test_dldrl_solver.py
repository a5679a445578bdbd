"""The two-layer solver: every solution passes the independent checker."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from models.dldrl import solve_dldrl
from models.errors import InputError
from models.lower.attention_model import LowerModelConfig
from models.problem.checker import check_all
from models.problem.instance import Instance
from models.random_allocation import random_allocation_solve

SMALL_LOWER = LowerModelConfig(embed_dim=32, n_heads=4, n_layers=2, ff_hidden=64)


def _instances(seed: int) -> list[Instance]:
    rng = np.random.default_rng(seed)
    out = [
        Instance(
            rng.random(2), rng.random((int(n), 2)), 3, float(rng.uniform(0.1, 3.0)), name=f"r{i}"
        )
        for i, n in enumerate(rng.integers(1, 40, size=6))
    ]
    depot = rng.random(2)
    out += [
        Instance(depot, np.zeros((0, 2)), 3, 2.0, name="empty"),
        Instance(depot * 9000, rng.random((25, 2)) * 9000, 3, 12000.0, name="metres"),
        Instance(depot, np.repeat(depot[None], 5, 0), 3, 2.0, name="on-depot"),
        Instance(depot, depot + rng.random((8, 2)) + 3.0, 3, 2.0, name="unreachable"),
        Instance(depot, rng.random((15, 2)), 3, 2.0, prizes=rng.random(15) * 4, name="prizes"),
    ]
    return out


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("decode", ["greedy", "sampling"])
def test_solutions_pass_the_checker(models, seed, decode):
    upper, lower = models
    insts = _instances(seed)
    sols = solve_dldrl(
        upper, lower, insts, decode, samples=8, generator=torch.Generator().manual_seed(seed)
    )
    results = check_all(insts, sols)
    assert all(r.feasible for r in results), [r.errors for r in results if not r.feasible]
    by = {s.name: s for s in sols}
    assert by["empty"].objective == 0.0
    assert by["unreachable"].objective == 0.0
    assert by["on-depot"].objective == 5.0  # tasks on the depot cost nothing to visit
    assert all(len(s.routes) == 3 for s in sols)
    assert all(s.time_s > 0 for s in sols)


def test_sampling_is_at_least_greedy_per_instance_on_average(models):
    upper, lower = models
    insts = _instances(9)
    greedy = solve_dldrl(upper, lower, insts, "greedy")
    best = solve_dldrl(
        upper, lower, insts, "sampling", samples=32, generator=torch.Generator().manual_seed(0)
    )
    assert sum(s.objective for s in best) >= sum(s.objective for s in greedy)


def test_wrong_uav_count_is_an_input_error(models):
    upper, lower = models
    inst = Instance(np.zeros(2), np.ones((3, 2)) * 0.1, 4, 2.0, name="four")
    with pytest.raises(InputError, match="V=4"):
        solve_dldrl(upper, lower, [inst])


def test_random_allocation_baseline_is_checked_feasible(models):
    _, lower = models
    insts = [i for i in _instances(2) if i.n_tasks > 0]
    assert all(r.feasible for r in check_all(insts, random_allocation_solve(lower, insts)))
