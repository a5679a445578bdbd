"""Fuzzing the instance reader: 1000 malformed files, each refused with a named field.

Every case starts from a valid instance and breaks one thing: a field's type, a
NaN or infinity, a missing or unknown field, truncated JSON, bad prizes or ids,
an absurd size. ``load_instances`` must raise :class:`InputError` (never another
exception, never accept), naming the field it broke or, for broken syntax, the
file; a sample also goes through ``dldrl solve``, which must exit 2 with one
error line, no traceback and no output file.
"""

from __future__ import annotations

import json
import random
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from models.errors import InputError
from models.problem.io import load_instances
from pipeline.cli.main import main

BASE: dict[str, Any] = {
    "name": "fz",
    "depot": [0.5, 0.5],
    "tasks": [[0.1, 0.2], [0.9, 0.4], [0.3, 0.8]],
    "n_uavs": 2,
    "max_distance": 2.0,
    "prizes": [1.0, 2.0, 0.5],
    "task_ids": ["a", "b", "c"],
}

#: Values of the wrong type for any field.
WRONG = [None, True, "x", [], {}, [[]], [1, "a"], 1.5, -3, {"x": 1}]
NAN, INF = float("nan"), float("inf")

Case = tuple[str, str]  # (file text, the field the error must name; "" = the file)


def _dump(d: dict[str, Any]) -> str:
    return json.dumps(d)  # NaN and Infinity are written as JSON's NaN/Infinity tokens


def _break_type(rng: random.Random) -> Case:
    field = rng.choice(["depot", "tasks", "n_uavs", "max_distance", "prizes", "task_ids", "name"])
    value = rng.choice(WRONG)
    if field == "name" and isinstance(value, str):
        value = 7
    if field == "n_uavs" and value == -3:
        value = 0
    if field == "max_distance" and value == 1.5:
        value = -1.5
    if field in ("tasks", "prizes", "task_ids") and value == []:
        value = {}
    return _dump({**BASE, field: value}), field


def _break_number(rng: random.Random) -> Case:
    bad = rng.choice([NAN, INF, -INF])
    where = rng.choice(["depot", "task", "max_distance", "prize"])
    d = json.loads(json.dumps(BASE))
    if where == "depot":
        d["depot"][rng.randrange(2)] = bad
        return _dump(d), "depot"
    if where == "task":
        d["tasks"][rng.randrange(3)][rng.randrange(2)] = bad
        return _dump(d), "tasks"
    if where == "max_distance":
        d["max_distance"] = bad
        return _dump(d), "max_distance"
    d["prizes"][rng.randrange(3)] = bad
    return _dump(d), "prizes"


def _missing_or_unknown(rng: random.Random) -> Case:
    if rng.random() < 0.5:
        field = rng.choice(["depot", "tasks", "n_uavs", "max_distance"])
        return _dump({k: v for k, v in BASE.items() if k != field}), field
    field = rng.choice(["n_uav", "maxdistance", "Tasks", "prize", "ids", "extra"])
    return _dump({**BASE, field: 1}), field


def _truncated(rng: random.Random) -> Case:
    text = _dump(BASE)
    return text[: rng.randrange(1, len(text) - 1)], ""


def _bad_prizes_or_ids(rng: random.Random) -> Case:
    kind = rng.randrange(5)
    if kind == 0:
        return _dump({**BASE, "prizes": [1.0, -rng.uniform(0.1, 9), 1.0]}), "prizes"
    if kind == 1:
        return _dump({**BASE, "prizes": [1.0] * rng.choice([0, 2, 4, 9])}), "prizes"
    if kind == 2:
        return _dump({**BASE, "task_ids": ["a", "a", "b"]}), "task_ids"
    if kind == 3:
        return _dump({**BASE, "task_ids": ["a", 2, "c"]}), "task_ids"
    return _dump({**BASE, "task_ids": ["a", "b"]}), "task_ids"


def _absurd_size(rng: random.Random) -> Case:
    kind = rng.randrange(4)
    if kind == 0:
        return _dump({**BASE, "n_uavs": rng.choice([10**5, 10**8, 10**30])}), "n_uavs"
    if kind == 1:
        return _dump({**BASE, "n_uavs": -rng.randrange(1, 10**6)}), "n_uavs"
    if kind == 2:
        return _dump({**BASE, "max_distance": 0}), "max_distance"
    return _dump({**BASE, "depot": [0.5, 0.5, 0.5]}), "depot"


MAKERS: list[Callable[[random.Random], Case]] = [
    _break_type,
    _break_number,
    _missing_or_unknown,
    _truncated,
    _bad_prizes_or_ids,
    _absurd_size,
]


def cases(count: int = 1000, seed: int = 0) -> list[Case]:
    rng = random.Random(seed)
    return [MAKERS[i % len(MAKERS)](rng) for i in range(count)]


def test_a_thousand_malformed_files_are_refused_by_name(tmp_path: Path) -> None:
    path = tmp_path / "bad.json"
    for i, (text, field) in enumerate(cases()):
        path.write_text(text, encoding="utf-8")
        with pytest.raises(InputError) as info:
            load_instances(path)
        message = str(info.value)
        assert str(path) in message or "bad.json" in message, (i, text, message)
        if field:
            assert field in message, (i, text, message)


@pytest.mark.parametrize("index", range(0, 1000, 97))
def test_the_cli_exits_2_without_traceback_or_output(
    index: int, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    text, field = cases()[index]
    path = tmp_path / "bad.json"
    path.write_text(text, encoding="utf-8")
    out = tmp_path / "out.json"
    code = main(["solve", str(path), "--method", "kmeans-vnd", "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 2, err
    assert "Traceback" not in err
    assert err.startswith("dldrl: error:")
    assert field in err
    assert not out.exists()
