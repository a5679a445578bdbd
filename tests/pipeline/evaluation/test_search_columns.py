"""The search and decode options of learned columns, from ``dldrl solve`` and from
a grid: ``--augment``, the lower layer's copies, samples and ``--lower-top``, PyVRP's
polish and refinement. Every solution passes the checker, none loses a task against
the plain decode it starts from, and bad keys are one-line errors naming the entry."""

from __future__ import annotations

import pytest
from evaluation_cli import bad_grid, read_csv
from testkit import run_cli

from models.adapter import LowerDecode
from models.problem.checker import check_all
from models.problem.generate import generate_instances
from models.problem.io import load_solutions, save_instances
from pipeline.evaluation.grid import load_grid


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
        code, _, err = run_cli([*base, *extra, "--out", str(out)])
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
        code, _, err = run_cli([*base, *extra, "--out", str(out)])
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
        code, _, err = run_cli([*base, *extra, "--out", str(tmp_path / "bad.json")])
        assert code == 2
        assert message in err
        assert "Traceback" not in err
    ortools = ["solve", str(inst), "--method", "ortools", "--lower-samples", "2"]
    code, _, err = run_cli([*ortools, "--out", str(tmp_path / "bad.json")])
    assert code == 2
    assert (
        "lower_augment, lower_samples and lower_top apply to dl-drl, dl-drl-i, not ortools" in err
    )
    assert not (tmp_path / "bad.json").exists()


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
    code, _, err = run_cli(argv)
    assert code == 0, err
    cells = {c["column"]: c for c in read_csv(out / "cells.csv")}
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
    code, err = bad_grid(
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
    code, _, err = run_cli(argv)
    assert code == 0, err
    cells = {c["column"]: c for c in read_csv(out / "cells.csv")}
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
    code, err = bad_grid(tmp_path, f'tasks = [10]\n[[methods]]\nmethod = "ortools"\n{body}\n')
    assert code == 2
    assert "methods[0] (ortools)" in err
    assert message in err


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
