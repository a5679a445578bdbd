"""``dldrl evaluate`` end to end, ``dl-drl-i``, and the grid's error messages (the
search and decode options: ``test_search_columns.py``).

The shipped tiny grid runs for real (a process pool of 2, a real sqlite MLflow store,
real files); a rerun must do no work. A second tiny grid adds learned columns (tiny
untrained DL-DRL checkpoints) and a deliberately broken method, whose cell must be
reported as an error rather than as a number.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from evaluation_cli import bad_grid, read_csv
from mlflow import MlflowClient
from testkit import run_cli

from models.problem.checker import check_all
from models.problem.generate import generate_instances
from models.problem.instance import Solution
from models.problem.io import load_instances, load_solutions, save_instances
from pipeline import solvers
from pipeline.evaluation import runner
from pipeline.evaluation.grid import load_grid
from pipeline.evaluation.report import gaps
from pipeline.evaluation.runner import CellResult

TINY = Path(__file__).resolve().parents[3] / "configs" / "eval" / "tiny.toml"


def test_tiny_grid_end_to_end_then_resume(tracking_uri, tmp_path, monkeypatch):
    uri = tracking_uri  # a copy of the session's migrated store (tests/conftest.py)
    out = tmp_path / "eval"
    argv = ["evaluate", "--config", str(TINY), "--out", str(out), "--count", "3"]
    code, stdout, err = run_cli([*argv, "--workers", "2", "--tracking-uri", uri, "--quiet"])
    assert code == 0, err
    assert "9 cells solved, 0 from the cache" in stdout
    assert "| U2 | OR-Tools |" in stdout

    cells = read_csv(out / "cells.csv")
    assert len(cells) == 9  # milp at N = 10 only, four other methods at N = 10 and 20
    assert {c["status"] for c in cells} == {"ok"}
    assert {c["workers"] for c in cells if c["method"] != "kmeans-am"} == {"2"}
    for n in ("10", "20"):
        row = [c for c in cells if c["N"] == n]
        best = max(float(c["obj"]) for c in row)
        for c in row:  # eq. 20 against the best of the row set; the best has gap 0
            assert float(c["gap %"]) == pytest.approx((best - float(c["obj"])) / best * 100)
        assert min(float(c["gap %"]) for c in row) == 0.0
    # Every objective in the table is the checker's, recomputed here from the files.
    for c in cells:
        v, n = int(c["V"]), int(c["N"])
        insts = generate_instances(n, v, 3, 1234)
        sols = load_solutions(out / "solutions" / f"u{v}-n{n}-{c['column']}.jsonl")
        results = check_all(insts, sols)
        assert all(r.feasible for r in results)
        assert float(c["obj"]) == pytest.approx(sum(r.objective for r in results) / 3)
        assert float(c["time s"]) >= 0
    (milp,) = [c for c in cells if c["method"] == "milp"]
    assert float(milp["bound"]) >= float(milp["obj"]) - 1e-6

    table = (out / "table.md").read_text()
    assert "Gap: eq. (20)" in table
    assert "2 worker process(es)" in table
    assert "mean proven bound" in table
    wide = read_csv(out / "table.csv")
    ortools = next(r for r in wide if r["column"] == "or-tools")
    assert float(ortools["N20 obj"]) == float(
        next(c["obj"] for c in cells if c["column"] == "or-tools" and c["N"] == "20")
    )
    assert (out / "generalisation.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"

    client = MlflowClient(tracking_uri=uri)
    exp = client.get_experiment_by_name("dldrl-eval")
    (run,) = client.search_runs([exp.experiment_id])
    assert run.info.status == "FINISHED"
    assert run.data.params["tasks"] == "10,20"
    assert run.data.params["count"] == "3"
    for c in cells:
        key = f"obj/U2/N{c['N']}/{c['column']}"
        assert run.data.metrics[key] == pytest.approx(float(c["obj"]))
    assert "bound/U2/N10/highs-1s" in run.data.metrics
    artifacts = {a.path for a in client.list_artifacts(run.info.run_id)}
    assert {"table.md", "table.csv", "cells.csv", "generalisation.png"} <= artifacts

    # Resume: every cell is cached, so nothing may be solved and no cache file rewritten.
    stamps = {p: p.stat().st_mtime_ns for p in (out / "cells").iterdir()}
    assert len(stamps) == 9

    def no_work(*_args, **_kwargs):
        raise AssertionError("a cached cell was solved again")

    monkeypatch.setattr(runner, "solve_one", no_work)
    monkeypatch.setattr(runner, "solve_batch", no_work)
    code, stdout, err = run_cli([*argv, "--tracking-uri", uri, "--quiet"])
    assert code == 0, err
    assert "0 cells solved, 9 from the cache" in stdout
    assert {p: p.stat().st_mtime_ns for p in (out / "cells").iterdir()} == stamps
    assert read_csv(out / "cells.csv") == [{**c, "cached": "1"} for c in cells]
    assert len(client.search_runs([exp.experiment_id])) == 2  # one run per evaluation


def test_dldrl_i_takes_only_independent_checkpoints(checkpoints, tmp_path):
    inst = tmp_path / "inst.json"
    save_instances(inst, generate_instances(8, 2, 3, 5))
    base = ["solve", str(inst), "--out", str(tmp_path / "s.json")]
    code, _, err = run_cli([*base, "--method", "dl-drl-i", "--model", str(checkpoints["its"])])
    assert code == 2
    assert "its.variant = 'independent'" in err
    assert "was trained with its.variant = 'its'" in err
    assert "use --method dl-drl" in err
    assert "Traceback" not in err
    for method, ckpt in (("dl-drl-i", "independent"), ("dl-drl", "independent")):
        argv = [*base, "--method", method, "--model", str(checkpoints[ckpt])]
        code, _, err = run_cli([*argv, "--decode", "sampling", "--samples", "4"])
        assert code == 0, err
        sols = load_solutions(tmp_path / "s.json")
        assert {s.method for s in sols} == {f"{method}-sampling4"}
        assert all(r.feasible for r in check_all(load_instances(inst), sols))


GRID = """\
title = "learned"
uavs = [2]
tasks = [6, 8]
count = 2

[[methods]]
method = "dl-drl"
model = "{its}"
decode = ["greedy", "sampling"]
samples = 4

[[methods]]
method = "dl-drl-i"
model = "{independent}"
tasks = [8]

[[methods]]
method = "kmeans-vnd"
label = "broken"
"""


def test_learned_columns_and_an_infeasible_cell(checkpoints, tmp_path, monkeypatch):
    grid = tmp_path / "grid.toml"
    grid.write_text(GRID.format(**{k: str(v) for k, v in checkpoints.items()}))

    def broken(instances, args):
        # Visits task 0 twice and claims an objective it did not earn.
        return [Solution(i.name, "broken", ((0, 0),), 5.0, (0.0,)) for i in instances]

    monkeypatch.setitem(solvers.METHODS, "kmeans-vnd", broken)
    out = tmp_path / "eval"
    argv = ["evaluate", "--config", str(grid), "--out", str(out), "--no-mlflow", "--quiet"]
    code, _, err = run_cli(argv)
    assert code == 1
    assert "cell U2 N6 'broken' failed" in err
    assert "visited twice" in err
    cells = {(c["column"], c["N"]): c for c in read_csv(out / "cells.csv")}
    assert cells["broken", "6"]["status"] == "error"
    assert cells["broken", "6"]["obj"] == ""  # an error, not a number
    assert cells["dl-drl-greedy", "6"]["trained N"] == "6"  # read from the checkpoint
    assert ("dl-drl-i", "6") not in cells
    ok = [c for c in cells.values() if c["status"] == "ok"]
    assert len(ok) == 5
    for n in ("6", "8"):
        assert min(float(c["gap %"]) for c in ok if c["N"] == n) == 0.0
    table = (out / "table.md").read_text()
    assert "| U2 | broken | error |" in table
    assert "| U2 | DL-DRL (Sampling) |" in table
    # The broken cell is not cached: a rerun retries it and only it.
    assert len(list((out / "cells").iterdir())) == 5


@pytest.mark.parametrize(
    ("body", "message"),
    [
        ('tasks = [10]\n[[methods]]\nmethod = "foo"\n', "unknown method 'foo'"),
        ('tasks = [0]\n[[methods]]\nmethod = "ortools"\n', "tasks must be >= 1, got 0"),
        ('tasks = ["ten"]\n[[methods]]\nmethod = "ortools"\n', "tasks must be integers"),
        ("tasks = [10]\n", "at least one [[methods]]"),
        ('tasks = [10]\n[[methods]]\nmethod = "ortools"\nspeed = 2\n', "unknown key(s) ['speed']"),
        ('tasks = [80]\n[[methods]]\nmethod = "milp"\n', "will not finish for N = 80"),
        ('tasks = [10]\n[[methods]]\nmethod = "dl-drl"\n', "needs model"),
        (
            'tasks = [10]\n[[methods]]\nmethod = "ortools"\n[[methods]]\nmethod = "ortools"\n',
            "distinct labels",
        ),
        ("tasks = [10\n", "not valid TOML"),
    ],
    ids=["method", "n-zero", "n-string", "no-methods", "key", "milp-n", "model", "dup", "toml"],
)
def test_bad_grids_are_one_line_errors(tmp_path, body, message):
    code, err = bad_grid(tmp_path, body)
    assert code == 2
    assert err.startswith("dldrl: error: bad.toml") or err.startswith("dldrl: error: grid file")
    assert message in err
    assert not (tmp_path / "o").exists()


def test_a_model_that_does_not_resolve_fails_naming_its_cell_before_any_work(tmp_path):
    body = (
        'tasks = [10]\nuavs = [2]\ncount = 1\n[[methods]]\nmethod = "ortools"\n'
        '[[methods]]\nmethod = "dl-drl"\nmodel = "models:/dldrl-u{V}-n{N}@champion"\n'
    )
    code, err = bad_grid(tmp_path, body)
    assert code == 2
    assert "cell U2 N10 'DL-DRL (Greedy)'" in err
    assert "models:/dldrl-u2-n10@champion" in err
    assert not (tmp_path / "o" / "cells").exists()  # preflight: not even ortools ran


def test_gap_is_eq_20_against_the_best_of_the_row():
    def cell(key: str, n: int, objs: list[float], status: str = "ok") -> CellResult:
        return CellResult(2, n, key, key, "x", status, objectives=objs, key=key)

    cells = [
        cell("a", 10, [10.0, 10.0]),
        cell("b", 10, [8.0, 8.0]),
        cell("c", 10, [20.0], status="error"),  # failed cells take no part
        cell("d", 20, [0.0]),
    ]
    assert gaps(cells) == {"a": 0.0, "b": 20.0, "d": 0.0}


@pytest.mark.parametrize("path", sorted((TINY.parent).glob("*.toml")), ids=lambda p: p.name)
def test_every_shipped_grid_loads(path: Path) -> None:
    grid = load_grid(path)
    assert grid.columns
