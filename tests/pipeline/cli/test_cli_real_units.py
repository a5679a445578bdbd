"""``dldrl solve`` on an instance in metres with user task ids: the solution comes back
in the user's units, indices and ids, and is the km-instance's solution scaled."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from testkit import run_cli

from models.problem.checker import check_solution
from models.problem.instance import Instance
from models.problem.io import load_instances, load_solutions, save_instances

RNG = np.random.default_rng(11)
TASKS_M = RNG.uniform(0.0, 10_000.0, size=(40, 2))  # tasks over 10 km, depot at (0, 0)
IDS = tuple(f"site-{k:03d}" for k in RNG.permutation(1000)[:40])


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("units")
    metres = Instance(np.zeros(2), TASKS_M, 3, 12_000.0, name="field", task_ids=IDS)
    km = Instance(np.zeros(2), TASKS_M / 1000.0, 3, 12.0, name="field")
    save_instances(root / "m.json", [metres])
    save_instances(root / "km.json", [km])
    return {"m": root / "m.json", "km": root / "km.json", "root": root}


@pytest.mark.parametrize("method", ["ortools", "kmeans-vnd"])
def test_metres_instance_is_solved_in_metres_and_user_ids(files, method):
    out_m, out_km = files["root"] / f"{method}-m.json", files["root"] / f"{method}-km.json"
    for inst, out in ((files["m"], out_m), (files["km"], out_km)):
        code, _, err = run_cli(
            ["solve", str(inst), "--method", method, "--polish", "--out", str(out)]
        )
        assert code == 0, err
        assert run_cli(["check", str(inst), str(out)])[0] == 0
    (inst,) = load_instances(files["m"])
    (sol,), (sol_km,) = load_solutions(out_m), load_solutions(out_km)
    assert check_solution(inst, sol).feasible
    assert sol.objective >= 3  # a handful of tasks fit within 12 km of the corner depot
    # Indices into the user's task list, echoed in the user's ids.
    assert sol.route_task_ids == tuple(tuple(IDS[k] for k in r) for r in sol.routes)
    assert sol_km.route_task_ids is None  # that instance has no ids
    # Lengths in metres, within D = 12 km, and every method is unit-free.
    assert all(0 <= x <= 12_000.0 for x in sol.route_lengths)
    assert max(sol.route_lengths) > 1_000.0
    assert sol.routes == sol_km.routes
    np.testing.assert_allclose(sol.route_lengths, np.array(sol_km.route_lengths) * 1000, 1e-9)
