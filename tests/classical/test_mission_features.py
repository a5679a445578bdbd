"""Every classical method on the mission features: end depots, per-UAV ranges, prizes.

Hand-worked instances, one per feature and one with all three, go through the
solver registry (``pipeline.solvers.solve``) for ``milp``, ``ortools``, ``pyvrp``
and ``kmeans-vnd``; every solution must pass the checker, and each method must
reach the optimum worked out in the docstring where it surely can. ``routes[k]`` is
UAV k's route, so the tests with ranges name the UAV that must fly each task.
Then: polish and refine keep feasibility and never lose prize, random instances
with random end depots and ranges (the MILP, proven optimal, is never beaten), and
a real team orienteering file.
"""

from __future__ import annotations

import contextlib
import io
from pathlib import Path

import numpy as np
import pytest

from classical.common import make_solution
from classical.milp import solve_milp
from classical.pyvrp_solver import (
    _client_routes,
    _task_routes,
    problem_data,
    pyvrp_local_search,
    refine_pyvrp,
)
from classical.vnd import solve_kmeans_vnd
from models.problem.checker import check_solution
from models.problem.instance import Instance, Solution
from models.problem.io import load_instances
from pipeline.solvers import SolveOptions, solve

CLASSICAL = ("milp", "ortools", "pyvrp", "kmeans-vnd")

#: Short limits for the tiny cases (HiGHS proves them optimal far sooner).
LIMITS = {"milp": 20.0, "ortools": None, "pyvrp": 0.2, "kmeans-vnd": None}

CHAO_FILE = Path(__file__).resolve().parents[2] / "benchmarks" / "data" / "chao_set4" / "p4.2.a.txt"
CHAO_BEST_KNOWN = 206.0


def _solve(method: str, inst: Instance, seed: int = 1) -> Solution:
    """One instance through the registry; the checker must accept the solution."""
    options = SolveOptions(method, time_limit=LIMITS[method], seed=seed)
    with contextlib.redirect_stdout(io.StringIO()):  # milp prints each bound
        (sol,) = solve([inst], options)
    result = check_solution(inst, sol)
    assert result.feasible, (method, result.errors)
    assert sol.objective == result.objective
    assert len(sol.routes) == inst.n_uavs
    return sol


def _line_to_end() -> Instance:
    """End depot only. Start (0, 0), end (4, 0), V = 1, D = 5.

    a = (1, 0), b = (2, 0), c = (3, 0) lie on the way: 0 -> a -> b -> c -> end is
    1 + 1 + 1 + 1 = 4 <= 5, and every other order of the three is longer (a, c, b:
    1 + 2 + 1 + 2 = 6 > 5). d = (2, 2) alone costs 2 sqrt(8) = 5.66 > 5 and
    e = (-1, 0) alone 1 + 5 = 6 > 5, so neither is ever flown (a method that
    returned to the start could fly e: its round trip is 2). Optimum: (a, b, c), 3.
    """
    tasks = np.array([[1.0, 0], [2, 0], [3, 0], [2, 2], [-1, 0]])
    return Instance(np.zeros(2), tasks, 1, 5.0, end_depot=np.array([4.0, 0]), name="line")


def _two_ranges(long_first: bool) -> Instance:
    """Per-UAV ranges only. Depot (0, 0), V = 2, ranges {1, 3}.

    n = (-0.4, 0): round trip 0.8, fits both. f = (1.4, 0): round trip 2.8, fits only
    the range-3 UAV. Both on one route: 0.4 + 1.8 + 1.4 = 3.6 > 3. Optimum 2: n on
    the range-1 UAV, f on the range-3 UAV.
    """
    ranges = (3.0, 1.0) if long_first else (1.0, 3.0)
    tasks = np.array([[-0.4, 0], [1.4, 0]])
    return Instance(np.zeros(2), tasks, 2, 3.0, uav_ranges=ranges, name=f"ranges-{long_first}")


def _far_prize() -> Instance:
    """Prizes only. Depot (0, 0), V = 1, D = 4; prizes a = 1, b = 1, f = 3.

    a = (-0.5, 0), b = (-0.5, 0.5): 0.5 + 0.5 + sqrt(0.5) = 1.71 together.
    f = (1.9, 0): round trip 3.8 <= 4; with a 1.9 + 2.4 + 0.5 = 4.8 > 4, with b
    1.9 + 2.45 + 0.71 = 5.06 > 4. Optimum: f alone (3) beats a and b (2).
    """
    tasks = np.array([[-0.5, 0], [-0.5, 0.5], [1.9, 0]])
    prizes = np.array([1.0, 1.0, 3.0])
    return Instance(np.zeros(2), tasks, 1, 4.0, prizes=prizes, name="prize")


def _all_three(long_first: bool) -> Instance:
    """End depot, ranges and prizes. Start (0, 0), end (4, 0), ranges {4.2, 6}.

    a = (1, 0) p 1, b = (3, 0) p 1, f = (2, 2) p 5, g = (2, -3) p 10, h = (-0.3, 0) p 1.

    * g: 2 sqrt(13) = 7.21 > 6, nobody can fly it.
    * f: 2 sqrt(8) = 5.66, only the range-6 UAV; with a 1 + sqrt(5) + sqrt(8) = 6.06 > 6,
      with b the same by symmetry, with h 0.3 + 3.05 + 2.83 = 6.18 > 6: f flies alone.
    * h: alone 0.3 + 4.3 = 4.6 > 4.2, so only the range-6 UAV (0 -> h -> a -> b -> end
      is 0.3 + 1.3 + 2 + 1 = 4.6).
    * a, b on the range-4.2 UAV: 1 + 2 + 1 = 4 <= 4.2; b before a: 3 + 2 + 3 = 8.

    Optimum 7: (a, b) on the range-4.2 UAV and (f) on the range-6 UAV; the next best
    plan, (h, a, b) on the range-6 UAV, collects 3.
    """
    ranges = (6.0, 4.2) if long_first else (4.2, 6.0)
    tasks = np.array([[1.0, 0], [3, 0], [2, 2], [2, -3], [-0.3, 0]])
    return Instance(
        np.zeros(2),
        tasks,
        2,
        6.0,
        prizes=np.array([1.0, 1, 5, 10, 1]),
        end_depot=np.array([4.0, 0]),
        uav_ranges=ranges,
        name=f"all-{long_first}",
    )


@pytest.mark.parametrize("method", CLASSICAL)
def test_end_depot_only_tasks_on_the_way_are_flown(method):
    sol = _solve(method, _line_to_end())
    assert sol.objective == 3.0
    assert sol.routes == ((0, 1, 2),)
    assert sol.route_lengths == pytest.approx((4.0,))


@pytest.mark.parametrize("long_first", [False, True])
@pytest.mark.parametrize("method", CLASSICAL)
def test_the_long_task_goes_to_the_long_range_uav(method, long_first):
    sol = _solve(method, _two_ranges(long_first))
    assert sol.objective == 2.0
    # n (task 0) on the range-1 UAV, f (task 1) on the range-3 UAV.
    assert sol.routes == (((1,), (0,)) if long_first else ((0,), (1,)))


@pytest.mark.parametrize("method", CLASSICAL)
def test_one_far_prize_beats_two_near_ones(method):
    sol = _solve(method, _far_prize())
    if method == "kmeans-vnd":
        # VND inserts a then b (cheapest per prize) and no single move reaches {f}:
        # swapping one of them for f does not fit. A local optimum of 2.
        assert sol.objective == 2.0
        return
    assert sol.objective == 3.0
    assert sol.routes == ((2,),)


@pytest.mark.parametrize("long_first", [False, True])
@pytest.mark.parametrize("method", CLASSICAL)
def test_end_depot_ranges_and_prizes_together(method, long_first):
    inst = _all_three(long_first)
    sol = _solve(method, inst)
    if method == "kmeans-vnd":
        # Its split of five points into two clusters cannot be worked out by
        # hand; it must still plan within each UAV's range and to the end depot.
        assert 0 < sol.objective <= 7.0
        return
    assert sol.objective == 7.0
    short, long_ = (1, 0) if long_first else (0, 1)
    assert sol.routes[short] == (0, 1)
    assert sol.routes[long_] == (2,)


def test_the_milp_proves_the_hand_worked_optima():
    for inst, optimum in [
        (_line_to_end(), 3.0),
        (_two_ranges(True), 2.0),
        (_far_prize(), 3.0),
        (_all_three(False), 7.0),
    ]:
        result = solve_milp(inst, time_limit=20.0)
        assert result.optimal
        assert result.solution.objective == optimum
        assert result.bound == pytest.approx(optimum, abs=1e-6)


@pytest.mark.parametrize("long_first", [False, True])
def test_pyvrp_warm_start_puts_each_route_on_its_uavs_vehicle_type(long_first):
    """The optimum of the all-three case as a PyVRP solution: f is feasible only on
    the range-6 type, so a route put on the wrong type would be infeasible."""
    inst = _all_three(long_first)
    routes = [[2], [0, 1]] if long_first else [[0, 1], [2]]
    problem = problem_data(inst)
    assert problem.fleet == (((0,), (1,)) if long_first else ((1,), (0,)))  # longest first
    start = _client_routes(problem, routes)
    assert start.is_feasible()
    assert _task_routes(start, problem, inst.n_uavs) == routes


@pytest.mark.parametrize("long_first", [False, True])
def test_refine_from_a_poor_start_reaches_the_optimum_on_the_right_uavs(long_first):
    inst = _all_three(long_first)
    short, long_ = (1, 0) if long_first else (0, 1)
    routes: list[list[int]] = [[], []]
    routes[long_] = [0, 1]  # a and b on the long range, f left out: 2
    start = make_solution(inst, routes, "hand", 0.0)
    assert check_solution(inst, start).feasible
    found = refine_pyvrp(inst, start, time_limit=0.3, seed=1)
    assert check_solution(inst, found).feasible
    assert found.objective == 7.0
    assert found.routes[short] == (0, 1)
    assert found.routes[long_] == (2,)


def _random_mission(seed: int, n: int, v: int) -> Instance:
    """Uniform tasks in the unit square, a random end depot, random ranges and prizes."""
    rng = np.random.default_rng(seed)
    ranges = tuple(float(r) for r in rng.uniform(0.8, 2.2, v))
    return Instance(
        rng.random(2),
        rng.random((n, 2)),
        v,
        max(ranges),
        prizes=rng.integers(1, 6, n).astype(float),
        end_depot=rng.random(2),
        uav_ranges=ranges,
        name=f"mission-{seed}",
    )


@pytest.mark.parametrize("seed", range(4))
def test_polish_and_refine_keep_feasibility_and_never_lose_prize(seed):
    inst = _random_mission(seed, 40, 3)
    start = solve_kmeans_vnd(inst, seed=seed)
    assert check_solution(inst, start).feasible
    for found in (
        pyvrp_local_search(inst, start, seed=seed),
        refine_pyvrp(inst, start, time_limit=0.1, seed=seed),
    ):
        result = check_solution(inst, found)
        assert result.feasible, result.errors
        assert found.objective == result.objective >= start.objective


@pytest.mark.parametrize("seed", range(6))
def test_random_missions_pass_the_checker_and_never_beat_the_milp(seed):
    """Small enough (N = 7) for HiGHS to prove the optimum, so no method may exceed it."""
    inst = _random_mission(100 + seed, 7, 2 + seed % 2)
    exact = solve_milp(inst, time_limit=60.0)
    assert exact.optimal, exact.summary()
    assert check_solution(inst, exact.solution).feasible
    for method in CLASSICAL:
        sol = _solve(method, inst, seed=seed)
        assert sol.objective <= exact.solution.objective + 1e-9, method
    for polish, refine in ((True, None), (False, "pyvrp")):
        options = SolveOptions(
            "kmeans-vnd", seed=seed, polish=polish, refine=refine, refine_time=0.1
        )
        (sol,) = solve([inst], options)
        assert check_solution(inst, sol).feasible
        assert sol.objective <= exact.solution.objective + 1e-9


def test_a_chao_team_orienteering_file_is_solved_near_its_best_known():
    """p4.2.a: 98 tasks, 2 vehicles, start and end apart, best known 206. Reaching
    90 % of it in 1 s is a property of a strong method, not a timing."""
    (inst,) = load_instances(CHAO_FILE)
    assert inst.features == {"end_depot", "prizes"}
    (sol,) = solve([inst], SolveOptions("pyvrp", time_limit=1.0, seed=0))
    result = check_solution(inst, sol)
    assert result.feasible, result.errors
    assert sol.objective >= 0.9 * CHAO_BEST_KNOWN
