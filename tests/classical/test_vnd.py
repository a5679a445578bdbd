"""VND for single-UAV orienteering: always feasible, locally optimal, never worse than
staying home; and K-means + VND on tiny instances."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from classical.vnd import solve_kmeans_vnd, vnd_route
from models.problem.checker import check_solution, route_length
from models.problem.instance import Instance


def _brute_force(depot, tasks, prizes, d_max) -> float:
    """Best collected prize over every ordered subset (n <= 6)."""
    best = 0.0
    n = len(tasks)
    for r in range(1, n + 1):
        for subset in itertools.combinations(range(n), r):
            gain = float(sum(prizes[k] for k in subset))
            if gain <= best:
                continue
            if any(route_length(depot, tasks, p) <= d_max for p in itertools.permutations(subset)):
                best = gain
    return best


@settings(max_examples=150)
@given(
    seed=st.integers(0, 2**31 - 1),
    n=st.integers(0, 25),
    d_max=st.floats(0.05, 4.0),
    unit=st.booleans(),
)
def test_vnd_route_is_feasible_and_locally_optimal(seed, n, d_max, unit):
    rng = np.random.default_rng(seed)
    depot, tasks = rng.random(2), rng.random((n, 2))
    prizes = np.ones(n) if unit else rng.integers(0, 4, n).astype(float)
    route = vnd_route(depot, tasks, prizes, d_max)
    assert len(set(route)) == len(route)
    assert all(0 <= k < n for k in route)
    length = route_length(depot, tasks, route)
    assert length <= d_max  # strictly within D: the checker's slack is never needed
    assert all(prizes[k] > 0 for k in route)
    # Insertion optimum: no positive-prize unvisited task fits anywhere.
    tour = [None, *route, None]

    def xy(node):
        return depot if node is None else tasks[node]

    for u in set(range(n)) - set(route):
        if prizes[u] <= 0:
            continue
        extra = min(
            math.dist(xy(a), tasks[u]) + math.dist(tasks[u], xy(b)) - math.dist(xy(a), xy(b))
            for a, b in itertools.pairwise(tour)
        )
        assert length + extra > d_max - 1e-9
    # 2-opt optimum: no segment reversal shortens the tour.
    for i in range(len(route)):
        for j in range(i + 2, len(route) + 1):
            new = route[:i] + route[i:j][::-1] + route[j:]
            assert route_length(depot, tasks, new) >= length - 1e-9


@pytest.mark.parametrize("seed", range(30))
def test_vnd_never_worse_than_empty_and_not_better_than_optimum(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(0, 7))
    depot, tasks = rng.random(2), rng.random((n, 2))
    prizes = rng.integers(1, 4, n).astype(float)
    d_max = float(rng.uniform(0.2, 3.0))
    route = vnd_route(depot, tasks, prizes, d_max)
    got = float(prizes[route].sum()) if route else 0.0
    best = _brute_force(depot, tasks, prizes, d_max)
    reachable = [k for k in range(n) if 2 * math.dist(depot, tasks[k]) <= d_max]
    assert got <= best
    # Never worse than the empty route; with a reachable task it visits at least one.
    assert got >= 0
    if reachable:
        assert got >= min(prizes[k] for k in reachable)


def test_vnd_finds_the_brute_force_optimum_on_most_tiny_instances():
    """VND is a heuristic, but on 6-task instances it should rarely miss the optimum."""
    hits = 0
    for seed in range(40):
        rng = np.random.default_rng(1000 + seed)
        depot, tasks = rng.random(2), rng.random((6, 2))
        d_max = float(rng.uniform(0.5, 2.5))
        route = vnd_route(depot, tasks, np.ones(6), d_max)
        hits += len(route) == _brute_force(depot, tasks, np.ones(6), d_max)
    assert hits >= 36


def test_two_opt_untangles_a_crossed_square():
    """Depot at the centre, tasks on the corners (+-0.5, +-0.5) of the unit square.

    Visiting the corners in cyclic order costs 0.7071 + 1 + 1 + 1 + 0.7071 = 4.4142;
    a crossing order costs 0.7071 + 1.4142 + 1 + 1.4142 + 0.7071 = 5.2426. With
    D = 4.5 all four fit only in cyclic order, and the list order given is crossing.
    """
    corners = np.array([[0.5, 0.5], [-0.5, -0.5], [0.5, -0.5], [-0.5, 0.5]])
    route = vnd_route(np.zeros(2), corners, np.ones(4), 4.5)
    assert sorted(route) == [0, 1, 2, 3]
    assert route_length(np.zeros(2), corners, route) == pytest.approx(2 * 0.5**0.5 + 3)


def test_zero_prize_and_on_depot_tasks():
    depot = np.array([0.3, 0.3])
    tasks = np.array([[0.3, 0.3], [0.3, 0.3], [0.31, 0.3]])
    assert sorted(vnd_route(depot, tasks, np.array([1.0, 1.0, 0.0]), 1.0)) == [0, 1]
    assert vnd_route(depot, np.zeros((0, 2)), np.zeros(0), 1.0) == []


@pytest.mark.parametrize("seed", range(6))
def test_kmeans_vnd_solutions_pass_the_checker(seed):
    rng = np.random.default_rng(seed)
    n, v = int(rng.integers(0, 40)), int(rng.integers(1, 5))
    inst = Instance(rng.random(2), rng.random((n, 2)), v, float(rng.uniform(0.2, 3.0)), name="r")
    sol = solve_kmeans_vnd(inst, seed=seed)
    assert check_solution(inst, sol).feasible
    assert len(sol.routes) == v
    again = solve_kmeans_vnd(inst, seed=seed)
    assert again.routes == sol.routes  # deterministic per seed
