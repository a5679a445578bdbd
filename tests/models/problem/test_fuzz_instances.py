"""Fuzzing the instance reader: 1000 malformed files, each refused with a named field.

Every case starts from a valid instance and breaks one thing: a field's type, a
NaN or infinity, a missing or unknown field, truncated JSON, bad prizes or ids,
an absurd size. ``load_instances`` must raise :class:`InputError` (never another
exception, never accept), naming the field it broke or, for broken syntax, the
file; a sample also goes through ``dldrl solve``, which must exit 2 with one
error line, no traceback and no output file.

Then the shapes and sizes of issue 37: nesting past the depth cap (100 000 deep, a
``tasks`` 3000 deep, one level over, a JSON Lines line) through every command that
reads user files; files over the byte cap; the issue's 60 000-task instance, which
ortools, pyvrp and kmeans-vnd refuse before any work with the estimate, the
memory and the methods that can take it; and absurd ``--samples`` /
``--batch-size`` values for dl-drl, refused with their memory estimate.
"""

from __future__ import annotations

import contextlib
import json
import random
import re
import resource
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from testkit import run_cli

from models.errors import InputError
from models.input_limits import DEFAULT_MAX_INPUT_BYTES, MAX_BYTES_ENV
from models.problem.io import load_instances
from pipeline.cli.main import main
from pipeline.method_limits import Knobs, estimate, rows_per_pass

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


# ---------------------------------------------------------------------------
# Shapes and sizes (issue 37): nesting deeper than the cap, files over the byte
# cap, an instance too large for a method's memory or time, absurd sample and
# batch counts. Each is refused before any work, with the limit in the message.
# ---------------------------------------------------------------------------

ROOT = Path(__file__).resolve().parents[3]
DLDRL_U4 = ROOT / "checkpoints" / "dldrl-u4-n80.pt"


def _nest(depth: int) -> str:
    return "[" * depth + "]" * depth


#: name -> (file name, text, what the message must say after the file name).
SHAPES: dict[str, tuple[str, str, str]] = {
    "a list 100 000 deep": ("deep.json", _nest(100_000), "JSON nested 100000 levels deep"),
    "tasks 3000 deep": (
        "deep.json",
        json.dumps({**BASE, "tasks": "T"}).replace('"T"', _nest(3000)),
        "JSON nested 3001 levels deep",
    ),
    "one level over the cap": (
        "deep.json",
        json.dumps({**BASE, "tasks": "T"}).replace('"T"', _nest(32)),
        "JSON nested 33 levels deep",
    ),
    "a deep JSON Lines line": (
        "deep.jsonl",
        _dump(BASE) + "\n" + _nest(5000) + "\n",
        "line 2: JSON nested 5000 levels deep",
    ),
}


@pytest.mark.parametrize("shape", sorted(SHAPES))
def test_deep_files_are_refused_before_json_recurses(shape: str, tmp_path: Path) -> None:
    name, text, says = SHAPES[shape]
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    with pytest.raises(InputError) as info:
        load_instances(path)
    message = str(info.value)
    assert message.startswith(f"{path}"), message
    assert says in message
    assert "more than the cap of 32 levels" in message


def _one_error_line(argv: list[str]) -> str:
    code, out, err = run_cli(argv)
    assert code == 2, (out, err)
    assert "Traceback" not in err
    assert err.startswith("dldrl: error:")
    assert err.count("\n") == 1, err
    return err


@pytest.mark.parametrize("shape", sorted(SHAPES))
def test_every_command_refuses_deep_files_with_one_line(shape: str, tmp_path: Path) -> None:
    name, text, says = SHAPES[shape]
    deep = tmp_path / name
    deep.write_text(text, encoding="utf-8")
    good = tmp_path / "good.json"
    good.write_text(_dump(BASE), encoding="utf-8")
    out = tmp_path / "out.json"
    for argv in (
        ["solve", str(deep), "--method", "kmeans-vnd", "--out", str(out)],
        ["check", str(good), str(deep)],  # as a solution file
        ["convert", str(deep), "--out", str(tmp_path / "set.zarr")],
        ["plot", str(deep), str(deep), "--out", str(tmp_path / "p.png")],
    ):
        err = _one_error_line(argv)
        assert str(deep) in err
        assert says in err, (argv, err)
    grid = tmp_path / "grid.toml"
    grid.write_text(
        f'title = "t"\nuavs = [2]\ntasks = [3]\ncount = 1\ninstances = "{deep}"\n'
        '[[methods]]\nmethod = "kmeans-vnd"\n',
        encoding="utf-8",
    )
    err = _one_error_line(["evaluate", "--config", str(grid), "--out", str(tmp_path / "ev")])
    assert says in err
    grid.write_text("uavs = " + _nest(5000) + "\n", encoding="utf-8")
    err = _one_error_line(["evaluate", "--config", str(grid), "--out", str(tmp_path / "ev")])
    assert "nests arrays too deeply to parse" in err
    assert not out.exists()


def test_files_over_the_byte_cap_are_refused_unread(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    huge = tmp_path / "huge.json"
    with huge.open("wb") as f:
        f.truncate(DEFAULT_MAX_INPUT_BYTES + 1)  # sparse: nothing to read
    out = tmp_path / "out.json"
    err = _one_error_line(["solve", str(huge), "--method", "kmeans-vnd", "--out", str(out)])
    assert f"{huge}: the file is {DEFAULT_MAX_INPUT_BYTES + 1} bytes" in err
    assert f"more than the {DEFAULT_MAX_INPUT_BYTES}-byte cap" in err
    good = tmp_path / "good.jsonl"
    good.write_text(_dump(BASE) + "\n", encoding="utf-8")
    size = good.stat().st_size
    monkeypatch.setenv(MAX_BYTES_ENV, str(size - 1))
    for argv in (
        ["solve", str(good), "--method", "kmeans-vnd", "--out", str(out)],
        ["check", str(good), str(good)],
    ):
        err = _one_error_line(argv)
        assert f"{good}: the file is {size} bytes, more than the {size - 1}-byte cap" in err
    monkeypatch.setenv(MAX_BYTES_ENV, str(size))  # at the cap: read as before
    assert run_cli(["solve", str(good), "--method", "kmeans-vnd", "--out", str(out)])[0] == 0


def _vm_size() -> int:
    with open("/proc/self/status", encoding="ascii") as f:
        return next(int(line.split()[1]) * 1024 for line in f if line.startswith("VmSize:"))


@contextlib.contextmanager
def address_space(room: int) -> Iterator[None]:
    """This process may map ``room`` bytes more (``ulimit -v``), as on the issue's
    20 GB machine, whatever memory the test machine has."""
    soft, hard = resource.getrlimit(resource.RLIMIT_AS)
    limit = _vm_size() + room
    if hard != resource.RLIM_INFINITY:
        limit = min(limit, hard)
    resource.setrlimit(resource.RLIMIT_AS, (limit, hard))
    try:
        yield
    finally:
        resource.setrlimit(resource.RLIMIT_AS, (soft, hard))


@pytest.fixture(scope="module")
def sixty_thousand(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The issue's instance: 60 000 tasks, U4, D = 2 (2.5 MB of JSON)."""
    rng = random.Random(37)
    tasks = [[round(rng.uniform(0, 2), 6), round(rng.uniform(0, 2), 6)] for _ in range(60_000)]
    path = tmp_path_factory.mktemp("big") / "u4-n60000.json"
    d = {"name": "big", "depot": [1.0, 1.0], "tasks": tasks, "n_uavs": 4, "max_distance": 2.0}
    path.write_text(json.dumps(d), encoding="utf-8")
    return path


@pytest.mark.parametrize(
    ("method", "says"),
    [
        ("ortools", "ortools needs about 174 GiB (52 B x (N + 2)^2 + 40 MiB), but this machine"),
        ("pyvrp", "pyvrp needs about 107 GiB (32 B x (N + 2)^2 + 32 MiB), but this machine"),
        ("kmeans-vnd", "kmeans-vnd takes at most 10000 tasks: its descent over a cluster"),
    ],
)
def test_sixty_thousand_tasks_are_refused_before_any_work(
    method: str, says: str, sixty_thousand: Path, tmp_path: Path
) -> None:
    out = tmp_path / "out.json"
    with address_space(20 * 2**30):
        err = _one_error_line(["solve", str(sixty_thousand), "--method", method, "--out", str(out)])
    assert "instance 'big' (N = 60000 tasks, V = 4 UAVs): " + says in err
    if method != "kmeans-vnd":
        room = re.search(r"this machine has ([\d.]+) GiB available", err)
        assert room is not None, err
        assert 0 < float(room.group(1)) <= 20  # the room under the address-space limit
    else:
        assert "1.6 h with 4 equal clusters and up to 13 h" in err
    assert err.endswith(
        "methods that can take it with their default options: dl-drl, dl-drl-i, kmeans-am "
        "(the learned ones with --model)\n"
    )
    assert not out.exists()


def test_absurd_samples_are_refused_with_an_estimate(tmp_path: Path) -> None:
    path = tmp_path / "u4.json"
    path.write_text(json.dumps([{**BASE, "n_uavs": 4}] * 2), encoding="utf-8")
    out = tmp_path / "out.json"
    argv = ["solve", str(path), "--method", "dl-drl", "--model", str(DLDRL_U4), "--out", str(out)]
    err = _one_error_line([*argv, "--decode", "sampling", "--samples", str(10**12)])
    assert "dl-drl needs about " in err
    assert "TiB (512 MiB + 2 KiB x R x (N + 1) nodes" in err
    assert f"R = {10**12} rows per pass" in err
    assert "rows per pass fit: lower --samples, --batch-size or --augment" in err
    assert not out.exists()
    # --batch-size alone cannot blow up: a pass holds at most the file's instances.
    assert run_cli([*argv, "--batch-size", str(10**12)])[0] == 0
    assert len(json.loads(out.read_text(encoding="utf-8"))) == 2


def test_an_absurd_batch_of_many_instances_is_refused(tmp_path: Path) -> None:
    rng = random.Random(1)
    many = [
        {**BASE, "n_uavs": 4, "tasks": [[rng.random(), rng.random()] for _ in range(3)]}
        for _ in range(200)
    ]
    path = tmp_path / "many.jsonl"
    path.write_text("".join(json.dumps({**d, "name": f"m{i}"}) + "\n" for i, d in enumerate(many)))
    argv = ["solve", str(path), "--method", "dl-drl", "--model", str(DLDRL_U4)]
    argv += ["--decode", "sampling", "--samples", "100000", "--out", str(tmp_path / "o.json")]
    err = _one_error_line([*argv, "--batch-size", str(10**12)])
    # 200 instances x 100 000 samples in one pass; with the default batch, one instance.
    assert "R = 20000000 rows per pass" in err
    instance = load_instances(path)[0]
    knobs = Knobs(decode="sampling", samples=100_000, batch_size=256)
    assert rows_per_pass("dl-drl", 200, 4, knobs) == 100_000
    assert estimate("dl-drl", instance, knobs, 200).bytes < 4 * 2**30
