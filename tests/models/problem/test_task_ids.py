"""Optional user task ids: parsed, validated, carried, echoed in solutions and checked."""

from __future__ import annotations

import json
import pickle

import numpy as np
import pytest

from models.errors import InputError
from models.problem.checker import check_solution
from models.problem.instance import Instance, Solution, label_routes
from models.problem.io import (
    instance_from_dict,
    instance_to_dict,
    load_solutions,
    save_solutions,
    solution_from_dict,
    solution_to_dict,
)
from models.problem.normalise import normalise

BASE = {"depot": [0, 0], "tasks": [[1, 0], [0, 1], [1, 1]], "n_uavs": 2, "max_distance": 5}


def _inst(ids: list[object] | None = None) -> Instance:
    return instance_from_dict({**BASE, "task_ids": ids or ["a", "b", "c"]}, "here")


def test_ids_round_trip_and_are_optional():
    inst = _inst()
    assert inst.task_ids == ("a", "b", "c")
    d = instance_to_dict(inst)
    assert d["task_ids"] == ["a", "b", "c"]
    assert instance_from_dict(d, "again").task_ids == ("a", "b", "c")
    assert "task_ids" not in instance_to_dict(instance_from_dict(BASE, "plain"))
    assert _inst([30, 10, 20]).task_ids == (30, 10, 20)
    assert pickle.loads(pickle.dumps(inst)).task_ids == inst.task_ids
    assert inst.with_name("x").task_ids == inst.task_ids
    assert normalise(inst)[0].task_ids == inst.task_ids


@pytest.mark.parametrize(
    ("ids", "message"),
    [
        (["a", "b"], "field 'task_ids' has 2 ids for 3 tasks"),
        (["a", "b", "a"], "repeats id 'a' \\(tasks 0 and 2\\)"),
        (["a", 1, "c"], "mixes strings and integers"),
        (["a", True, "c"], "field 'task_ids\\[1\\]' must be a string or an integer"),
        (["a", 1.5, "c"], "field 'task_ids\\[1\\]' must be a string or an integer"),
        ("abc", "field 'task_ids' must be a list"),
    ],
)
def test_bad_ids_are_input_errors_naming_the_field(ids, message):
    with pytest.raises(InputError, match=message):
        instance_from_dict({**BASE, "task_ids": ids}, "file.json, instance 0")


def test_instance_validates_ids_itself():
    with pytest.raises(InputError, match="repeats id 7"):
        Instance(np.zeros(2), np.ones((2, 2)), 1, 1.0, task_ids=(7, np.int64(7)))


def _solution(routes: tuple[tuple[int, ...], ...]) -> Solution:
    return Solution("", "hand", routes, 2.0, (2.0, 2.0 * np.sqrt(2.0)))


def test_label_routes_echoes_ids_and_the_checker_verifies_them(tmp_path):
    inst = _inst()
    sol = label_routes(inst, _solution(((0,), (2,))))
    assert sol.route_task_ids == (("a",), ("c",))
    assert check_solution(inst, sol).feasible
    save_solutions(tmp_path / "s.json", [sol])
    assert load_solutions(tmp_path / "s.json") == [sol]
    assert json.loads((tmp_path / "s.json").read_text())[0]["route_task_ids"] == [["a"], ["c"]]
    wrong = solution_from_dict({**solution_to_dict(sol), "route_task_ids": [["a"], ["b"]]}, "x")
    (error,) = check_solution(inst, wrong).errors
    assert "route of UAV 1: route_task_ids ['b'] do not match the task ids ['c']" in error
    plain = instance_from_dict(BASE, "plain")
    assert label_routes(plain, sol).route_task_ids is None
    assert check_solution(plain, sol).errors == (
        "solution has route_task_ids but the instance has no task_ids",
    )


def test_solutions_without_ids_are_written_as_before():
    d = solution_to_dict(_solution(((0,), (2,))))
    assert list(d) == ["name", "method", "routes", "objective", "route_lengths", "time_s"]
    with pytest.raises(InputError, match="route_task_ids\\[0\\]\\[0\\]' must be a string"):
        solution_from_dict({**d, "route_task_ids": [[None], []]}, "x")
