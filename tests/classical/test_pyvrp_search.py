"""PyVRP as a search behind any method: ``refine_pyvrp``, ``pyvrp_local_search``, the
problem build, and ``dldrl solve --refine pyvrp`` / ``--polish`` end to end.

The real PyVRP runs every time; the hand-worked instance is the three-task one of
``test_milp.py`` (V = 2, D = 4): the optimum is {a, b} and {c}, 3 tasks.
"""

from __future__ import annotations

import time

import numpy as np
import pytest
from testkit import run_cli

from classical.common import DIST_SCALE, make_solution, scaled_distances
from classical.pyvrp_solver import (
    LOCAL_SEARCH_SUFFIX,
    problem_data,
    pyvrp_local_search,
    refine_pyvrp,
    refine_suffix,
    solve_pyvrp,
)
from classical.vnd import solve_kmeans_vnd
from models.problem.checker import check_all, check_solution
from models.problem.generate import generate_instances
from models.problem.instance import Instance
from models.problem.io import load_instances, load_solutions, save_instances


def _three_tasks() -> Instance:
    tasks = np.array([[1.0, 0.0], [1.0, 1.0], [-1.5, 0.0]])
    return Instance(np.zeros(2), tasks, 2, 4.0, name="three")


def test_scaled_distances_are_the_rounded_up_scaled_lengths():
    (inst,) = generate_instances(40, 3, 1, 9)
    ids = np.arange(0, 40, 3)
    got = scaled_distances(inst, ids)
    points = np.vstack([inst.depot[None], inst.tasks[ids]])
    for i in range(len(points)):
        for j in range(len(points)):
            expect = (
                0
                if i == j
                else np.ceil(np.hypot(*(points[i] - points[j])) * DIST_SCALE / inst.max_distance)
            )
            assert got[i, j] == expect


def test_problem_data_maps_clients_to_tasks():
    inst = _three_tasks()
    problem = problem_data(inst)
    assert problem.cand.tolist() == [0, 1, 2]
    assert problem.data.num_clients == 3
    assert problem.data.num_vehicles == 2
    assert problem.fleet == ((0, 1),)  # one range: one vehicle type of both UAVs


@pytest.mark.parametrize("improve", ["refine", "local-search"])
def test_a_poor_start_reaches_the_hand_worked_optimum(improve):
    inst = _three_tasks()
    start = make_solution(inst, [[2]], "hand", 0.25)  # only c: 1 task of 3
    if improve == "refine":
        found = refine_pyvrp(inst, start, time_limit=0.2, seed=1)
        assert found.method == "hand" + refine_suffix(0.2) == "hand → PyVRP 0.2 s"
    else:
        found = pyvrp_local_search(inst, start)
        assert found.method == "hand" + LOCAL_SEARCH_SUFFIX
    assert check_solution(inst, found).feasible
    assert found.objective == 3.0
    assert sorted(map(set, filter(None, found.routes)), key=min) == [{0, 1}, {2}]
    assert found.time_s > start.time_s  # the start's time plus the search's


def test_an_optimal_start_is_kept_whole():
    inst = _three_tasks()
    start = make_solution(inst, [[0, 1], [2]], "hand", 0.0)
    found = refine_pyvrp(inst, start, time_limit=0.1)
    assert found.objective == 3.0
    assert check_solution(inst, found).feasible


def test_a_start_without_clients_is_returned():
    inst = Instance(np.zeros(2), np.array([[5.0, 0.0]]), 1, 2.0, name="far")
    start = make_solution(inst, [], "hand", 0.0)
    found = refine_pyvrp(inst, start, time_limit=0.1)
    assert found.objective == 0.0
    assert found.routes == ((),)


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_refine_never_loses_a_task_and_passes_the_checker(seed):
    (inst,) = generate_instances(60, 3, 1, seed)
    start = solve_kmeans_vnd(inst, seed=seed)
    for found in (
        refine_pyvrp(inst, start, time_limit=0.05, seed=seed),
        pyvrp_local_search(inst, start, seed=seed),
    ):
        result = check_solution(inst, found)
        assert result.feasible, result.errors
        assert found.objective == result.objective >= start.objective


def test_cold_solve_counts_its_whole_time():
    (inst,) = generate_instances(50, 2, 1, 5)
    t0 = time.perf_counter()
    sol = solve_pyvrp(inst, time_limit=0.1)
    elapsed = time.perf_counter() - t0
    assert check_solution(inst, sol).feasible
    # The limit is wall time with the set-up included: the search runs until it is
    # spent, and the time reported is that of the call, never more (no speed bound:
    # an iteration may overrun the limit on a slow machine).
    assert 0.1 <= sol.time_s <= elapsed


@pytest.mark.parametrize(
    ("extra", "suffix"),
    [
        (["--refine", "pyvrp", "--refine-time", "0.1"], " → PyVRP 0.1 s"),
        (["--polish"], " + PyVRP LS"),
        (["--polish", "--refine", "pyvrp", "--refine-time", "0.1"], " + PyVRP LS → PyVRP 0.1 s"),
    ],
)
def test_cli_search_after_a_method_then_check(tmp_path, extra, suffix):
    insts = generate_instances(30, 2, 3, 8)
    inst_file, plain, searched = tmp_path / "i.json", tmp_path / "a.json", tmp_path / "b.json"
    save_instances(inst_file, insts)
    base = ["solve", str(inst_file), "--method", "kmeans-vnd", "--seed", "2"]
    assert run_cli([*base, "--out", str(plain)])[0] == 0
    code, stdout, err = run_cli([*base, *extra, "--out", str(searched)])
    assert code == 0, err
    assert "solved 3 instances" in stdout
    after = load_solutions(searched)
    assert all(r.feasible for r in check_all(load_instances(inst_file), after))
    assert {s.method for s in after} == {"kmeans-vnd" + suffix}
    before = load_solutions(plain)
    assert all(a.objective >= b.objective for a, b in zip(after, before, strict=True))
    code, _, err = run_cli(["check", str(inst_file), str(searched)])
    assert code == 0, err


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--refine", "ortools"], "invalid choice: 'ortools'"),
        (["--refine", "pyvrp", "--refine-time", "0"], "must be finite and > 0"),
        (["--precision", "fp16"], "invalid choice: 'fp16'"),
        (["--augment", "8"], "augment applies to am, dl-drl, dl-drl-i, not kmeans-vnd"),
    ],
)
def test_cli_bad_search_options_are_clean_errors(tmp_path, extra, message):
    inst_file = tmp_path / "i.json"
    save_instances(inst_file, generate_instances(5, 2, 1, 0))
    out = tmp_path / "o.json"
    code, _, err = run_cli(
        ["solve", str(inst_file), "--method", "kmeans-vnd", *extra, "--out", str(out)]
    )
    assert code == 2
    assert message in err
    assert "Traceback" not in err
    assert not out.exists()
