"""The README's ``make run`` job (pipeline.demo) end to end, on a tiny config."""

from __future__ import annotations

import inspect
from pathlib import Path

import pytest

from models.problem.checker import check_all
from models.problem.io import load_instances, load_solutions
from pipeline import demo
from storage.checkpoints import load_checkpoint

TINY = """\
[problem]
n_tasks = 8

[lower_model]
embed_dim = 32
n_heads = 4
n_layers = 2
ff_hidden = 64

[optim]
lr = 1e-3

[baseline]
kind = "exponential"

[train]
epochs = 2
epoch_size = 128
batch_size = 32
val_size = 64
threads = 1
"""


def test_make_run_defaults_are_the_repository_paths() -> None:
    params = inspect.signature(demo.main).parameters
    assert params["out"].default == demo.ROOT / "runs" / "demo"
    assert params["config"].default == demo.ROOT / "configs" / "pretrain_op20_tiny.toml"
    assert params["config"].default.is_file()
    assert (demo.ROOT / "pipeline" / "demo.py").is_file()


def test_demo_trains_solves_and_checks(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    config = tmp_path / "tiny.toml"
    config.write_text(TINY, encoding="utf-8")
    out = tmp_path / "demo"
    assert demo.main(out=out, config=config) == 0
    printed = capsys.readouterr().out
    commands = [line for line in printed.splitlines() if line.startswith("$ dldrl ")]
    assert [c.split()[2] for c in commands] == ["pretrain", "generate", "solve", "check"]
    assert "(0 failed)" in printed

    ckpt = out / "op20-demo.pt"
    assert load_checkpoint(ckpt)["trainer"]["epoch"] == 2
    instances = load_instances(out / "op20.json")
    solutions = load_solutions(out / "op20-am.json")
    assert len(instances) == 5
    assert {i.n_tasks for i in instances} == {20}
    assert {s.method for s in solutions} == {"am-sampling128"}
    results = check_all(instances, solutions)
    assert all(r.feasible for r in results), [r.errors for r in results]
    assert sum(r.objective for r in results) > 0

    # A second run resumes the finished checkpoint instead of training again.
    before = ckpt.read_bytes()
    assert demo.main(out=out, config=config) == 0
    assert "epoch 0:" not in capsys.readouterr().out
    assert ckpt.read_bytes() == before
    again = load_solutions(out / "op20-am.json")
    assert [s.routes for s in again] == [s.routes for s in solutions]


def test_demo_stops_at_the_first_failing_command(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "demo"
    assert demo.main(out=out, config=tmp_path / "missing.toml") == 2
    assert "missing.toml" in capsys.readouterr().err
    assert sorted(p.name for p in out.iterdir()) == []  # nothing generated or solved
