"""``pipeline/run_its.py`` stopped part-way and resumed from the command line: the
same progress record, the same MLflow run id, a contiguous learning curve, and
input mistakes reported in one line."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from mlflow import MlflowClient

from pipeline.cli.main import main as dldrl
from pipeline.its.local import load_dldrl_models
from pipeline.tracking.registry import register_model, versions_of_run
from pipeline.tracking.run_tracker import missing_registrations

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
    # The actors' progress lines reach a pipe as plain text, without colour codes.
    assert "(ITSCoordinator pid=" in first.stdout + first.stderr
    assert "\x1b[" not in first.stdout + first.stderr
    progress = json.loads((store / "runs" / "r1" / "progress.json").read_text())
    assert progress["cursor"] == 4
    assert progress["status"] == "running"
    run_id = progress["tracking_run_id"]
    shipped = tmp_path / "shipped"
    ship = ["--store", str(store), "--run", "r1", "--name", "m", "--config-file", "micro.toml",
            "--out", str(shipped)]  # fmt: skip
    assert dldrl(["ship", *ship]) == 2  # not finished: nothing shipped
    assert not shipped.exists()
    # What a stop in the middle of a registration leaves: a version MLflow holds for
    # this run that the record does not list. The resume lists it again.
    assert progress["registered"] == missing_registrations(
        progress["registered"], versions_of_run(tracking_uri, "dldrl-u2-n8", run_id)
    )
    any_model = str(REPO / "checkpoints" / "dldrl-u4-n80.pt")
    tags = {"step": "4", "why": "baseline improvement"}
    lost = register_model(tracking_uri, run_id, any_model, "dldrl-u2-n8", tags=tags)

    again = _run("--resume", "r1", *common)
    assert again.returncode == 0, again.stderr[-2000:]
    done = json.loads((store / "runs" / "r1" / "progress.json").read_text())
    assert {"name": "dldrl-u2-n8", "version": lost, "step": 4, "why": "baseline improvement"} in (
        done["registered"]
    )
    assert [r["version"] for r in done["registered"]] == [
        v["version"] for v in versions_of_run(tracking_uri, "dldrl-u2-n8", run_id)
    ]
    assert done["status"] == "finished"
    assert done["tracking_run_id"] == run_id
    assert [r["step"] for r in done["history"]] == list(range(done["total_steps"]))
    client = MlflowClient(tracking_uri=tracking_uri)
    assert client.get_run(run_id).info.status == "FINISHED"
    steps = [m.step for m in client.get_metric_history(run_id, "upper/objective")]
    assert steps == sorted(set(steps))  # every upper epoch once, none repeated
    assert len(steps) == sum(r["kind"] == "train_upper" for r in done["history"])

    # The finished run ships as checkpoints/ holds it: the exported model, its
    # metadata computed from the record, and the record's history as the curve.
    assert dldrl(["ship", *ship]) == 0
    assert (shipped / "m.pt").read_bytes() == (store / "runs" / "r1" / "model.pt").read_bytes()
    meta = json.loads((shipped / "m.json").read_text())
    uppers = [r for r in done["history"] if r["kind"] == "train_upper"]
    assert meta["upper_epochs"] == len(uppers) == done["config"]["its"]["epochs"]
    assert meta["upper_instances_seen"] == len(uppers) * done["config"]["upper"]["epoch_size"]
    lowers = [r for r in done["history"] if r["kind"] in ("train_lower", "pretrain_lower")]
    assert meta["lower_subsets_seen"] == sum(
        r.get("lower/subsets", done["config"]["lower"]["epoch_size"]) for r in lowers
    )
    assert meta["final_val_greedy_objective"] == uppers[-1]["upper/val_greedy_objective"]
    assert meta["wall_s"] == round(done["wall_s"], 1)
    assert meta["config"]["problem"] == done["config"]["problem"]
    curve = [json.loads(line) for line in (shipped / "m.curve.jsonl").read_text().splitlines()]
    assert curve == done["history"]
    assert load_dldrl_models(shipped / "m.pt")[0].n_uavs == meta["n_uavs"]

    # The pair with the best greedy validation is a version of its own, @best-val,
    # exported at that step, and ships with --pick best-val.
    vals = [r["upper/val_greedy_objective"] for r in uppers]
    best = client.get_model_version_by_alias("dldrl-u2-n8", "best-val")
    assert "best validation" in best.tags["why"]
    best_step = int(best.tags["step"])
    assert done["history"][best_step - 1]["upper/val_greedy_objective"] == max(vals)
    assert dldrl(["ship", *ship, "--name", "b", "--pick", "best-val"]) == 0
    best_meta = json.loads((shipped / "b.json").read_text())
    assert best_meta["final_val_greedy_objective"] == max(vals)
    assert best_meta["steps_done"] == f"{best_step} of {done['total_steps']}"
    assert load_dldrl_models(shipped / "b.pt")[0].n_uavs == meta["n_uavs"]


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


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_stops_the_run_cleanly_keeping_its_steps(
    tmp_path: Path, tracking_uri: str, sig: signal.Signals
):
    """Ctrl-C or a scheduler's SIGTERM: one message with the resume command, exit
    130, no traceback or C++ stack, and the finished steps kept for ``--resume``."""
    config = tmp_path / "long.toml"
    config.write_text(MICRO.replace("epochs = 2\n", "epochs = 400\n"), encoding="utf-8")
    store = tmp_path / "store"
    progress = store / "runs" / "r1" / "progress.json"
    env = {**os.environ, "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0"}
    cmd = [sys.executable, str(REPO / "pipeline" / "run_its.py"), "--address", "local",
           "--config", str(config), "--run-id", "r1", "--store", str(store),
           "--tracking-uri", tracking_uri]  # fmt: skip
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 300
        while time.monotonic() < deadline and proc.poll() is None:
            if progress.exists() and json.loads(progress.read_text())["cursor"] >= 3:
                break
            time.sleep(0.5)
        assert proc.poll() is None, "the run ended before it was signalled"
        proc.send_signal(sig)
        out, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, err[-2000:]
    assert "resume with: python pipeline/run_its.py --resume r1" in out
    assert "Traceback" not in out + err
    assert "SIGTERM received" not in out + err
    record = json.loads(progress.read_text())
    assert record["status"] == "running"
    assert record["cursor"] >= 3
    assert [r["step"] for r in record["history"]] == list(range(record["cursor"]))
