"""The README's ``make run`` job (pipeline.cli.demo) end to end, on a micro ITS config:
a local Ray, the coordinator, shards, MLflow, the registry and the checked table."""

from __future__ import annotations

import inspect
import json
from pathlib import Path

import pytest

from models.problem.checker import check_all
from models.problem.io import load_instances, load_solutions
from pipeline.cli import demo

pytestmark = pytest.mark.distributed

MICRO = (Path(__file__).resolve().parents[2] / "data" / "its_micro.toml").read_text()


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
    for sols in out.glob("solutions-*.json"):
        checked = check_all(instances, load_solutions(sols))
        assert all(c.feasible for c in checked)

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
