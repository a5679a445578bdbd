"""``python -m benchmarks.paired``: paired differences by hand, input mistakes in one line."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from models.problem.checker import evaluate_routes
from models.problem.generate import generate_instances
from models.problem.instance import Solution
from models.problem.io import save_solutions

ROOT = Path(__file__).resolve().parents[2]


def _solutions(path: Path, tasks_per_route: list[int]) -> None:
    """One route of the first k tasks per instance (k from the list), checked lengths."""
    insts = generate_instances(10, 2, 3, 7)
    sols = []
    for inst, k in zip(insts, tasks_per_route, strict=True):
        routes = (tuple(range(k)), ())
        objective, lengths = evaluate_routes(inst, routes)
        sols.append(Solution(inst.name, "hand", routes, objective, lengths, 0.0))
    save_solutions(path, sols)


def _run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "benchmarks.paired", *args],
        cwd=ROOT, capture_output=True, text=True, timeout=120,
    )  # fmt: skip


def test_paired_differences_by_hand(tmp_path):
    _solutions(tmp_path / "a.jsonl", [1, 1, 1])
    _solutions(tmp_path / "b.jsonl", [2, 1, 3])  # differences 1, 0, 2: mean 1, SE 1/sqrt(3)
    proc = _run("--solutions", str(tmp_path), "--against", "a", "--grid", "10", "2", "3", "7")
    assert proc.returncode == 0, proc.stderr
    assert "| b | +1.000 | 0.577 |" in proc.stdout.splitlines()


def test_a_missing_column_is_one_line(tmp_path):
    proc = _run("--solutions", str(tmp_path), "--against", "a", "--grid", "10", "2", "3", "7")
    assert proc.returncode == 1
    assert proc.stderr.strip() == f"--against a: no a.jsonl in {tmp_path}"
