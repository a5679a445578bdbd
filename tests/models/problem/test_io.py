"""JSON / JSON Lines interchange: round trips and every kind of bad input."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from models.errors import InputError
from models.problem.generate import generate_instances
from models.problem.instance import Instance, Solution
from models.problem.io import (
    instance_from_dict,
    instance_to_dict,
    load_instances,
    load_solutions,
    save_instances,
    save_solutions,
    solution_from_dict,
    solution_to_dict,
)

GOOD = {"depot": [0, 0], "tasks": [[3, 4], [3, -4]], "n_uavs": 2, "max_distance": 18}


def same_instance(a: Instance, b: Instance) -> bool:
    return (
        a.name == b.name
        and a.n_uavs == b.n_uavs
        and a.max_distance == b.max_distance
        and np.array_equal(a.depot, b.depot)
        and np.array_equal(a.tasks, b.tasks)
        and np.array_equal(a.prizes, b.prizes)
    )


def some_instances() -> list[Instance]:
    odd = Instance(
        depot=np.array([-1.5, 1e-300]),
        tasks=np.array([[0.1, 0.2], [1 / 3, 2 / 3]]),
        n_uavs=3,
        max_distance=0.7,
        prizes=np.array([0.25, 7.0]),
        name="odd",
    )
    empty = Instance(np.zeros(2), np.zeros((0, 2)), 1, 2.0, name="no-tasks")
    return [*generate_instances(5, 2, 3, seed=7), odd, empty]


def some_solutions() -> list[Solution]:
    return [
        Solution("a", "greedy", ((0, 2, 1), (), (3,)), 4.0, (1.25, 0.0, 1 / 3), 0.125),
        Solution("", "x", (), 0.0, (), 0.0),
    ]


# ---------------------------------------------------------------- round trips


@pytest.mark.parametrize("suffix", [".json", ".jsonl", ".JSONL"])
def test_instances_round_trip_exactly(tmp_path: Path, suffix: str) -> None:
    path = tmp_path / f"set{suffix}"
    save_instances(path, some_instances())
    loaded = load_instances(path)
    assert len(loaded) == 5
    for a, b in zip(some_instances(), loaded, strict=True):
        assert same_instance(a, b)


@pytest.mark.parametrize("suffix", [".json", ".jsonl"])
def test_solutions_round_trip_exactly(tmp_path: Path, suffix: str) -> None:
    path = tmp_path / f"sol{suffix}"
    save_solutions(path, some_solutions())
    assert load_solutions(path) == some_solutions()


def test_write_format_follows_extension(tmp_path: Path) -> None:
    save_instances(tmp_path / "a.json", some_instances())
    save_instances(tmp_path / "a.jsonl", some_instances())
    as_list = json.loads((tmp_path / "a.json").read_text())
    assert isinstance(as_list, list)
    assert len(as_list) == 5
    lines = (tmp_path / "a.jsonl").read_text().splitlines()
    assert [json.loads(line) for line in lines] == as_list


def test_save_creates_parent_dirs_and_leaves_no_temp_file(tmp_path: Path) -> None:
    path = tmp_path / "deep" / "er" / "x.jsonl"
    save_solutions(path, some_solutions())
    assert [p.name for p in path.parent.iterdir()] == ["x.jsonl"]


def test_saving_nan_is_refused(tmp_path: Path) -> None:
    bad = Solution("a", "m", (), float("nan"), ())
    with pytest.raises(ValueError, match="JSON"):
        save_solutions(tmp_path / "s.json", [bad])


def test_single_object_file_and_default_names(tmp_path: Path) -> None:
    (tmp_path / "one.json").write_text(json.dumps(GOOD))
    (inst,) = load_instances(tmp_path / "one.json")
    assert inst.name == "one#0"
    assert inst.n_tasks == 2
    assert np.array_equal(inst.prizes, [1.0, 1.0])  # default unit prizes
    (tmp_path / "many.jsonl").write_text(
        "\n".join(json.dumps(d) for d in [GOOD, {**GOOD, "name": "x"}, GOOD]) + "\n"
    )
    assert [i.name for i in load_instances(tmp_path / "many.jsonl")] == [
        "many#0",
        "x",
        "many#2",
    ]


def test_zero_tasks_is_valid(tmp_path: Path) -> None:
    (tmp_path / "z.json").write_text(json.dumps({**GOOD, "tasks": []}))
    (inst,) = load_instances(tmp_path / "z.json")
    assert inst.tasks.shape == (0, 2)
    assert inst.prizes.shape == (0,)


def test_jsonl_blank_lines_are_ignored(tmp_path: Path) -> None:
    text = "\n" + json.dumps(GOOD) + "\n   \n\n" + json.dumps(GOOD) + "\n\n"
    (tmp_path / "b.jsonl").write_text(text)
    assert [i.name for i in load_instances(tmp_path / "b.jsonl")] == ["b#0", "b#1"]


def test_dict_helpers_are_inverse() -> None:
    for inst in some_instances():
        assert same_instance(instance_from_dict(instance_to_dict(inst), "here"), inst)
    for s in some_solutions():
        assert solution_from_dict(solution_to_dict(s), "here") == s
    # numpy scalars become plain JSON values
    s = Solution("a", "m", ((np.int64(1),),), np.float32(1.0), (np.float64(2.0),))  # type: ignore[arg-type]
    assert json.dumps(solution_to_dict(s))


# ---------------------------------------------------------------- bad instances

# (file content, must appear in the message). Every message must also name the file.
BAD_INSTANCE_FILES = {
    "nan-depot": ('{"depot": [NaN, 0], "tasks": [], "n_uavs": 1, "max_distance": 1}', "depot"),
    "inf-task": (
        '{"depot": [0, 0], "tasks": [[1, Infinity]], "n_uavs": 1, "max_distance": 1}',
        "tasks[0]",
    ),
    "huge-task": (
        '{"depot": [0, 0], "tasks": [[0, 0], [1e999, 0]], "n_uavs": 1, "max_distance": 1}',
        "tasks[1]",
    ),
    "depot-3": ('{"depot": [0, 0, 0], "tasks": [], "n_uavs": 1, "max_distance": 1}', "depot"),
    "depot-scalar": ('{"depot": 0, "tasks": [], "n_uavs": 1, "max_distance": 1}', "depot"),
    "task-1": ('{"depot": [0, 0], "tasks": [[1]], "n_uavs": 1, "max_distance": 1}', "tasks[0]"),
    "tasks-flat": ('{"depot": [0, 0], "tasks": [1, 2], "n_uavs": 1, "max_distance": 1}', "tasks"),
    "tasks-obj": ('{"depot": [0, 0], "tasks": {}, "n_uavs": 1, "max_distance": 1}', "tasks"),
    "uavs-0": ('{"depot": [0, 0], "tasks": [], "n_uavs": 0, "max_distance": 1}', "n_uavs"),
    "uavs-float": ('{"depot": [0, 0], "tasks": [], "n_uavs": 2.0, "max_distance": 1}', "n_uavs"),
    "uavs-bool": ('{"depot": [0, 0], "tasks": [], "n_uavs": true, "max_distance": 1}', "n_uavs"),
    "uavs-str": ('{"depot": [0, 0], "tasks": [], "n_uavs": "2", "max_distance": 1}', "n_uavs"),
    "d-0": ('{"depot": [0, 0], "tasks": [], "n_uavs": 1, "max_distance": 0}', "max_distance"),
    "d-neg": ('{"depot": [0, 0], "tasks": [], "n_uavs": 1, "max_distance": -2}', "max_distance"),
    "d-nan": ('{"depot": [0, 0], "tasks": [], "n_uavs": 1, "max_distance": NaN}', "max_distance"),
    "d-null": ('{"depot": [0, 0], "tasks": [], "n_uavs": 1, "max_distance": null}', "max_distance"),
    "d-str": ('{"depot": [0, 0], "tasks": [], "n_uavs": 1, "max_distance": "1"}', "max_distance"),
    "coord-str": ('{"depot": ["0", 0], "tasks": [], "n_uavs": 1, "max_distance": 1}', "depot"),
    "coord-null": (
        '{"depot": [0, 0], "tasks": [[0, null]], "n_uavs": 1, "max_distance": 1}',
        "tasks[0]",
    ),
    "coord-bool": ('{"depot": [true, 0], "tasks": [], "n_uavs": 1, "max_distance": 1}', "depot"),
    "name-num": (
        '{"name": 3, "depot": [0, 0], "tasks": [], "n_uavs": 1, "max_distance": 1}',
        "name",
    ),
    "prizes-short": (
        '{"depot": [0, 0], "tasks": [[1, 1]], "n_uavs": 1, "max_distance": 1, "prizes": []}',
        "prizes",
    ),
    "prizes-neg": (
        '{"depot": [0, 0], "tasks": [[1, 1]], "n_uavs": 1, "max_distance": 1, "prizes": [-1]}',
        "prizes[0]",
    ),
    "prizes-str": (
        '{"depot": [0, 0], "tasks": [[1, 1]], "n_uavs": 1, "max_distance": 1, "prizes": ["a"]}',
        "prizes[0]",
    ),
    "unknown-key": (
        '{"depot": [0, 0], "tasks": [], "n_uavs": 1, "max_distance": 1, "uavs": 2}',
        "'uavs'",
    ),
    "missing-key": ('{"depot": [0, 0], "tasks": [], "max_distance": 1}', "n_uavs"),
    "duplicate-key": (
        '{"depot": [0, 0], "tasks": [], "n_uavs": 1, "n_uavs": 2, "max_distance": 1}',
        "n_uavs",
    ),
    "empty": ("", "empty"),
    "blank": ("  \n\n ", "empty"),
    "empty-list": ("[]", "no instance"),
    "truncated": ('{"depot": [0, 0],\n "tasks": [[1, 2', "line 2, column"),
    "not-json": ("depot = [0, 0]", "line 1, column 1"),
    "top-number": ("42", "top-level"),
    "top-string": ('"hello"', "top-level"),
    "list-of-numbers": ("[1, 2]", "instance 0"),
}


@pytest.mark.parametrize("case", sorted(BAD_INSTANCE_FILES))
def test_bad_instance_file_is_named_in_error(tmp_path: Path, case: str) -> None:
    content, needle = BAD_INSTANCE_FILES[case]
    path = tmp_path / f"{case}.json"
    path.write_text(content)
    with pytest.raises(InputError) as info:
        load_instances(path)
    message = str(info.value)
    assert str(path) in message
    assert needle in message


def test_error_names_instance_index_and_name(tmp_path: Path) -> None:
    items = [GOOD, GOOD, GOOD, {**GOOD, "name": "foo", "n_uavs": 0}]
    (tmp_path / "tasks.json").write_text(json.dumps(items))
    with pytest.raises(InputError, match=r"tasks\.json, instance 3 \('foo'\): field 'n_uavs'"):
        load_instances(tmp_path / "tasks.json")


def test_unknown_key_lists_allowed_fields(tmp_path: Path) -> None:
    (tmp_path / "u.json").write_text(json.dumps({**GOOD, "max_dist": 2}))
    with pytest.raises(InputError) as info:
        load_instances(tmp_path / "u.json")
    message = str(info.value)
    assert "'max_dist'" in message
    for field in ("name", "depot", "tasks", "n_uavs", "max_distance", "prizes"):
        assert field in message


def test_jsonl_errors_give_the_line_number(tmp_path: Path) -> None:
    lines = [json.dumps(GOOD), "", json.dumps(GOOD), json.dumps({**GOOD, "depot": [0]})]
    (tmp_path / "l.jsonl").write_text("\n".join(lines) + "\n")
    with pytest.raises(InputError, match=r"l\.jsonl, line 4, instance 2: field 'depot'"):
        load_instances(tmp_path / "l.jsonl")
    (tmp_path / "t.jsonl").write_text(json.dumps(GOOD) + "\n" + json.dumps(GOOD)[:-5] + "\n")
    with pytest.raises(InputError, match=r"t\.jsonl, line 2: invalid JSON at line 1, column"):
        load_instances(tmp_path / "t.jsonl")
    (tmp_path / "a.jsonl").write_text(json.dumps(GOOD) + "\n[1, 2]\n")
    with pytest.raises(InputError, match=r"a\.jsonl, line 2: each line must be one JSON object"):
        load_instances(tmp_path / "a.jsonl")
    (tmp_path / "e.jsonl").write_text("\n \n")
    with pytest.raises(InputError, match="empty"):
        load_instances(tmp_path / "e.jsonl")


def test_whole_json_list_on_one_jsonl_line_is_rejected(tmp_path: Path) -> None:
    # A .json file renamed to .jsonl: say so instead of accepting a list per line.
    (tmp_path / "r.jsonl").write_text(json.dumps([GOOD, GOOD]))
    with pytest.raises(InputError, match="line 1"):
        load_instances(tmp_path / "r.jsonl")


def test_non_utf8_file(tmp_path: Path) -> None:
    (tmp_path / "b.json").write_bytes(b'{"name": "\xff"}')
    with pytest.raises(InputError, match="UTF-8"):
        load_instances(tmp_path / "b.json")


def test_missing_file_raises_file_not_found(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError):
        load_instances(tmp_path / "nope.json")


# ---------------------------------------------------------------- bad solutions

SOL = {"name": "a", "method": "m", "routes": [[0, 1], []], "objective": 2, "route_lengths": [1, 0]}

BAD_SOLUTIONS = {
    "route-bool": ({"routes": [[True]]}, "routes[0][0]"),
    "route-float": ({"routes": [[0, 2.0]]}, "routes[0][1]"),
    "route-str": ({"routes": [["1"]]}, "routes[0][0]"),
    "route-null": ({"routes": [None]}, "routes[0]"),
    "routes-flat": ({"routes": [0, 1]}, "routes[0]"),
    "routes-obj": ({"routes": {"0": [1]}}, "routes"),
    "objective-null": ({"objective": None}, "objective"),
    "objective-nan": ({"objective": float("nan")}, "objective"),
    "objective-str": ({"objective": "2"}, "objective"),
    "lengths-str": ({"route_lengths": ["x", 0]}, "route_lengths[0]"),
    "lengths-inf": ({"route_lengths": [float("inf")]}, "route_lengths[0]"),
    "time-neg": ({"time_s": -1}, "time_s"),
    "method-num": ({"method": 1}, "method"),
    "name-null": ({"name": None}, "name"),
    "unknown": ({"cost": 1}, "'cost'"),
}


@pytest.mark.parametrize("case", sorted(BAD_SOLUTIONS))
def test_bad_solution_names_field(tmp_path: Path, case: str) -> None:
    patch, needle = BAD_SOLUTIONS[case]
    path = tmp_path / "s.json"
    path.write_text(json.dumps([SOL, {**SOL, "name": "b", **patch}]))
    with pytest.raises(InputError) as info:
        load_solutions(path)
    message = str(info.value)
    assert "s.json, solution 1" in message
    assert needle in message


@pytest.mark.parametrize("key", ["name", "method", "routes", "objective", "route_lengths"])
def test_solution_missing_key(tmp_path: Path, key: str) -> None:
    path = tmp_path / "s.jsonl"
    path.write_text(json.dumps({k: v for k, v in SOL.items() if k != key}) + "\n")
    with pytest.raises(InputError, match=f"line 1, solution 0.*missing.*'{key}'"):
        load_solutions(path)


def test_solution_parser_leaves_feasibility_to_the_checker(tmp_path: Path) -> None:
    # Out of range, negative, duplicate, too many routes: all parse fine.
    odd = {**SOL, "routes": [[99, -1, 99], [], [], []], "time_s": 3}
    path = tmp_path / "s.json"
    path.write_text(json.dumps(odd))
    (s,) = load_solutions(path)
    assert s.routes == ((99, -1, 99), (), (), ())
    assert s.time_s == 3.0
