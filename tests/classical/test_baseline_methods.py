"""Every baseline method on hand-worked and tiny instances, judged by the checker.

Methods: ``ortools`` (plain descent and GLS), ``pyvrp``, ``kmeans-vnd`` and
``kmeans-am`` (with a tiny *untrained* lower model, so only feasibility and bounds
are asserted for it).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest
import torch

from classical.kmeans_am import solve_kmeans_am
from classical.ortools_solver import solve_ortools
from classical.pyvrp_solver import solve_pyvrp
from classical.vnd import solve_kmeans_vnd
from models.lower.attention_model import AttentionModel, LowerModelConfig
from models.problem.checker import check_all
from models.problem.instance import Instance, Solution

torch.manual_seed(0)
_TINY_AM = AttentionModel(LowerModelConfig(embed_dim=16, n_heads=2, n_layers=1, ff_hidden=32))

Method = Callable[[list[Instance]], list[Solution]]

METHODS: dict[str, Method] = {
    "ortools": lambda insts: [solve_ortools(i) for i in insts],
    "ortools-gls": lambda insts: [solve_ortools(i, gls=True, time_limit=0.1) for i in insts],
    "pyvrp": lambda insts: [solve_pyvrp(i, time_limit=0.2, seed=1) for i in insts],
    "kmeans-vnd": lambda insts: [solve_kmeans_vnd(i, seed=0) for i in insts],
    "kmeans-am": lambda insts: solve_kmeans_am(_TINY_AM, insts),
}
#: Methods expected to find the optimum of the hand-worked cases.
EXACT_ON_TINY = {"ortools", "ortools-gls", "pyvrp", "kmeans-vnd"}


def _solve_checked(method: str, insts: list[Instance]) -> list[Solution]:
    sols = METHODS[method](insts)
    results = check_all(insts, sols)
    assert all(r.feasible for r in results), [r.errors for r in results if not r.feasible]
    for inst, sol in zip(insts, sols, strict=True):
        assert len(sol.routes) == inst.n_uavs
        assert sol.time_s >= 0
        assert sol.name == inst.name
    return sols


def _three_tasks() -> Instance:
    """Depot (0, 0); tasks a = (1, 0), b = (0, 1), c = (-3, 0); V = 1, D = 4.

    a and b together: 1 + sqrt(2) + 1 = 3.414 <= 4. c alone needs 3 + 3 = 6 > 4, so
    it is never visited. The optimum is {a, b}: objective 2, length 3.414.
    """
    return Instance(np.zeros(2), np.array([[1.0, 0], [0, 1], [-3, 0]]), 1, 4.0, name="three")


def _line_two_uavs() -> Instance:
    """Depot (0, 0); tasks (1, 0), (2, 0), (-1, 0), (-2, 0); V = 2, D = 4.

    Each UAV flies out to +-2 and back along the axis, exactly 1 + 1 + 2 = 4 = D
    (exact in floats and in the scaled integers, 4 x 250 000 = 10^6), visiting the
    two tasks on its side. The optimum is all 4; one UAV cannot reach both sides
    (2 + 4 + 2 = 8 > 4).
    """
    tasks = np.array([[1.0, 0], [2, 0], [-1, 0], [-2, 0]])
    return Instance(np.zeros(2), tasks, 2, 4.0, name="line")


HAND_CASES = [(_three_tasks, 2.0, [{0, 1}]), (_line_two_uavs, 4.0, [{0, 1}, {2, 3}])]


@pytest.mark.parametrize("method", sorted(METHODS))
@pytest.mark.parametrize(("make", "optimum", "route_sets"), HAND_CASES, ids=["three", "line"])
def test_hand_worked_optimum(method, make, optimum, route_sets):
    inst = make()
    (sol,) = _solve_checked(method, [inst])
    assert sol.objective <= optimum
    if method in EXACT_ON_TINY:
        assert sol.objective == optimum
        assert sorted(map(set, filter(None, sol.routes)), key=min) == route_sets


def _unreachable() -> Instance:
    """Depot (0, 0), V = 2, D = 2: tasks 0 = (0.5, 0) and 1 = (0, 0.5) are reachable
    (together 0.5 + 0.7071 + 0.5 = 1.707 <= 2); tasks 2 = (1.01, 0), 3 = (-3, 3) and
    4 = (0, -1.2) lie farther than D/2 = 1 from the depot, so no route can visit them.
    The optimum is 2."""
    tasks = np.array([[0.5, 0], [0, 0.5], [1.01, 0], [-3, 3], [0, -1.2]])
    return Instance(np.zeros(2), tasks, 2, 2.0, name="unreachable")


@pytest.mark.parametrize("method", sorted(METHODS))
def test_unreachable_tasks_are_never_visited(method):
    inst = _unreachable()
    (sol,) = _solve_checked(method, [inst])
    visited = {k for r in sol.routes for k in r}
    assert visited.isdisjoint({2, 3, 4})
    assert sol.objective <= 2.0
    if method in EXACT_ON_TINY:
        assert visited == {0, 1}


def _prize_choice(far_prize: float) -> Instance:
    """Depot (0, 0), V = 1, D = 4: the far task 0 = (1.9, 0) alone costs 3.8; the two
    near tasks 1 = (0, 0.9), 2 = (0, -0.9) together cost 0.9 + 1.8 + 0.9 = 3.6; the far
    task with either near one costs at least 0.9 + 2.102 + 1.9 = 4.90 > 4. So the
    choice is {0} (prize 5) or {1, 2} (prize 2): the far task wins at prize 5, the
    pair wins with unit prizes."""
    tasks = np.array([[1.9, 0], [0, 0.9], [0, -0.9]])
    return Instance(np.zeros(2), tasks, 1, 4.0, prizes=np.array([far_prize, 1, 1]), name="p")


@pytest.mark.parametrize("method", sorted(METHODS))
def test_non_unit_prizes_are_respected(method):
    high, unit = _solve_checked(method, [_prize_choice(5.0), _prize_choice(1.0)])
    assert high.objective <= 5.0
    assert unit.objective <= 2.0
    if method in EXACT_ON_TINY:
        assert high.routes == ((0,),)
        assert high.objective == 5.0
        assert set(unit.routes[0]) == {1, 2}


def _tiny_instances(seed: int) -> list[Instance]:
    rng = np.random.default_rng(seed)
    depot = rng.random(2)
    out = [
        Instance(
            rng.random(2), rng.random((int(n), 2)), int(v), float(rng.uniform(0.2, 3)), name=f"r{i}"
        )
        for i, (n, v) in enumerate(zip(rng.integers(1, 25, 3), rng.integers(1, 4, 3), strict=True))
    ]
    out += [
        Instance(depot, np.zeros((0, 2)), 3, 2.0, name="empty"),
        Instance(depot * 9000, rng.random((12, 2)) * 9000, 2, 12000.0, name="metres"),
        Instance(depot, np.repeat(depot[None], 4, 0), 2, 2.0, name="on-depot"),
        Instance(depot, rng.random((3, 2)), 5, 2.0, name="more-uavs-than-tasks"),
        Instance(depot, rng.random((10, 2)), 2, 1.5, prizes=rng.random(10) * 4, name="prizes"),
        Instance(depot, rng.random((4, 2)), 2, 2.0, prizes=np.zeros(4), name="zero-prizes"),
    ]
    return out


@pytest.mark.parametrize("method", sorted(METHODS))
def test_tiny_instances_pass_the_checker(method):
    insts = _tiny_instances(7)
    sols = _solve_checked(method, insts)
    by = {s.name: s for s in sols}
    assert by["empty"].objective == 0.0
    assert by["zero-prizes"].objective == 0.0
    assert by["on-depot"].objective <= 4.0
    if method in EXACT_ON_TINY:
        assert by["on-depot"].objective == 4.0  # free to visit
        assert by["more-uavs-than-tasks"].objective == 3.0  # one task each, all reachable
