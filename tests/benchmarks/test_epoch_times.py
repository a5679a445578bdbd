"""benchmarks.epoch_times end to end, small: its rows scale each measured rate to the
paper's 1.28 M-instance epoch, name the allocator, and append to --out."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from benchmarks.epoch_times import EPOCH, PAPER_MIN

ROOT = Path(__file__).resolve().parents[2]


def _run(out: Path, allocator: str) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "DLDRL_ALLOCATOR": allocator}
    cmd = [sys.executable, "-m", "benchmarks.epoch_times", "--batch", "4", "--count", "8"]
    return subprocess.run(
        [*cmd, "--out", str(out)],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )


@pytest.mark.parametrize("allocator", ["system", "jemalloc"])
def test_rows_scale_each_rate_to_the_papers_epoch(tmp_path: Path, allocator: str) -> None:
    out = tmp_path / "rows.jsonl"
    run = _run(out, allocator)
    assert run.returncode == 0, run.stderr
    printed = [json.loads(line) for line in run.stdout.splitlines()]
    assert printed == [json.loads(line) for line in out.read_text().splitlines()]
    # one row per part for each precision measured (bf16 only where the CPU has it)
    assert len(printed) in (3, 6)
    assert {r["part"] for r in printed} == set(PAPER_MIN)
    for row in printed:
        assert row["batch"] == 4
        assert row["inst_per_s"] > 0
        # minutes per epoch are the epoch at the row's rate. Both are rounded to 0.1, and a
        # slow tiny batch (2.7 inst/s, say) makes the rate's rounding worth several percent,
        # so the minutes must lie between those of the rate's rounding bounds.
        rate = row["inst_per_s"]
        fastest, slowest = EPOCH / (rate + 0.05) / 60, EPOCH / max(rate - 0.05, 1e-9) / 60
        assert fastest - 0.05 <= row["min_per_1.28M"] <= slowest + 0.05
        assert row["paper_min_per_1.28M"] == PAPER_MIN[row["part"]]
    # jemalloc is Ray's bundled build, so it is at hand wherever the project installs
    assert {r["allocator"] for r in printed} == {allocator}


def test_a_batch_below_one_is_refused_in_one_line(tmp_path: Path) -> None:
    run = subprocess.run(
        [sys.executable, "-m", "benchmarks.epoch_times", "--batch", "0"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert run.returncode == 2
    assert "--batch 0" in run.stderr
    assert "Traceback" not in run.stderr
