"""The README's ``make run`` job (pipeline.cli.demo) end to end, on a micro ITS config:
a local Ray, the coordinator, shards, MLflow, the registry and the checked table."""

from __future__ import annotations

import inspect
import json
from pathlib import Path

import pytest
from testkit import MICRO_TOML

from models.problem.checker import check_all
from models.problem.io import load_instances, load_solutions
from pipeline.cli import demo

pytestmark = pytest.mark.distributed

MICRO = MICRO_TOML.read_text()


def test_make_run_defaults_are_the_repository_paths() -> None:
    params = inspect.signature(demo.demo).parameters
    assert params["out"].default == demo.ROOT / "runs" / "demo"
    assert params["config"].default == demo.ROOT / "configs" / "its_u4_n20_tiny.toml"
    assert params["config"].default.is_file()


def test_demo_trains_registers_solves_and_tabulates(
    local_ray, tracking_uri: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    config = tmp_path / "micro.toml"
    # As configs/its_u4_n20_tiny.toml: one registered version per demo run.
    config.write_text(MICRO + "register_improvements = false\n", encoding="utf-8")
    out = tmp_path / "demo"
    assert demo.demo(out=out, config=config, count=4, tracking_uri=tracking_uri) == 0
    record = json.loads((out / "store" / "runs" / "demo" / "progress.json").read_text())
    assert [r["why"] for r in record["registered"]] == ["end of training"]
    printed = capsys.readouterr().out
    assert "finished at step" in printed
    table = [line for line in printed.splitlines() if line.startswith("| ") and "%" in line]
    assert [row.split("|")[1].strip() for row in table] == [
        "DL-DRL greedy",
        "DL-DRL sampling(128)",
        "K-means+VND",
        "OR-Tools",
    ]
    assert min(float(row.split("|")[3].strip("% ")) for row in table) == 0.0  # best row
    instances = load_instances(out / "u2-n8-test.json")
    assert len(instances) == 4
    # One solutions file per table row, named by the method's first word and the row.
    solutions = sorted(out.glob("solutions-*.json"))
    assert [p.name for p in solutions] == [
        "solutions-dl-drl-0.json",
        "solutions-dl-drl-1.json",
        "solutions-k-means+vnd-2.json",
        "solutions-or-tools-3.json",
    ]
    for sols in solutions:
        checked = check_all(instances, load_solutions(sols))
        assert len(checked) == len(instances)
        assert all(c.feasible for c in checked), sols.name

    # A second run finds the finished run and does not train again.
    progress = (out / "store" / "runs" / "demo" / "progress.json").read_bytes()
    assert demo.demo(out=out, config=config, count=4, tracking_uri=tracking_uri) == 0
    assert "already finished" in capsys.readouterr().out
    assert (out / "store" / "runs" / "demo" / "progress.json").read_bytes() == progress


def test_demo_stops_at_the_first_failing_command(
    tmp_path: Path, tracking_uri: str, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "demo"
    missing = tmp_path / "missing.toml"
    assert demo.demo(out=out, config=missing, tracking_uri=tracking_uri) == 2
    assert "missing.toml" in capsys.readouterr().err
    assert not (out / "store").exists()
