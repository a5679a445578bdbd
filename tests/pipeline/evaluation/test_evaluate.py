"""``dldrl evaluate`` end to end, ``dl-drl-i``, and the grid's error messages.

The shipped tiny grid runs for real (a process pool of 2, a real sqlite MLflow store,
real files); a rerun must do no work. A second tiny grid adds learned columns (tiny
untrained DL-DRL checkpoints) and a deliberately broken method, whose cell must be
reported as an error rather than as a number.
"""

from __future__ import annotations

import contextlib
import csv
import io
from pathlib import Path

import pytest
import torch
from mlflow import MlflowClient

from models.adapter import LowerDecode
from models.configs import from_dict, to_dict
from models.lower.attention_model import AttentionModel
from models.problem.checker import check_all
from models.problem.generate import generate_instances
from models.problem.instance import Solution
from models.problem.io import load_instances, load_solutions, save_instances
from models.upper.allocation_model import AllocationPolicy
from pipeline import solvers
from pipeline.cli.main import main
from pipeline.config import ITSRunConfig
from pipeline.evaluation import runner
from pipeline.evaluation.grid import load_grid
from pipeline.evaluation.report import gaps
from pipeline.evaluation.runner import CellResult
from storage.checkpoints import save_checkpoint

TINY = Path(__file__).resolve().parents[3] / "configs" / "eval" / "tiny.toml"


def _run(argv: list[str]) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(argv)
    return code, out.getvalue(), err.getvalue()


def _read_csv(path: Path) -> list[dict[str, str]]:
    with path.open(newline="", encoding="utf-8") as f:
        return list(csv.DictReader(f))


def test_tiny_grid_end_to_end_then_resume(tracking_uri, tmp_path, monkeypatch):
    uri = tracking_uri  # a copy of the session's migrated store (tests/conftest.py)
    out = tmp_path / "eval"
    argv = ["evaluate", "--config", str(TINY), "--out", str(out), "--count", "3"]
    code, stdout, err = _run([*argv, "--workers", "2", "--tracking-uri", uri, "--quiet"])
    assert code == 0, err
    assert "9 cells solved, 0 from the cache" in stdout
    assert "| U2 | OR-Tools |" in stdout

    cells = _read_csv(out / "cells.csv")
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
    wide = _read_csv(out / "table.csv")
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
    code, stdout, err = _run([*argv, "--tracking-uri", uri, "--quiet"])
    assert code == 0, err
    assert "0 cells solved, 9 from the cache" in stdout
    assert {p: p.stat().st_mtime_ns for p in (out / "cells").iterdir()} == stamps
    assert _read_csv(out / "cells.csv") == [{**c, "cached": "1"} for c in cells]
    assert len(client.search_runs([exp.experiment_id])) == 2  # one run per evaluation


def _dldrl_checkpoint(path: Path, variant: str) -> Path:
    """An untrained micro DL-DRL checkpoint (V = 2, trained-at N = 6) of an ITS variant."""
    cfg = from_dict(
        ITSRunConfig,
        {
            "problem": {"n_tasks": 6, "n_uavs": 2},
            "upper_model": {"n_uavs": 2, "embed_dim": 16, "n_heads": 2, "n_layers": 1,
                            "ff_hidden": 32},
            "lower_model": {"embed_dim": 16, "n_heads": 2, "n_layers": 1, "ff_hidden": 32},
            "its": {"variant": variant},
        },
    )  # fmt: skip
    torch.manual_seed(0)
    payload = {
        "layer": "dldrl",
        "run_config": to_dict(cfg),
        "upper_config": to_dict(cfg.upper_model),
        "lower_config": to_dict(cfg.lower_model),
        "upper": AllocationPolicy(cfg.upper_model).state_dict(),
        "lower": AttentionModel(cfg.lower_model).state_dict(),
    }
    return save_checkpoint(path, payload)


@pytest.fixture(scope="module")
def checkpoints(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("ckpt")
    return {
        "its": _dldrl_checkpoint(root / "its.pt", "its"),
        "independent": _dldrl_checkpoint(root / "independent.pt", "independent"),
    }


def test_dldrl_i_takes_only_independent_checkpoints(checkpoints, tmp_path):
    inst = tmp_path / "inst.json"
    save_instances(inst, generate_instances(8, 2, 3, 5))
    base = ["solve", str(inst), "--out", str(tmp_path / "s.json")]
    code, _, err = _run([*base, "--method", "dl-drl-i", "--model", str(checkpoints["its"])])
    assert code == 2
    assert "its.variant = 'independent'" in err
    assert "was trained with its.variant = 'its'" in err
    assert "use --method dl-drl" in err
    assert "Traceback" not in err
    for method, ckpt in (("dl-drl-i", "independent"), ("dl-drl", "independent")):
        argv = [*base, "--method", method, "--model", str(checkpoints[ckpt])]
        code, _, err = _run([*argv, "--decode", "sampling", "--samples", "4"])
        assert code == 0, err
        sols = load_solutions(tmp_path / "s.json")
        assert {s.method for s in sols} == {f"{method}-sampling4"}
        assert all(r.feasible for r in check_all(load_instances(inst), sols))


@pytest.mark.parametrize("precision", ["fp32", "bf16"])
def test_solve_augmented_then_refined_from_the_command_line(checkpoints, tmp_path, precision):
    """--augment 8 is never worse than greedy; --refine never loses a task; both checked."""
    insts = generate_instances(12, 2, 4, 6)
    inst = tmp_path / "inst.json"
    save_instances(inst, insts)
    base = ["solve", str(inst), "--method", "dl-drl", "--model", str(checkpoints["its"])]
    base += ["--precision", precision]
    got = {}
    for name, extra in (
        ("greedy", []),
        ("aug", ["--augment", "8"]),
        ("refined", ["--augment", "8", "--refine", "pyvrp", "--refine-time", "0.05"]),
    ):
        out = tmp_path / f"{name}.json"
        code, _, err = _run([*base, *extra, "--out", str(out)])
        assert code == 0, err
        got[name] = load_solutions(out)
        assert all(r.feasible for r in check_all(insts, got[name]))
    assert {s.method for s in got["aug"]} == {"dl-drl-aug8"}
    assert {s.method for s in got["refined"]} == {"dl-drl-aug8 → PyVRP 0.05 s"}
    for g, a, r in zip(got["greedy"], got["aug"], got["refined"], strict=True):
        assert g.objective <= a.objective <= r.objective


def test_solve_with_lower_copies_and_samples_from_the_command_line(checkpoints, tmp_path):
    """--lower-augment 8 is never worse than greedy on the same allocation; with
    --lower-samples every route is still checked; bad values exit 2 in one line."""
    insts = generate_instances(16, 2, 4, 8)
    inst = tmp_path / "inst.json"
    save_instances(inst, insts)
    base = ["solve", str(inst), "--method", "dl-drl", "--model", str(checkpoints["its"])]
    got = {}
    for name, extra in (
        ("greedy", []),
        ("laug", ["--lower-augment", "8"]),
        ("lsamp", ["--lower-augment", "2", "--lower-samples", "3", "--augment", "2"]),
        ("sampling", ["--decode", "sampling", "--samples", "6"]),
        (
            "ltop",
            ["--decode", "sampling", "--samples", "6", "--lower-augment", "8", "--lower-top", "2"],
        ),
    ):
        out = tmp_path / f"{name}.json"
        code, _, err = _run([*base, *extra, "--out", str(out)])
        assert code == 0, err
        got[name] = load_solutions(out)
        assert all(r.feasible for r in check_all(insts, got[name]))
    assert {s.method for s in got["laug"]} == {"dl-drl-laug8"}
    assert {s.method for s in got["lsamp"]} == {"dl-drl-aug2-laug2-lsampling3"}
    assert {s.method for s in got["ltop"]} == {"dl-drl-sampling6-laug8-ltop2"}
    for g, a in zip(got["greedy"], got["laug"], strict=True):
        assert g.objective <= a.objective
    for g, a in zip(got["sampling"], got["ltop"], strict=True):  # the same allocations
        assert g.objective <= a.objective
    for extra, message in (
        (["--lower-augment", "9"], "lower_augment must be at most 8"),
        (["--lower-top", "2"], "lower_top needs lower_augment > 1 or lower_samples > 0"),
        (["--lower-samples", "-1"], "--lower-samples: must be >= 0"),
    ):
        code, _, err = _run([*base, *extra, "--out", str(tmp_path / "bad.json")])
        assert code == 2
        assert message in err
        assert "Traceback" not in err
    ortools = ["solve", str(inst), "--method", "ortools", "--lower-samples", "2"]
    code, _, err = _run([*ortools, "--out", str(tmp_path / "bad.json")])
    assert code == 2
    assert (
        "lower_augment, lower_samples and lower_top apply to dl-drl, dl-drl-i, not ortools" in err
    )
    assert not (tmp_path / "bad.json").exists()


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
    code, _, err = _run(argv)
    assert code == 1
    assert "cell U2 N6 'broken' failed" in err
    assert "visited twice" in err
    cells = {(c["column"], c["N"]): c for c in _read_csv(out / "cells.csv")}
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


def _bad_grid(tmp_path: Path, body: str) -> tuple[int, str]:
    grid = tmp_path / "bad.toml"
    grid.write_text(body)
    out = tmp_path / "o"
    code, _, err = _run(["evaluate", "--config", str(grid), "--out", str(out), "--no-mlflow"])
    assert "Traceback" not in err
    return code, err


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
    code, err = _bad_grid(tmp_path, body)
    assert code == 2
    assert err.startswith("dldrl: error: bad.toml") or err.startswith("dldrl: error: grid file")
    assert message in err
    assert not (tmp_path / "o").exists()


def test_a_model_that_does_not_resolve_fails_naming_its_cell_before_any_work(tmp_path):
    body = (
        'tasks = [10]\nuavs = [2]\ncount = 1\n[[methods]]\nmethod = "ortools"\n'
        '[[methods]]\nmethod = "dl-drl"\nmodel = "models:/dldrl-u{V}-n{N}@champion"\n'
    )
    code, err = _bad_grid(tmp_path, body)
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


POLISH_GRID = """\
uavs = [2]
tasks = [12]
count = 4

[[methods]]
method = "dl-drl"
label = "DL-DRL (Greedy)"
model = "{its}"

[[methods]]
method = "dl-drl"
label = "DL-DRL (Greedy)"
model = "{its}"
polish = true
"""


def test_a_polish_column_improves_every_solution_of_the_unpolished_one(checkpoints, tmp_path):
    grid = tmp_path / "grid.toml"
    grid.write_text(POLISH_GRID.format(its=checkpoints["its"]))
    out = tmp_path / "eval"
    argv = ["evaluate", "--config", str(grid), "--out", str(out), "--no-mlflow", "--quiet"]
    code, _, err = _run(argv)
    assert code == 0, err
    cells = {c["column"]: c for c in _read_csv(out / "cells.csv")}
    assert set(cells) == {"dl-drl-greedy", "dl-drl-greedy-pyvrp-ls"}
    assert "| U2 | DL-DRL (Greedy) + PyVRP LS |" in (out / "table.md").read_text()
    insts = generate_instances(12, 2, 4, 1234)
    plain = load_solutions(out / "solutions" / "u2-n12-dl-drl-greedy.jsonl")
    polished = load_solutions(out / "solutions" / "u2-n12-dl-drl-greedy-pyvrp-ls.jsonl")
    assert {s.method for s in polished} == {"dl-drl + PyVRP LS"}
    before, after = check_all(insts, plain), check_all(insts, polished)
    assert all(r.feasible for r in before + after)
    # Polish starts from the very solution of the plain column and never loses a task;
    # an untrained model leaves room, so at least one instance gains.
    assert all(a.objective >= b.objective for a, b in zip(after, before, strict=True))
    assert sum(a.objective for a in after) > sum(b.objective for b in before)
    assert len(list((out / "cells").iterdir())) == 2  # two cache keys, not one


def test_polish_must_be_a_boolean(tmp_path):
    code, err = _bad_grid(
        tmp_path, 'tasks = [10]\n[[methods]]\nmethod = "ortools"\npolish = "yes"\n'
    )
    assert code == 2
    assert "methods[0] (ortools).polish: must be true or false, got 'yes'" in err


REFINE_GRID = """\
uavs = [2]
tasks = [12]
count = 3

[[methods]]
method = "dl-drl"
label = "DL-DRL (Greedy)"
model = "{its}"

[[methods]]
method = "dl-drl"
label = "DL-DRL (Greedy)"
model = "{its}"
refine = "pyvrp"
refine_time = [0.05, 0.1]

[[methods]]
method = "kmeans-vnd"
polish = true
"""


def test_refine_columns_expand_per_budget_and_never_lose_a_task(checkpoints, tmp_path):
    grid = tmp_path / "grid.toml"
    grid.write_text(REFINE_GRID.format(its=checkpoints["its"]))
    out = tmp_path / "eval"
    argv = ["evaluate", "--config", str(grid), "--out", str(out), "--no-mlflow", "--quiet"]
    code, _, err = _run(argv)
    assert code == 0, err
    cells = {c["column"]: c for c in _read_csv(out / "cells.csv")}
    assert set(cells) == {
        "dl-drl-greedy",
        "dl-drl-greedy-pyvrp-0.05-s",
        "dl-drl-greedy-pyvrp-0.1-s",
        "k-means-vnd-pyvrp-ls",
    }
    table = (out / "table.md").read_text()
    assert "| U2 | DL-DRL (Greedy) → PyVRP 0.1 s |" in table
    assert "| U2 | K-means+VND + PyVRP LS |" in table
    insts = generate_instances(12, 2, 3, 1234)
    plain = load_solutions(out / "solutions" / "u2-n12-dl-drl-greedy.jsonl")
    refined = load_solutions(out / "solutions" / "u2-n12-dl-drl-greedy-pyvrp-0.1-s.jsonl")
    assert {s.method for s in refined} == {"dl-drl → PyVRP 0.1 s"}
    assert all(r.feasible for r in check_all(insts, plain) + check_all(insts, refined))
    assert all(a.objective >= b.objective for a, b in zip(refined, plain, strict=True))
    # The refined time holds the method's share and the refinement's budget.
    assert all(a.time_s >= 0.1 for a in refined)
    assert len(list((out / "cells").iterdir())) == 4  # one cache key per budget


@pytest.mark.parametrize(
    ("body", "message"),
    [
        ('refine = "ortools"', "refine must be 'pyvrp'"),
        ("refine_time = [0.1, 0.2]", "refine_time lists need refine = 'pyvrp'"),
        ('refine = "pyvrp"\nrefine_time = -1', "refine_time must be a number > 0"),
        ("augment = 8", "augment applies to am, dl-drl, dl-drl-i only"),
        ("lower_augment = 8", "lower_augment applies to dl-drl, dl-drl-i only"),
        ("lower_samples = -1", "lower_samples must be an integer >= 0"),
        ("lower_top = 2", "lower_top applies to dl-drl, dl-drl-i only"),
    ],
)
def test_bad_search_keys_name_the_entry(tmp_path, body, message):
    code, err = _bad_grid(tmp_path, f'tasks = [10]\n[[methods]]\nmethod = "ortools"\n{body}\n')
    assert code == 2
    assert "methods[0] (ortools)" in err
    assert message in err


@pytest.mark.parametrize("path", sorted((TINY.parent).glob("*.toml")), ids=lambda p: p.name)
def test_every_shipped_grid_loads(path: Path) -> None:
    grid = load_grid(path)
    assert grid.columns


def test_lower_decode_keys_label_cache_and_solve_a_column(tmp_path):
    grid = tmp_path / "grid.toml"
    grid.write_text(
        "tasks = [10]\n[[methods]]\nmethod = 'dl-drl'\nmodel = 'm.pt'\n"
        "lower_augment = 8\nlower_samples = 4\nlower_top = 3\n"
        "[[methods]]\nmethod = 'dl-drl'\nmodel = 'm.pt'\n",
        encoding="utf-8",
    )
    lowered, plain = load_grid(grid).columns
    assert lowered.label == "DL-DRL (Greedy, laug 8, lsamp 4, ltop 3)"
    assert lowered.id != plain.id
    settings = lowered.settings(4, 10, "cpu")
    assert (settings["lower_augment"], settings["lower_samples"]) == (8, 4)
    assert settings["lower_top"] == 3
    # A plain column's cache key is what it was before these keys existed.
    assert "lower_augment" not in plain.settings(4, 10, "cpu")
    options = lowered.options(4, 10, "cpu")
    assert options.lower_decode == LowerDecode(8, 4, 3)
