"""PyVRP baseline: prize-collecting model, zero-task instances skip the solver."""

from __future__ import annotations

import numpy as np
import pytest
import pyvrp

from classical.pyvrp_solver import solve_pyvrp
from models.problem.checker import check_solution
from models.problem.instance import Instance


def _no_solve(*args, **kwargs):
    raise AssertionError("pyvrp.solve must not be called")


@pytest.mark.parametrize(
    "inst",
    [
        Instance(np.zeros(2), np.zeros((0, 2)), 3, 2.0, name="empty"),
        Instance(np.zeros(2), np.array([[5.0, 5.0]]), 2, 2.0, name="all-unreachable"),
        Instance(np.zeros(2), np.ones((2, 2)) * 0.1, 1, 2.0, prizes=np.zeros(2), name="zero"),
    ],
    ids=lambda i: i.name,
)
def test_nothing_to_visit_skips_the_solver(monkeypatch, inst):
    monkeypatch.setattr(pyvrp, "solve", _no_solve)
    sol = solve_pyvrp(inst, time_limit=0.1)
    assert sol.routes == ((),) * inst.n_uavs
    assert sol.objective == 0.0
    assert check_solution(inst, sol).feasible


def test_random_instance_is_checked_feasible_and_uses_all_uavs_it_needs():
    rng = np.random.default_rng(3)
    inst = Instance(rng.random(2), rng.random((40, 2)), 3, 1.0, name="r")
    sol = solve_pyvrp(inst, time_limit=0.3, seed=2)
    assert check_solution(inst, sol).feasible
    assert len(sol.routes) == 3
    assert sum(map(bool, sol.routes)) == 3  # short D: every UAV is worth flying
    assert sol.time_s >= 0.3


def test_bad_time_limit_raises():
    inst = Instance(np.zeros(2), np.ones((1, 2)) * 0.1, 1, 2.0)
    with pytest.raises(ValueError, match="time_limit"):
        solve_pyvrp(inst, time_limit=0.0)
