"""``dldrl solve --method am`` with the shipped DL-DRL model: its lower layer routes
every single-UAV instance at the D it was trained at (where the tasks then fit the
unit square), and ``--method dl-drl`` shows its lower layer what it did before."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from lower_cli import run_ok

from classical.pyvrp_solver import solve_pyvrp
from models.dldrl import normalised_batch
from models.lower.solve import solve_single_uav
from models.problem.checker import check_all
from models.problem.generate import generate_instances
from models.problem.instance import Instance, Solution
from models.problem.io import load_instances, load_solutions, save_instances
from models.problem.normalise import normalise, normalise_to_range
from storage.checkpoints import CheckpointError, load_checkpoint, save_checkpoint
from storage.model_files import load_lower_router

REPO = Path(__file__).resolve().parents[3]
CKPT = REPO / "checkpoints" / "dldrl-cont2-u4-n80.pt"  # shipped: tracked in git


def solve_am(instances: Path, out: Path, capsys: pytest.CaptureFixture[str]) -> list[Solution]:
    """``dldrl solve --method am`` with the shipped model; every solution checked."""
    return solve_am_with(CKPT, instances, out, capsys)


def solve_am_with(
    model: Path, instances: Path, out: Path, capsys: pytest.CaptureFixture[str]
) -> list[Solution]:
    argv = ["solve", str(instances), "--method", "am", "--model", str(model), "--out", str(out)]
    printed = run_ok(argv, capsys)
    given = load_instances(instances)
    assert f"solved {len(given)} instances with am" in printed
    solutions = load_solutions(out)
    results = check_all(given, solutions)
    assert all(r.feasible for r in results), [r.errors for r in results if r.errors]
    assert [s.objective for s in solutions] == [r.objective for r in results]
    checked = run_ok(["check", str(instances), str(out)], capsys)
    assert f"over {len(given)} instances (0 failed)" in checked
    return solutions


def routes(solutions: list[Solution]) -> list[tuple[tuple[int, ...], ...]]:
    return [s.routes for s in solutions]


def test_the_dldrl_checkpoint_gives_its_lower_layer_and_training_d() -> None:
    model, d = load_lower_router(CKPT)
    assert d == 2.0  # run_config.problem.max_distance of the U4-N80 run
    assert model.config.embed_dim == 128


def test_a_lower_checkpoint_gives_the_d_of_its_pretraining(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    shipped = load_checkpoint(CKPT)
    base = {"layer": "lower", "model_config": shipped["lower_config"], "model": shipped["lower"]}
    plain = save_checkpoint(tmp_path / "plain.pt", base)
    assert load_lower_router(plain)[1] == 2.0  # none recorded: the shipped models' D
    at3 = save_checkpoint(
        tmp_path / "d3.pt", {**base, "train_config": {"problem": {"max_distance": 3.0}}}
    )
    model, d = load_lower_router(at3)
    assert d == 3.0
    # 12 tasks in [0, 0.5]^2 at D = 2 are 0.75 long at D = 3, so shown at D = 3; the
    # same weights route some of them otherwise at D = 2.
    halves = [
        Instance(i.depot * 0.5, i.tasks * 0.5, 1, 2.0, name=i.name)
        for i in generate_instances(12, 1, 4, 0)
    ]
    save_instances(tmp_path / "u1.json", halves)
    solutions = solve_am_with(at3, tmp_path / "u1.json", tmp_path / "sol.json", capsys)
    assert routes(solutions) == routes(solve_single_uav(model, halves, train_distance=3.0))
    assert routes(solutions) != routes(solve_single_uav(model, halves, train_distance=2.0))
    bad = save_checkpoint(
        tmp_path / "bad.pt", {**base, "train_config": {"problem": {"max_distance": -1.0}}}
    )
    with pytest.raises(CheckpointError, match="max_distance"):
        load_lower_router(bad)


@pytest.mark.parametrize("d", ["2", "0.8"])
def test_am_routes_generated_instances_at_the_training_d(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], d: str
) -> None:
    path = tmp_path / "u1.json"
    run_ok(["generate", "--tasks", "30", "--uavs", "1", "--count", "5", "--seed", "3",
            "--max-distance", d, "--out", str(path)], capsys)  # fmt: skip
    solutions = solve_am(path, tmp_path / "sol.json", capsys)
    assert {s.method for s in solutions} == {"am"}
    assert sum(s.objective for s in solutions) > 0
    instances = load_instances(path)
    model, _ = load_lower_router(CKPT)
    assert routes(solutions) == routes(solve_single_uav(model, instances, train_distance=2.0))
    if d == "0.8":
        # Each spans about the unit square, 2.5 long at D = 2: the extent scaling it
        # falls back to shows D = 0.8 / extent, as --method am always did.
        assert all(normalise_to_range(i)[1] == normalise(i)[1] for i in instances)
        assert routes(solutions) == routes(solve_single_uav(model, instances))


def flown_sets() -> list[Instance]:
    """Each PyVRP route's tasks of 3 U4-N80 instances (seed 1234) as a single-UAV
    instance at D = 2; a fixed iteration budget makes them the same on every machine."""
    out = []
    for inst in generate_instances(80, 4, 3, 1234):
        for k, route in enumerate(solve_pyvrp(inst, 30.0, iterations=200).routes):
            if route:
                tasks = inst.tasks[np.sort(np.asarray(route))]
                out.append(Instance(inst.depot, tasks, 1, 2.0, name=f"{inst.name}-uav{k}"))
    return out


def test_am_collects_more_of_pyvrp_flown_sets_than_the_extent_scaling(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    sets = flown_sets()
    # Every set is at most 1 wide at D = 2, so it is shown at D = 2 where it lies;
    # its own bounding box would show it at D = 2 / extent, more than 2.
    assert all(normalise_to_range(s)[0].max_distance == 2.0 for s in sets)
    assert all(normalise(s)[0].max_distance > 2.0 for s in sets)
    path = tmp_path / "flown.json"
    save_instances(path, sets)
    solutions = solve_am(path, tmp_path / "sol.json", capsys)
    model, _ = load_lower_router(CKPT)
    extent = solve_single_uav(model, sets)
    collected = sum(s.objective for s in solutions)
    tasks = sum(s.n_tasks for s in sets)
    # benchmarks/am_normalisation.py, 80 such sets: recall 0.79 by the extent, 0.95 at D = 2.
    assert collected > sum(s.objective for s in extent) + 0.05 * tasks
    assert collected >= 0.85 * tasks
    # The same sets in metres (1 unit = 1 km): the same factor brings them back to the
    # same place, so the same routes, now checked in metres.
    metres = [Instance(s.depot * 1e3, s.tasks * 1e3, 1, 2e3, name=s.name) for s in sets]
    save_instances(tmp_path / "m.json", metres)
    assert routes(solve_am(tmp_path / "m.json", tmp_path / "m-sol.json", capsys)) == routes(
        solutions
    )


def test_am_resolves_a_registered_model(
    tracking_uri: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys
) -> None:
    monkeypatch.setenv("DLDRL_HOME", str(tmp_path / "home"))  # the download cache
    run_ok(["register", str(CKPT), "--name", "dldrl-am-test", "--alias", "champion",
            "--tracking-uri", tracking_uri], capsys)  # fmt: skip
    path = tmp_path / "u1.json"
    run_ok(["generate", "--tasks", "12", "--uavs", "1", "--count", "3", "--seed", "1",
            "--out", str(path)], capsys)  # fmt: skip
    by_path = solve_am(path, tmp_path / "a.json", capsys)
    argv = ["solve", str(path), "--method", "am", "--model", "models:/dldrl-am-test@champion",
            "--tracking-uri", tracking_uri, "--out", str(tmp_path / "b.json")]  # fmt: skip
    run_ok(argv, capsys)
    assert routes(load_solutions(tmp_path / "b.json")) == routes(by_path)


# ------------------------------------------------ DL-DRL keeps its normalisation

#: ``dldrl solve --method dl-drl --model checkpoints/dldrl-cont2-u4-n80.pt`` on
#: ``generate --tasks 20 --uavs 4 --count 3 --seed 5``, greedy, as computed by the code
#: before ``normalise_to_range`` existed (a new checkpoint file needs new routes here).
DLDRL_GREEDY = [
    ((9, 4, 8, 14, 13, 10, 17), (7, 1, 16, 0, 15), (6,), (19, 12, 3, 18)),
    ((1, 6, 17, 12, 0, 8, 11), (), (19, 7, 18, 15), (14, 13, 5, 4, 2, 3, 10, 9)),
    ((18, 17, 11, 4, 3), (1, 13, 9), (19, 15, 7, 2), (14, 8, 16)),
]


def test_dldrl_still_shows_its_lower_layer_the_extent_frame(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "u4.json"
    run_ok(["generate", "--tasks", "20", "--uavs", "4", "--count", "3", "--seed", "5",
            "--out", str(path)], capsys)  # fmt: skip
    instances = load_instances(path)
    # The whole instance is scaled by its extent; the subsets keep that frame.
    batch = normalised_batch(instances)
    for b, inst in enumerate(instances):
        norm, _ = normalise(inst)
        assert np.array_equal(batch.coords[b, 0].numpy(), norm.depot)
        assert np.array_equal(batch.coords[b, 1:].numpy(), norm.tasks)
        assert float(batch.max_length[b]) == norm.max_distance
    run_ok(["solve", str(path), "--method", "dl-drl", "--model", str(CKPT),
            "--out", str(tmp_path / "sol.json")], capsys)  # fmt: skip
    solutions = load_solutions(tmp_path / "sol.json")
    assert all(r.feasible for r in check_all(instances, solutions))
    assert [tuple(s.routes) for s in solutions] == DLDRL_GREEDY
