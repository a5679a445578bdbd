"""``pipeline/run_its.py`` stopped part-way and resumed from the command line: the
same progress record, the same MLflow run id, a contiguous learning curve, and
input mistakes reported in one line."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from mlflow import MlflowClient

pytestmark = pytest.mark.distributed

REPO = Path(__file__).resolve().parents[2]
MICRO = (REPO / "tests" / "data" / "its_micro.toml").read_text()


def _run(*args: str) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0"}
    return subprocess.run(
        [sys.executable, str(REPO / "pipeline" / "run_its.py"), "--address", "local", *args],
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )


def test_a_stopped_run_resumes_with_the_same_mlflow_run(tmp_path: Path, tracking_uri: str):
    config = tmp_path / "micro.toml"
    config.write_text(MICRO, encoding="utf-8")
    store = tmp_path / "store"
    common = ["--store", str(store), "--tracking-uri", tracking_uri]
    first = _run("--config", str(config), "--run-id", "r1", "--max-steps", "4", *common)
    assert first.returncode == 0, first.stderr[-2000:]
    assert "resume with: python pipeline/run_its.py --resume r1" in first.stdout
    progress = json.loads((store / "runs" / "r1" / "progress.json").read_text())
    assert progress["cursor"] == 4
    assert progress["status"] == "running"
    run_id = progress["tracking_run_id"]

    again = _run("--resume", "r1", *common)
    assert again.returncode == 0, again.stderr[-2000:]
    done = json.loads((store / "runs" / "r1" / "progress.json").read_text())
    assert done["status"] == "finished"
    assert done["tracking_run_id"] == run_id
    assert [r["step"] for r in done["history"]] == list(range(done["total_steps"]))
    client = MlflowClient(tracking_uri=tracking_uri)
    assert client.get_run(run_id).info.status == "FINISHED"
    steps = [m.step for m in client.get_metric_history(run_id, "upper/cost")]
    assert steps == sorted(set(steps))  # every upper epoch once, none repeated
    assert len(steps) == sum(r["kind"] == "train_upper" for r in done["history"])


def test_input_mistakes_are_one_line_errors(tmp_path: Path, tracking_uri: str):
    bad = _run("--resume", "nope", "--store", str(tmp_path / "s"), "--tracking-uri", tracking_uri)
    assert bad.returncode == 2
    assert bad.stderr.strip().splitlines() == [
        f"run_its.py: error: --resume nope: no such run in {tmp_path / 's'} (runs: none)"
    ]
    rel = _run("--config", str(REPO / "configs" / "its_u4_n20_tiny.toml"), "--store", "rel/dir")
    assert rel.returncode == 2
    assert "must be an absolute path" in rel.stderr
    assert "Traceback" not in rel.stderr
