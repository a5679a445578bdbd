"""The MILP of eqs. 1-8 (``milp``) and the classical methods on hand-worked instances.

The hand-worked cases run through the solver registry (``pipeline.solvers``) with the
arguments the command line would give, for every classical method: ``milp``,
``ortools``, ``pyvrp`` and ``kmeans-vnd``. Each must find the optimum worked out in
the docstring, and the checker must accept every solution.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import math
from pathlib import Path

import numpy as np
import pytest
from testkit import run_cli

from classical.milp import check_size, solve_milp
from classical.ortools_solver import solve_ortools
from models.errors import InputError
from models.problem.checker import check_solution
from models.problem.generate import generate_instances
from models.problem.instance import Instance, Solution
from models.problem.io import load_solutions, save_instances
from pipeline import solvers
from pipeline.cli import solve

CLASSICAL = ["milp", "ortools", "pyvrp", "kmeans-vnd"]

#: Per-method ``dldrl solve`` options for the tiny cases (short limits).
OPTIONS = {
    "milp": ["--time-limit", "5"],
    "ortools": [],
    "pyvrp": ["--time-limit", "0.2", "--seed", "1"],
    "kmeans-vnd": ["--seed", "0"],
}


def _solve(method: str, inst: Instance) -> Solution:
    """Solve through the registry, with the solve command's parsed arguments."""
    parser = argparse.ArgumentParser()
    solve.add_parser(parser.add_subparsers())
    args = parser.parse_args(["solve", "-", "--method", method, *OPTIONS[method], "--out", "-"])
    with contextlib.redirect_stdout(io.StringIO()):  # milp prints each bound
        (sol,) = solvers.solve([inst], solve.options_from_args(args))
    result = check_solution(inst, sol)
    assert result.feasible, result.errors
    assert sol.objective == result.objective
    assert len(sol.routes) == inst.n_uavs
    return sol


def _three_tasks(v: int) -> Instance:
    """Depot (0, 0), D = 4; a = (1, 0), b = (1, 1), c = (-1.5, 0).

    Routes: {a, b}: 1 + 1 + sqrt(2) = 3.414 <= 4; {c}: 1.5 + 1.5 = 3 <= 4;
    {a, c}: 1 + 2.5 + 1.5 = 5 > 4; {b, c}: sqrt(2) + sqrt(2.5^2 + 1) + 1.5 = 5.61 > 4.
    With V = 1 the optimum is {a, b} (objective 2); with V = 2 it is {a, b} and {c}
    (objective 3).
    """
    tasks = np.array([[1.0, 0.0], [1.0, 1.0], [-1.5, 0.0]])
    return Instance(np.zeros(2), tasks, v, 4.0, name=f"three-v{v}")


THREE = [(1, 2.0, [{0, 1}]), (2, 3.0, [{0, 1}, {2}])]


@pytest.mark.parametrize("method", CLASSICAL)
@pytest.mark.parametrize(("v", "optimum", "route_sets"), THREE, ids=["V1", "V2"])
def test_three_task_hand_worked_optimum(method, v, optimum, route_sets):
    sol = _solve(method, _three_tasks(v))
    assert sol.objective == optimum
    assert sorted(map(set, filter(None, sol.routes)), key=min) == route_sets


def _unreachable() -> Instance:
    """Depot (0.5, 0.5), V = 2, D = 1.

    t0 = (0.4, 0.5) and t1 = (0.35, 0.6) together: 0.1 + 0.1118 + 0.1803 = 0.392.
    t4 = (1.0, 0.5) lies exactly D/2 away: reachable, but only alone (its round trip is
    exactly D = 1; with t0 it is 0.1 + 0.6 + 0.5 = 1.2). t2 = (1.001, 0.5) is 0.501 away
    (round trip 1.002 > D) and t3 = (-0.1, 0.5) is 0.6 away: no route can visit them.
    The optimum is 3: {t0, t1} and {t4}.
    """
    tasks = np.array([[0.4, 0.5], [0.35, 0.6], [1.001, 0.5], [-0.1, 0.5], [1.0, 0.5]])
    return Instance(np.array([0.5, 0.5]), tasks, 2, 1.0, name="unreachable")


@pytest.mark.parametrize("method", CLASSICAL)
def test_unreachable_tasks_hand_worked_optimum(method):
    sol = _solve(method, _unreachable())
    assert sol.objective == 3.0
    assert sorted(map(set, filter(None, sol.routes)), key=min) == [{0, 1}, {4}]


def test_route_of_exactly_d_is_accepted():
    """Tasks (+-1, 0), (+-2, 0), V = 2, D = 4: each UAV flies 1 + 1 + 2 = 4 = D exactly."""
    tasks = np.array([[1.0, 0], [2, 0], [-1, 0], [-2, 0]])
    inst = Instance(np.zeros(2), tasks, 2, 4.0, name="line")
    r = solve_milp(inst)
    assert r.status == "optimal"
    assert r.solution.objective == 4.0 == r.bound
    assert check_solution(inst, r.solution).feasible
    assert max(r.solution.route_lengths) == 4.0


def test_zero_length_cycles_are_not_counted():
    """Depot (0, 0), V = 1, D = 2: three tasks at (0.9, 0) (round trip 1.8) and two at
    (0, 0.95) (round trip 1.9); one route cannot reach both points (0.9 + 1.309 + 0.95
    > 2). The optimum is 3. With the paper's eq. 7 as printed (no step delta) the two
    coincident tasks would close a zero-length cycle and count without being flown: 5.
    """
    tasks = np.array([[0.9, 0]] * 3 + [[0, 0.95]] * 2)
    inst = Instance(np.zeros(2), tasks, 1, 2.0, name="coincident")
    r = solve_milp(inst)
    assert r.status == "optimal"
    assert r.solution.objective == 3.0
    assert r.bound == pytest.approx(3.0, abs=1e-6)
    assert set(r.solution.routes[0]) == {0, 1, 2}


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_bound_is_the_objective_when_optimal_and_beats_the_heuristics(seed):
    (inst,) = generate_instances(7, 2, 1, seed, max_distance=1.5)
    r = solve_milp(inst, time_limit=20)
    assert r.status == "optimal"
    assert r.bound == pytest.approx(r.solution.objective, abs=1e-6)
    assert r.gap == pytest.approx(0.0, abs=1e-6)
    assert check_solution(inst, r.solution).feasible
    # Nothing feasible collects more than a proven optimum.
    assert solve_ortools(inst).objective <= r.solution.objective


def test_time_limit_gives_a_valid_bound_and_solution():
    (inst,) = generate_instances(20, 2, 1, 1234)
    r = solve_milp(inst, time_limit=0.3)
    assert r.status == "time limit"
    assert check_solution(inst, r.solution).feasible
    assert r.bound >= r.solution.objective - 1e-6
    assert math.isfinite(r.bound)
    assert r.bound <= inst.n_tasks + 1e-6
    assert "bound" in r.summary()


def test_nothing_reachable_is_trivial():
    inst = Instance(np.zeros(2), np.array([[3.0, 0], [0, 3]]), 2, 2.0, name="far")
    r = solve_milp(inst)
    assert (r.status, r.bound, r.solution.objective) == ("trivial", 0.0, 0.0)
    assert r.solution.routes == ((), ())


def test_large_instances_are_refused_with_a_reason():
    (inst,) = generate_instances(31, 2, 1, 0)
    with pytest.raises(InputError, match=r"will not finish for N > 30"):
        check_size([inst])
    with pytest.raises(InputError, match="--milp-max-tasks"):
        solve_milp(inst)


def test_cli_prints_bounds_and_refuses_large_n(tmp_path: Path):
    small, big = tmp_path / "small.json", tmp_path / "big.json"
    save_instances(small, [_three_tasks(2), _unreachable()])
    save_instances(big, generate_instances(40, 2, 1, 0))
    code, out, err = run_cli(
        ["solve", str(small), "--method", "milp", "--out", str(tmp_path / "s")]
    )
    assert code == 0, err
    assert "milp three-v2: objective 3, bound 3, gap 0.00 %, optimal" in out
    assert "milp unreachable: objective 3, bound 3" in out
    assert [s.objective for s in load_solutions(tmp_path / "s")] == [3.0, 3.0]
    code, out, err = run_cli(["solve", str(big), "--method", "milp", "--out", str(tmp_path / "b")])
    assert code == 2
    assert err.startswith("dldrl: error: milp: instance")
    assert "N = 40" in err
    assert "Traceback" not in err
    assert not (tmp_path / "b").exists()
    argv = ["solve", str(big), "--method", "milp", "--milp-max-tasks", "40", "--time-limit", "0.2"]
    code, out, err = run_cli([*argv, "--out", str(tmp_path / "b")])
    assert code == 0, err
    assert "bound" in out
