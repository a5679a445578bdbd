"""OR-Tools baseline: integer rounding keeps routes feasible in floats; GLS option."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from classical.common import DIST_SCALE, candidate_tasks, integer_prizes, scaled_distances
from classical.ortools_solver import solve_ortools
from models.errors import InputError
from models.problem.checker import check_solution, route_length
from models.problem.generate import generate_instances
from models.problem.instance import Instance


@pytest.mark.parametrize("seed", range(10))
def test_integer_feasible_routes_are_float_feasible(seed):
    """Random routes: integer length <= DIST_SCALE implies float length <= D."""
    rng = np.random.default_rng(seed)
    n = 12
    scale = 10.0 ** rng.integers(-3, 4)
    inst = Instance(rng.random(2) * scale, rng.random((n, 2)) * scale, 1, 1.0)
    for _ in range(200):
        route = rng.permutation(n)[: rng.integers(1, n + 1)].tolist()
        true = route_length(inst.depot, inst.tasks, route)
        # D such that this route sits right at the integer limit or just inside.
        d_max = true * float(rng.uniform(0.999999, 1.001))
        case = Instance(inst.depot, inst.tasks, 1, d_max)
        dist = scaled_distances(case, np.arange(n))
        nodes = [0, *[k + 1 for k in route], 0]
        integer = int(sum(dist[a, b] for a, b in itertools.pairwise(nodes)))
        assert integer >= true * DIST_SCALE / d_max * (1 - 1e-12)  # rounded up
        if integer <= DIST_SCALE:
            assert true <= d_max * (1 + 1e-12)


def test_route_exactly_at_d_is_handled_feasibly():
    """Depot (0, 0), task (1, 0), D = 2: the round trip is exactly 2 = D in floats and
    exactly 2 x 500 000 = DIST_SCALE in integers, so it is visited."""
    inst = Instance(np.zeros(2), np.array([[1.0, 0.0]]), 1, 2.0, name="exact")
    sol = solve_ortools(inst)
    assert sol.routes == ((0,),)
    assert sol.route_lengths == (2.0,)
    assert check_solution(inst, sol).feasible


def test_irrational_route_at_d_is_never_infeasible():
    """Depot (0, 0), tasks (3, 0) and (3, 4), D = 12: the 3-4-5 triangle is exactly 12
    in floats, but its scaled legs 250 000 + 333 333.3 + 416 666.7 round up to
    1 000 001 > DIST_SCALE, so rounding up gives the triangle away: the solver keeps
    one task (either round trip, 6 or 10, fits). Conservative, and still feasible."""
    inst = Instance(np.zeros(2), np.array([[3.0, 0.0], [3.0, 4.0]]), 1, 12.0, name="345")
    sol = solve_ortools(inst)
    assert check_solution(inst, sol).feasible
    assert sol.objective == 1.0


@pytest.mark.parametrize("seed", range(4))
def test_tight_random_instances_pass_the_checker(seed):
    rng = np.random.default_rng(seed)
    inst = Instance(rng.random(2), rng.random((30, 2)), 3, float(rng.uniform(0.3, 1.5)), name="t")
    for sol in (solve_ortools(inst), solve_ortools(inst, gls=True, time_limit=0.1)):
        assert check_solution(inst, sol).feasible
        assert sol.objective > 0


@pytest.mark.parametrize("gls", [False, True])
def test_a_limit_shorter_than_the_first_solution_still_returns_its_routes(gls):
    # 1 ms is less than PATH_CHEAPEST_ARC needs at N = 500 even on a fast machine:
    # a single time-limited solve returned nothing here (the CI failure of a 0.1 s
    # limit on a loaded machine). The limit bounds the improvement, not the heuristic.
    inst = generate_instances(500, 4, 1, seed=3)[0]
    sol = solve_ortools(inst, gls=gls, time_limit=0.001)
    assert check_solution(inst, sol).feasible
    assert sol.objective > 0.5 * solve_ortools(inst).objective


def test_gls_is_named_and_needs_a_time_limit():
    inst = Instance(np.zeros(2), np.array([[0.1, 0.0]]), 1, 1.0)
    assert solve_ortools(inst, gls=True, time_limit=0.05).method == "ortools-gls"
    with pytest.raises(ValueError, match="time limit"):
        solve_ortools(inst, gls=True)


def test_prizes_scale_proportionally_and_dominate_length():
    tasks = np.array([[0.1, 0], [0.2, 0], [5, 5]])
    inst = Instance(np.zeros(2), tasks, 3, 1.0, prizes=np.array([2.0, 0.5, 1.0]))
    cand = candidate_tasks(inst)
    assert cand.tolist() == [0, 1]  # task 2 is out of reach
    p = integer_prizes(inst, cand)
    assert p[1] > inst.n_uavs * DIST_SCALE  # the smallest prize beats any total length
    assert p[0] / p[1] == pytest.approx(4.0, rel=1e-9)


def test_zero_prize_tasks_are_not_offered():
    inst = Instance(np.zeros(2), np.array([[0.1, 0], [0.2, 0]]), 1, 1.0, prizes=np.array([0, 1.0]))
    assert candidate_tasks(inst).tolist() == [1]
    assert solve_ortools(inst).routes == ((1,),)


def test_prizes_spanning_too_wide_a_range_are_an_input_error():
    prizes = np.array([1e-12, 1e12])
    inst = Instance(np.zeros(2), np.array([[0.1, 0], [0.2, 0]]), 1, 1.0, prizes=prizes, name="w")
    with pytest.raises(InputError, match=r"'w'.*prizes"):
        solve_ortools(inst)
