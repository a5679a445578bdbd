"""``benchmarks/device_check.sh --dry-run``: the GPU check's CPU rehearsal, as CI runs it."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

from pipeline.its.local import load_dldrl_models

ROOT = Path(__file__).resolve().parents[2]


def test_device_check_dry_run_writes_every_result(tmp_path: Path) -> None:
    out = tmp_path / "out"
    env = {**os.environ, "PYTHON": sys.executable}
    proc = subprocess.run(
        ["bash", "benchmarks/device_check.sh", "--dry-run", str(out)],
        cwd=ROOT, env=env, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "device_check: done" in proc.stdout
    assert "cpu only" in (out / "env.txt").read_text()
    assert "skipped" in (out / "tests.log").read_text()  # no CUDA here
    speeds = [json.loads(line) for line in (out / "train_speed.jsonl").read_text().splitlines()]
    assert [s["layer"] for s in speeds] == ["upper", "lower"]
    curve = (out / "device-u4-n80.curve.jsonl").read_text().splitlines()
    assert curve
    row = json.loads(curve[-1])
    assert {"wall_s", "instances", "val_objective", "inst_per_s", "precision"} <= set(row)
    upper, _, _ = load_dldrl_models(out / "device-u4-n80.pt")
    assert upper.n_uavs == 4


def test_device_check_without_cuda_refuses_the_gpu_run(tmp_path: Path) -> None:
    env = {**os.environ, "PYTHON": sys.executable, "CUDA_VISIBLE_DEVICES": ""}
    proc = subprocess.run(
        ["bash", "benchmarks/device_check.sh", str(tmp_path / "o")],
        cwd=ROOT, env=env, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert proc.returncode == 2
    assert "no CUDA device" in proc.stderr


def test_device_check_usage() -> None:
    proc = subprocess.run(
        ["bash", "benchmarks/device_check.sh"], cwd=ROOT, capture_output=True, text=True
    )
    assert proc.returncode == 2
    assert "usage" in proc.stderr
