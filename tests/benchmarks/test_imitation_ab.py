"""benchmarks/imitation_ab.py runs each arm through the ITS executor (micro config)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from models.configs import load_config
from pipeline.config import ITSRunConfig
from pipeline.its.local import run_its_local

ROOT = Path(__file__).resolve().parents[2]
CONFIG = ROOT / "tests" / "data" / "its_imitate_micro.toml"


def test_one_upper_and_one_lower_arm(tmp_path: Path) -> None:
    start = tmp_path / "start" / "run.pt"
    run_its_local(load_config(CONFIG, ITSRunConfig), start, progress=False, max_steps=3)
    cmd = [sys.executable, "-m", "benchmarks.imitation_ab", "--config", str(CONFIG),
           "--upper-from", str(start), "--out", str(tmp_path / "ab"),
           "--arms", "policy-nearest", "both"]  # fmt: skip
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    rows = [json.loads(line) for line in proc.stdout.splitlines()]
    assert [r["arm"] for r in rows] == ["policy-nearest", "both"]
    for r in rows:
        assert len(r["val_greedy"]) == 1
        assert r["last_loss"] > 0
