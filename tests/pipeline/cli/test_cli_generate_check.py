"""``dldrl generate`` and ``dldrl check`` end to end, and the CLI's handling of bad input."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from testkit import run_ok

from models.problem.checker import evaluate_routes, route_length
from models.problem.generate import generate_instances
from models.problem.instance import Instance, Solution
from models.problem.io import load_instances, load_solutions, save_instances, save_solutions
from pipeline.cli import main as cli  # the module: its COMMANDS and importlib
from pipeline.cli.main import main


def greedy(inst: Instance) -> Solution:
    """Nearest-neighbour routes that return home before exceeding D (a tiny baseline)."""
    free = set(range(inst.n_tasks))
    routes: list[list[int]] = []
    for _ in range(inst.n_uavs):
        route: list[int] = []
        while free:
            here = inst.tasks[route[-1]] if route else inst.depot
            nxt = min(free, key=lambda k: float(np.hypot(*(inst.tasks[k] - here))))
            if route_length(inst.depot, inst.tasks, [*route, nxt]) > inst.max_distance:
                break
            route.append(nxt)
            free.remove(nxt)
        routes.append(route)
    objective, lengths = evaluate_routes(inst, routes)
    return Solution(inst.name, "greedy", tuple(map(tuple, routes)), objective, lengths, 0.0)


def assert_input_error(argv: list[str], capsys: pytest.CaptureFixture[str], *needles: str) -> str:
    code = main(argv)
    err = capsys.readouterr().err
    assert code == 2, err
    assert "Traceback" not in err
    assert "error:" in err
    for needle in needles:
        assert needle in err, err
    return err


@pytest.fixture
def instances_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> Path:
    path = tmp_path / "inst.jsonl"
    run_ok(
        ["generate", "--tasks", "8", "--uavs", "2", "--count", "5", "--seed", "0",
         "--max-distance", "1.5", "--out", str(path)],
        capsys,
    )  # fmt: skip
    return path


@pytest.fixture
def solutions_file(tmp_path: Path, instances_file: Path) -> Path:
    path = tmp_path / "sol.json"
    save_solutions(path, [greedy(i) for i in load_instances(instances_file)])
    return path


# ---------------------------------------------------------------- end to end


def test_generate_writes_the_library_instances(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "g.json"
    text = run_ok(
        ["generate", "--tasks", "6", "--uavs", "3", "--count", "4", "--seed", "9",
         "--start", "1022", "--out", str(out)],
        capsys,
    )  # fmt: skip
    assert "wrote 4 instances" in text
    expected = generate_instances(6, 3, 4, seed=9, start=1022)
    loaded = load_instances(out)
    assert [i.name for i in loaded] == [f"u3-n6-s9-{k}" for k in range(1022, 1026)]
    for a, b in zip(expected, loaded, strict=True):
        assert np.array_equal(a.tasks, b.tasks)
        assert np.array_equal(a.depot, b.depot)
        assert b.max_distance == 2.0  # the default
    assert isinstance(json.loads(out.read_text()), list)


def test_check_accepts_feasible_solutions(
    instances_file: Path, solutions_file: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    text = run_ok(["check", str(instances_file), str(solutions_file)], capsys)
    lines = text.strip().splitlines()
    assert len(lines) == 6
    solutions = load_solutions(solutions_file)
    objectives = [s.objective for s in solutions]
    assert sum(objectives) > 0  # the greedy baseline does visit tasks
    for line, s in zip(lines, solutions, strict=False):
        name, objective, verdict = line.split("\t")
        assert name == s.name
        assert float(objective) == s.objective
        assert verdict == "ok"
    assert lines[-1].startswith(f"mean objective {np.mean(objectives):.10g} over 5 instances")


def test_check_reports_infeasible_route(
    instances_file: Path, solutions_file: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    solutions = load_solutions(solutions_file)
    third = solutions[2]
    # Give UAV 1 every task in index order: far too long for D = 1.5, and repeats
    # the tasks UAV 0 already visits.
    routes = (third.routes[0], tuple(range(8)))
    inst = load_instances(instances_file)[2]
    objective, lengths = evaluate_routes(inst, routes)
    solutions[2] = Solution(third.name, "bad", routes, objective, lengths)
    save_solutions(solutions_file, solutions)

    assert main(["check", str(instances_file), str(solutions_file)]) == 1
    captured = capsys.readouterr()
    bad_line = captured.out.splitlines()[2]
    assert bad_line.startswith(third.name + "\t")
    assert "FAIL" in bad_line
    assert "route of UAV 1: length" in bad_line
    assert "exceeds max_distance 1.5" in bad_line
    if third.routes[0]:
        assert "visited twice" in bad_line
    others = [line for i, line in enumerate(captured.out.splitlines()[:5]) if i != 2]
    assert all(line.endswith("\tok") for line in others)
    assert "1 of 5 solutions failed" in captured.err
    assert third.name in captured.err
    assert "Traceback" not in captured.err


def test_check_reports_misreported_objective(
    instances_file: Path, solutions_file: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    solutions = load_solutions(solutions_file)
    s = solutions[0]
    solutions[0] = Solution(s.name, s.method, s.routes, s.objective + 1, s.route_lengths)
    save_solutions(solutions_file, solutions)
    assert main(["check", str(instances_file), str(solutions_file)]) == 1
    out = capsys.readouterr().out
    assert f"reported objective {s.objective + 1:.9g}" in out.splitlines()[0]


def test_check_count_mismatch_is_exit_2(
    tmp_path: Path, instances_file: Path, solutions_file: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    short = tmp_path / "short.jsonl"
    save_solutions(short, load_solutions(solutions_file)[:3])
    assert_input_error(
        ["check", str(instances_file), str(short)], capsys, "5 instances but 3 solutions"
    )


def test_console_script_end_to_end(tmp_path: Path) -> None:
    script = Path(sys.executable).parent / "dldrl"  # the project installs it beside python
    assert script.is_file(), f"console script {script} not installed"
    inst = tmp_path / "i.json"
    gen = subprocess.run(
        [str(script), "generate", "--tasks", "5", "--uavs", "2", "--count", "3", "--seed", "1",
         "--out", str(inst)],
        capture_output=True, text=True, timeout=120, check=False,
    )  # fmt: skip
    assert gen.returncode == 0, gen.stderr
    sol = tmp_path / "s.jsonl"
    save_solutions(sol, [greedy(i) for i in load_instances(inst)])
    ok = subprocess.run(
        [str(script), "check", str(inst), str(sol)],
        capture_output=True, text=True, timeout=120, check=False,
    )  # fmt: skip
    assert ok.returncode == 0, ok.stderr
    assert ok.stdout.count("\tok") == 3
    bad = tmp_path / "bad.json"
    bad.write_text('{"depot": [0, 0], "tasks": [], "n_uavs": 0, "max_distance": 1}')
    err = subprocess.run(
        [str(script), "check", str(bad), str(sol)],
        capture_output=True, text=True, timeout=120, check=False,
    )  # fmt: skip
    assert err.returncode == 2
    assert err.stderr.startswith("dldrl: error: ")
    assert "n_uavs" in err.stderr
    assert "Traceback" not in err.stderr


# ---------------------------------------------------------------- bad arguments

GENERATE_OK = {"--tasks": "3", "--uavs": "2", "--count": "2", "--seed": "0"}


@pytest.mark.parametrize(
    ("flag", "value"),
    [
        ("--tasks", "-1"),
        ("--tasks", "2.5"),
        ("--uavs", "0"),
        ("--uavs", "x"),
        ("--count", "0"),
        ("--seed", "-3"),
        ("--start", "-1"),
        ("--max-distance", "0"),
        ("--max-distance", "-1"),
        ("--max-distance", "nan"),
        ("--max-distance", "inf"),
        ("--max-distance", "far"),
    ],
)
def test_generate_rejects_bad_arguments(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], flag: str, value: str
) -> None:
    args = {**GENERATE_OK, "--out": str(tmp_path / "x.json"), flag: value}
    argv = ["generate", *[t for kv in args.items() for t in kv]]
    assert_input_error(argv, capsys, f"argument {flag}")
    assert not (tmp_path / "x.json").exists()


@pytest.mark.parametrize("missing", ["--tasks", "--uavs", "--count", "--seed", "--out"])
def test_generate_requires_arguments(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], missing: str
) -> None:
    args = {**GENERATE_OK, "--out": str(tmp_path / "x.json")}
    del args[missing]
    assert_input_error(["generate", *[t for kv in args.items() for t in kv]], capsys, missing)


def test_generate_into_a_directory_is_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    args = [t for kv in GENERATE_OK.items() for t in kv]
    assert_input_error(["generate", *args, "--out", str(tmp_path)], capsys, str(tmp_path))


# ---------------------------------------------------------------- bad input files

INSTANCE = {"depot": [0, 0], "tasks": [[0.1, 0.2]], "n_uavs": 1, "max_distance": 2}
SOLUTION = {
    "name": "",
    "method": "m",
    "routes": [[0]],
    "objective": 1,
    "route_lengths": [2 * math.hypot(0.1, 0.2)],
}


def _obj(**patch: object) -> str:
    return json.dumps({**INSTANCE, **patch})


# case -> (instances file text, solutions file text or None for the good one, field)
BAD_FILES: dict[str, tuple[str, str | None, str]] = {
    "nan-depot": (_obj(depot=[float("nan"), 0]), None, "depot"),
    "inf-task": (_obj(tasks=[[0, float("inf")]]), None, "tasks[0]"),
    "infinity-literal": (_obj(max_distance=float("-inf")), None, "max_distance"),
    "depot-shape": (_obj(depot=[0, 0, 1]), None, "depot"),
    "task-shape": (_obj(tasks=[[0.1, 0.2], [0.3]]), None, "tasks[1]"),
    "tasks-not-list": (_obj(tasks="none"), None, "tasks"),
    "uavs-zero": (_obj(n_uavs=0), None, "n_uavs"),
    "uavs-float": (_obj(n_uavs=2.0), None, "n_uavs"),
    "uavs-bool": (_obj(n_uavs=True), None, "n_uavs"),
    "distance-zero": (_obj(max_distance=0), None, "max_distance"),
    "distance-string": (_obj(max_distance="2"), None, "max_distance"),
    "coord-null": (_obj(depot=[None, 0]), None, "depot"),
    "prizes-mismatch": (_obj(prizes=[1, 2]), None, "prizes"),
    "unknown-key": (_obj(colour="red"), None, "'colour'"),
    "missing-key": (json.dumps({"depot": [0, 0], "tasks": [], "n_uavs": 1}), None, "max_distance"),
    "empty-file": ("", None, "empty"),
    "truncated": (_obj()[:-9], None, "line 1, column"),
    "top-level-number": ("3.5", None, "top-level"),
    "top-level-null": ("null", None, "top-level"),
    "route-bool": (_obj(), json.dumps({**SOLUTION, "routes": [[False]]}), "routes[0][0]"),
    "route-float": (_obj(), json.dumps({**SOLUTION, "routes": [[0.0]]}), "routes[0][0]"),
    "route-string": (_obj(), json.dumps({**SOLUTION, "routes": "0"}), "routes"),
    "objective-null": (_obj(), json.dumps({**SOLUTION, "objective": None}), "objective"),
    "solution-unknown-key": (_obj(), json.dumps({**SOLUTION, "score": 1}), "'score'"),
    "solution-missing-key": (_obj(), json.dumps({"name": "", "method": "m"}), "routes"),
    "solutions-empty": (_obj(), "\n", "empty"),
    "solutions-truncated": (_obj(), '[{"name": "",\n"method', "line 2, column"),
}


@pytest.mark.parametrize("case", sorted(BAD_FILES))
def test_bad_input_file_is_exit_2_naming_the_field(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], case: str
) -> None:
    inst_text, sol_text, field = BAD_FILES[case]
    inst = tmp_path / "inst.json"
    inst.write_text(inst_text)
    sol = tmp_path / "sol.json"
    sol.write_text(json.dumps(SOLUTION) if sol_text is None else sol_text)
    bad_file = "inst.json" if sol_text is None else "sol.json"
    err = assert_input_error(["check", str(inst), str(sol)], capsys, field, bad_file)
    assert err.startswith("dldrl: error: ")
    assert err.count("\n") == 1  # one line, no traceback


def test_good_fixture_of_the_bad_table_passes(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # Guards the table above: its base objects must be valid, so each case fails
    # only because of its own defect.
    (tmp_path / "i.json").write_text(_obj())
    (tmp_path / "s.json").write_text(json.dumps(SOLUTION))
    out = run_ok(["check", str(tmp_path / "i.json"), str(tmp_path / "s.json")], capsys)
    assert out.startswith("i#0\t1\tok\n")


def test_jsonl_error_names_the_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    inst = tmp_path / "inst.jsonl"
    inst.write_text(_obj() + "\n\n" + _obj(n_uavs=-1) + "\n")
    sol = tmp_path / "sol.json"
    sol.write_text(json.dumps([SOLUTION, SOLUTION]))
    assert_input_error(["check", str(inst), str(sol)], capsys, "line 3", "instance 1", "n_uavs")


def test_missing_and_directory_inputs_are_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    sol = tmp_path / "sol.json"
    sol.write_text(json.dumps(SOLUTION))
    missing = tmp_path / "nope.json"
    assert_input_error(["check", str(missing), str(sol)], capsys, str(missing))
    assert_input_error(["check", str(tmp_path), str(sol)], capsys, str(tmp_path))


# ---------------------------------------------------------------- dispatcher


def test_usage_errors_and_help(capsys: pytest.CaptureFixture[str]) -> None:
    assert main([]) == 2
    assert main(["frobnicate"]) == 2
    assert main(["check", "only-one-file"]) == 2
    assert "Traceback" not in capsys.readouterr().err
    assert main(["--help"]) == 0
    out = capsys.readouterr().out
    assert "generate" in out
    assert "check" in out


def test_every_command_module_is_registered(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--help"]) == 0
    out = capsys.readouterr().out
    for name in cli.COMMANDS:
        assert name in out


def test_a_broken_command_module_is_not_hidden(monkeypatch: pytest.MonkeyPatch) -> None:
    def fake_import(name: str) -> object:
        raise ModuleNotFoundError("No module named 'torchvision'", name="torchvision")

    monkeypatch.setattr(cli.importlib, "import_module", fake_import)
    with pytest.raises(ModuleNotFoundError, match="torchvision"):
        main(["--help"])


def test_mean_line_handles_fractional_prizes(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    inst = Instance(np.zeros(2), np.array([[0.3, 0.4], [0.6, 0.8]]), 1, 3.0, np.array([0.25, 1.5]))
    inst = inst.with_name("p")
    save_instances(tmp_path / "i.json", [inst, inst.with_name("q")])
    objective, lengths = evaluate_routes(inst, [[0, 1]])
    save_solutions(
        tmp_path / "s.json",
        [
            Solution("p", "m", ((0, 1),), objective, lengths),
            Solution("q", "m", ((1,),), 1.5, (2.0,)),
        ],
    )
    out = run_ok(["check", str(tmp_path / "i.json"), str(tmp_path / "s.json")], capsys)
    assert out.splitlines()[0] == "p\t1.75\tok"
    assert out.splitlines()[1] == "q\t1.5\tok"
    assert out.splitlines()[2].startswith(f"mean objective {math.fsum([1.75, 1.5]) / 2:.10g}")
