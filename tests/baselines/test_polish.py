"""Polish: 2-opt/or-opt per route, then insertion of unvisited tasks; never worse."""

from __future__ import annotations

import contextlib
import io
import math
from pathlib import Path

import numpy as np
import pytest

from baselines.common import make_solution
from baselines.polish import polish
from models.problem.checker import check_solution, route_length
from models.problem.instance import Instance
from models.problem.io import load_instances, load_solutions, save_instances
from pipeline.cli import main

#: depot O=(0,0); A=(0,1), B=(1,1), C=(1,0) on the unit square; E=(-0.3,0.5) left of OA;
#: F far away.
O_ = (0.0, 0.0)
A, B, C, E, F = 0, 1, 2, 3, 4
SQUARE = Instance(
    depot=np.array(O_),
    tasks=np.array([[0.0, 1.0], [1.0, 1.0], [1.0, 0.0], [-0.3, 0.5], [10.0, 10.0]]),
    n_uavs=1,
    max_distance=5.0,
    name="square",
)


def _run(argv: list[str]) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(argv)
    return code, out.getvalue(), err.getvalue()


def test_two_opt_uncrosses_the_route_and_then_the_unvisited_task_fits():
    # O -> B -> A -> C -> O crosses itself at (0.5, 0.5): sqrt2 + 1 + sqrt2 + 1.
    crossed = make_solution(SQUARE, [[B, A, C]], "hand", 0.25)
    assert crossed.route_lengths[0] == pytest.approx(2 + 2 * math.sqrt(2))  # 4.83 <= D = 5
    # As given, E fits nowhere: the cheapest insertion (into O-B or A-C) costs
    # sqrt(.34) + sqrt(1.94) - sqrt2 = 0.562 > the slack 5 - 4.83 = 0.172.
    inserted = [[*[B, A, C][:p], E, *[B, A, C][p:]] for p in range(4)]
    assert all(route_length(SQUARE.depot, SQUARE.tasks, r) > 5.0 for r in inserted)
    polished = polish(SQUARE, crossed, time_limit=None)
    # Uncrossed, the square has length 4 and E enters edge O-A for 2 sqrt(.34) - 1 = 0.166.
    route = list(polished.routes[0])
    assert route in ([E, A, B, C], [C, B, A, E])
    assert polished.route_lengths[0] == pytest.approx(3 + 2 * math.sqrt(0.34))
    assert polished.objective == 4.0  # F (14 away) never fits
    assert polished.method == "hand+polish"
    assert polished.time_s >= 0.25
    assert check_solution(SQUARE, polished).feasible


def test_an_idle_uav_takes_tasks_and_an_optimal_solution_is_unchanged():
    two = Instance(SQUARE.depot, SQUARE.tasks[:3], n_uavs=2, max_distance=4.0)
    polished = polish(two, make_solution(two, [[A, B, C]], "hand", 0.0), None)
    assert polished.routes == ((A, B, C), ())  # the square is optimal and full
    short = Instance(SQUARE.depot, SQUARE.tasks[:3], n_uavs=2, max_distance=2.5)
    grown = polish(short, make_solution(short, [[A]], "hand", 0.0), None)
    # With A, UAV 0 (length 2) would fly 2 + sqrt2 = 3.41 > 2.5 for B or for C; alone
    # B costs 2 sqrt2 = 2.83 > 2.5, C costs 2: only C fits, on the idle UAV 1.
    assert grown.routes == ((A,), (C,))
    assert grown.objective == 2.0


def test_an_infeasible_input_is_refused():
    too_long = make_solution(SQUARE, [[F]], "hand", 0.0)
    with pytest.raises(ValueError, match="fails the check"):
        polish(SQUARE, too_long)


def _random_solution(inst: Instance, rng: np.random.Generator) -> list[list[int]]:
    """Tasks in random order appended to random UAVs while the route stays <= D:
    feasible, and usually crossed, so 2-opt has work."""
    routes: list[list[int]] = [[] for _ in range(inst.n_uavs)]
    for task in rng.permutation(inst.n_tasks):
        v = int(rng.integers(inst.n_uavs))
        trial = [*routes[v], int(task)]
        if route_length(inst.depot, inst.tasks, trial) <= inst.max_distance:
            routes[v] = trial
    return routes


@pytest.mark.parametrize("seed", range(25))
def test_polish_never_loses_and_stays_feasible(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(0, 40))
    inst = Instance(
        rng.random(2),
        rng.random((n, 2)),
        int(rng.integers(1, 4)),
        float(rng.uniform(0.5, 3.0)),
        prizes=rng.random(n) + 0.1 if seed % 3 == 0 else np.zeros(0),
        name=f"r{seed}",
    )
    before = make_solution(inst, _random_solution(inst, rng), "random", 0.0)
    after = polish(inst, before, time_limit=None)
    result = check_solution(inst, after)
    assert result.feasible, result.errors
    assert after.objective >= before.objective
    assert all(length <= inst.max_distance for length in result.route_lengths)
    assert {t for r in before.routes for t in r} <= {t for r in after.routes for t in r}
    assert len(after.routes) == inst.n_uavs
    # The result is a fixed point: polishing again changes nothing.
    assert polish(inst, after, time_limit=None).routes == after.routes


def test_a_spent_time_limit_returns_a_feasible_solution_no_worse():
    rng = np.random.default_rng(7)
    inst = Instance(rng.random(2), rng.random((60, 2)), 3, 2.0)
    before = make_solution(inst, _random_solution(inst, rng), "random", 0.0)
    after = polish(inst, before, time_limit=1e-9)
    assert check_solution(inst, after).feasible
    assert after.objective >= before.objective


def test_solve_with_polish_end_to_end(tmp_path: Path):
    inst_file = tmp_path / "inst.json"
    generate = ["generate", "--tasks", "20", "--uavs", "2", "--count", "2", "--seed", "5"]
    code, _, err = _run([*generate, "--out", str(inst_file)])
    assert code == 0, err
    plain, polished = tmp_path / "plain.json", tmp_path / "polished.json"
    base = ["solve", str(inst_file), "--method", "kmeans-vnd", "--seed", "1"]
    assert _run([*base, "--out", str(plain)])[0] == 0
    code, stdout, err = _run([*base, "--polish", "--out", str(polished)])
    assert code == 0, err
    assert "kmeans-vnd+polish" in stdout
    assert _run(["check", str(inst_file), str(polished)])[0] == 0
    for a, b in zip(load_solutions(plain), load_solutions(polished), strict=True):
        assert b.method == "kmeans-vnd+polish"
        assert b.objective >= a.objective
    # A bad cap is a usage error (exit 2), not a traceback.
    code, _, err = _run([*base, "--polish", "--polish-time-limit", "0", "--out", str(polished)])
    assert code == 2
    assert "--polish-time-limit" in err


def test_polish_keeps_task_ids_echo(tmp_path: Path):
    inst = Instance(
        SQUARE.depot, SQUARE.tasks, 1, 5.0, name="ids", task_ids=("a", "b", "c", "e", "f")
    )
    save_instances(tmp_path / "i.json", [inst])
    out = tmp_path / "s.json"
    solve = ["solve", str(tmp_path / "i.json"), "--method", "kmeans-vnd", "--polish"]
    code, _, err = _run([*solve, "--out", str(out)])
    assert code == 0, err
    (sol,) = load_solutions(out)
    (loaded,) = load_instances(tmp_path / "i.json")
    assert sol.route_task_ids == tuple(tuple("abcef"[k] for k in r) for r in sol.routes)
    assert check_solution(loaded, sol).feasible
