"""The reference checker on hand-worked instances and as properties over random ones."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from models.errors import InputError
from models.problem.checker import (
    CheckResult,
    check_all,
    check_solution,
    evaluate_routes,
    length_limit,
    route_length,
)
from models.problem.instance import Instance, Solution

# Depot (0,0), tasks (3,4) and (3,-4): 3-4-5 triangles, so every length is exact.
#   [0]    : 5 + 5          = 10
#   [0, 1] : 5 + 8 + 5      = 18
DEPOT = (0.0, 0.0)
TASKS = ((3.0, 4.0), (3.0, -4.0))


def tri(max_distance: float = 18.0, n_uavs: int = 2, prizes=None, name: str = "tri") -> Instance:
    return Instance(
        depot=np.array(DEPOT),
        tasks=np.array(TASKS),
        n_uavs=n_uavs,
        max_distance=max_distance,
        prizes=np.zeros(0) if prizes is None else np.array(prizes, dtype=float),
        name=name,
    )


def sol(routes, objective: float, lengths=None, name: str = "tri") -> Solution:
    routes = tuple(tuple(r) for r in routes)
    if lengths is None:  # the true lengths, so only what a test breaks is wrong
        lengths = tuple(route_length(DEPOT, TASKS, r) for r in routes)
    return Solution(name, "hand", routes, objective, tuple(lengths))


# ---------------------------------------------------------------- route_length


def test_route_length_hand_worked() -> None:
    assert route_length(DEPOT, TASKS, [0, 1]) == 18.0
    assert route_length(DEPOT, TASKS, [1, 0]) == 18.0
    assert route_length(DEPOT, TASKS, [0]) == 10.0
    assert route_length(DEPOT, TASKS, []) == 0.0


def test_route_length_rejects_negative_and_large_indices() -> None:
    # -1 must not silently mean "the last task", as numpy indexing would.
    with pytest.raises(IndexError, match="-1"):
        route_length(DEPOT, TASKS, [-1])
    with pytest.raises(IndexError, match="2"):
        route_length(DEPOT, TASKS, [0, 2])


# ---------------------------------------------------------------- check_solution


def test_route_of_length_18_is_infeasible_under_17_9() -> None:
    result = check_solution(tri(17.9), sol([[0, 1]], 2.0))
    assert not result.feasible
    assert result.route_lengths == (18.0,)
    assert result.objective == 2.0
    (error,) = result.errors
    assert "UAV 0" in error
    assert "length 18 " in error
    assert "17.9" in error


def test_route_of_length_18_is_feasible_under_18() -> None:
    result = check_solution(tri(18.0), sol([[0, 1], []], 2.0))
    assert result == CheckResult("tri", 2.0, (18.0, 0.0), ())
    assert result.feasible


def test_length_tolerance_is_relative_to_d() -> None:
    # 18 <= D + 1e-6 * D  <=>  D >= 18 / (1 + 1e-6) ~= 18 - 1.8e-5.
    assert length_limit(18.0) == pytest.approx(18.0 + 18e-6)
    assert length_limit(0.5) == pytest.approx(0.5 + 1e-6)  # max(1, D) floor
    assert check_solution(tri(18.0 - 1.0e-5), sol([[0, 1]], 2.0)).feasible
    assert not check_solution(tri(18.0 - 2.0e-5), sol([[0, 1]], 2.0)).feasible


def test_out_of_range_index_names_route_and_index() -> None:
    result = check_solution(tri(), sol([[0], [1, 2]], 2.0, lengths=(10.0, 0.0)))
    (error,) = result.errors
    assert "UAV 1" in error
    assert "task index 2" in error
    assert "out of range" in error
    assert result.objective == 2.0  # valid visits still count
    assert result.route_lengths[0] == 10.0
    assert math.isnan(result.route_lengths[1])


def test_negative_index_is_out_of_range() -> None:
    result = check_solution(tri(), sol([[-1]], 0.0, lengths=(0.0,)))
    (error,) = result.errors
    assert "task index -1" in error
    assert "out of range" in error
    assert result.objective == 0.0


def test_index_into_instance_without_tasks() -> None:
    empty = Instance(np.zeros(2), np.zeros((0, 2)), 1, 1.0, name="tri")
    result = check_solution(empty, sol([[0]], 0.0, lengths=(0.0,)))
    (error,) = result.errors
    assert "no tasks" in error


def test_non_integer_item_is_reported() -> None:
    bad = Solution("tri", "hand", ((0.5,),), 0.0, (0.0,))  # type: ignore[arg-type]
    (error,) = check_solution(tri(), bad).errors
    assert "not a task index" in error


def test_task_visited_twice_within_a_route() -> None:
    # 5 + 0 + 5 = 10: the repeat leg is free, but the repeat is still an error.
    result = check_solution(tri(), sol([[0, 0]], 1.0))
    (error,) = result.errors
    assert "UAV 0" in error
    assert "task 0 visited twice" in error
    assert "positions 0 and 1" in error
    assert result.objective == 1.0  # counted once
    assert result.route_lengths == (10.0,)


def test_task_visited_twice_across_routes_names_both() -> None:
    result = check_solution(tri(), sol([[0], [1, 0]], 2.0))
    (error,) = result.errors
    assert "task 0 visited twice" in error
    assert "UAV 0" in error
    assert "UAV 1" in error


def test_more_routes_than_uavs() -> None:
    result = check_solution(tri(n_uavs=1), sol([[0], [1]], 2.0))
    (error,) = result.errors
    assert "2 routes" in error
    assert "1 UAVs" in error


def test_fewer_routes_than_uavs_is_fine() -> None:
    assert check_solution(tri(n_uavs=2), sol([[1]], 1.0)).feasible
    assert check_solution(tri(n_uavs=2), sol([], 0.0)).feasible


def test_misreported_objective() -> None:
    (error,) = check_solution(tri(), sol([[0]], 2.0)).errors
    assert "reported objective 2" in error
    assert "recomputed 1" in error
    # Within 1e-6 * max(1, |obj|) is fine; beyond it is not.
    assert check_solution(tri(), sol([[0]], 1.0 + 5e-7)).feasible
    assert not check_solution(tri(), sol([[0]], 1.0 + 2e-6)).feasible
    assert not check_solution(tri(), sol([[0]], math.nan)).feasible


def test_misreported_route_lengths() -> None:
    (error,) = check_solution(tri(), sol([[0], [1]], 2.0, lengths=(10.0, 9.0))).errors
    assert "UAV 1" in error
    assert "reported length 9" in error
    (error,) = check_solution(tri(), sol([[0], [1]], 2.0, lengths=(10.0,))).errors
    assert "1 route lengths for 2 routes" in error


def test_objective_uses_prizes() -> None:
    inst = tri(prizes=[2.5, 4.0])
    assert check_solution(inst, sol([[1]], 4.0)).objective == 4.0
    assert check_solution(inst, sol([[1], [0]], 6.5)).feasible


def test_name_mismatch_is_a_reported_error() -> None:
    result = check_solution(tri(name="a"), sol([[0]], 1.0, name="b"))
    (error,) = result.errors
    assert "'b'" in error
    assert "'a'" in error
    # Either name empty: nothing to compare.
    assert check_solution(tri(name=""), sol([[0]], 1.0, name="b")).feasible
    assert check_solution(tri(name="a"), sol([[0]], 1.0, name="")).feasible


def test_several_problems_are_all_reported() -> None:
    result = check_solution(tri(17.9, n_uavs=1), sol([[0, 1], [0]], 5.0))
    assert len(result.errors) == 4  # too many routes, repeat, too long, objective
    assert result.objective == 2.0


def test_check_all_count_mismatch_names_both_counts() -> None:
    with pytest.raises(InputError, match=r"2 instances but 1 solutions"):
        check_all([tri(), tri()], [sol([[0]], 1.0)])
    results = check_all([tri(), tri(17.9)], [sol([[0, 1]], 2.0), sol([[0, 1]], 2.0)])
    assert [r.feasible for r in results] == [True, False]


def test_evaluate_routes_never_raises() -> None:
    objective, lengths = evaluate_routes(tri(), [[0, 5], [1], [1, -3]])
    assert objective == 2.0
    assert math.isnan(lengths[0])
    assert lengths[1] == 10.0
    assert math.isnan(lengths[2])
    assert evaluate_routes(tri(), []) == (0.0, ())


# ---------------------------------------------------------------- properties


@st.composite
def instance_and_routes(draw: st.DrawFn) -> tuple[Instance, list[list[int]]]:
    """A random instance and routes visiting a random subset of tasks at most once.

    D is set just above the longest route, so the routes are feasible.
    """
    n = draw(st.integers(0, 12))
    v = draw(st.integers(1, 4))
    coord = st.floats(-1e3, 1e3, allow_nan=False)
    pts = draw(st.lists(st.tuples(coord, coord), min_size=n + 1, max_size=n + 1))
    prizes = draw(st.lists(st.floats(0, 100, allow_nan=False), min_size=n, max_size=n))
    order = draw(st.permutations(range(n)))
    visited = order[: draw(st.integers(0, n))]
    owner = draw(st.lists(st.integers(0, v - 1), min_size=len(visited), max_size=len(visited)))
    routes: list[list[int]] = [[] for _ in range(v)]
    for task, uav in zip(visited, owner, strict=True):
        routes[uav].append(task)
    depot, tasks = np.array(pts[0]), np.array(pts[1:]).reshape(n, 2)
    longest = max(route_length(depot, tasks, r) for r in routes)
    inst = Instance(depot, tasks, v, longest + 1.0, np.array(prizes), name="h")
    return inst, routes


def _solution(inst: Instance, routes: list[list[int]]) -> Solution:
    objective, lengths = evaluate_routes(inst, routes)
    return Solution(inst.name, "prop", tuple(map(tuple, routes)), objective, lengths)


@settings(max_examples=150)
@given(instance_and_routes())
def test_property_objective_is_sum_of_visited_prizes(
    case: tuple[Instance, list[list[int]]],
) -> None:
    inst, routes = case
    result = check_solution(inst, _solution(inst, routes))
    assert result.feasible, result.errors
    visited = [t for r in routes for t in r]
    assert result.objective == pytest.approx(float(np.sum(inst.prizes[visited])))
    # The total is the sum over routes.
    per_route = [math.fsum(inst.prizes[r]) for r in routes]
    assert result.objective == pytest.approx(math.fsum(per_route))


@settings(max_examples=100)
@given(instance_and_routes(), st.randoms(use_true_random=False))
def test_property_permuting_a_route_keeps_objective(
    case: tuple[Instance, list[list[int]]], rnd: object
) -> None:
    inst, routes = case
    shuffled = [list(r) for r in routes]
    for r in shuffled:
        rnd.shuffle(r)  # type: ignore[attr-defined]
    a = check_solution(inst, _solution(inst, routes))
    b = check_solution(inst, _solution(inst, shuffled))
    assert a.objective == b.objective  # exact: fsum over sorted indices
    # Reversal flies the same legs backwards.
    reversed_lengths = evaluate_routes(inst, [r[::-1] for r in routes])[1]
    assert reversed_lengths == pytest.approx(a.route_lengths, rel=1e-12, abs=1e-9)


@settings(max_examples=100)
@given(instance_and_routes())
def test_property_route_length_matches_vectorised_numpy(
    case: tuple[Instance, list[list[int]]],
) -> None:
    inst, routes = case
    for r in routes:
        path = np.vstack([inst.depot, inst.tasks[r], inst.depot])  # [len(r) + 2, 2]
        expected = float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum())
        assert route_length(inst.depot, inst.tasks, r) == pytest.approx(expected, abs=1e-9)
        # No route is shorter than the out-and-back to its farthest task.
        if r:
            far = float(np.max(np.linalg.norm(inst.tasks[r] - inst.depot, axis=1)))
            assert route_length(inst.depot, inst.tasks, r) >= 2 * far - 1e-9


@settings(max_examples=100)
@given(instance_and_routes(), st.data())
def test_property_repeating_any_visit_is_caught(
    case: tuple[Instance, list[list[int]]], data: st.DataObject
) -> None:
    inst, routes = case
    visited = [t for r in routes for t in r]
    if not visited:
        return
    task = data.draw(st.sampled_from(visited))
    uav = data.draw(st.integers(0, inst.n_uavs - 1))
    routes[uav] = [*routes[uav], task]
    inst = Instance(inst.depot, inst.tasks, inst.n_uavs, 1e9, inst.prizes, inst.name)
    result = check_solution(inst, _solution(inst, routes))
    assert any(f"task {task} visited twice" in e for e in result.errors)
