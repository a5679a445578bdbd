"""``python -m benchmarks.continuation_split`` end to end on a small store and grid:
the table of runs, the paired differences by hand, and input mistakes in one line."""

from __future__ import annotations

import csv
import subprocess
import sys
from pathlib import Path

import numpy as np

from models.problem.generate import generate_instances
from models.problem.instance import Instance, Solution
from models.problem.io import save_solutions
from storage.progress import RunProgress, save_progress

ROOT = Path(__file__).resolve().parents[2]
GRID = (10, 2, 4, 7)  # N, V, count, seed


def history(upper_s: float, vals: list[float]) -> list[dict[str, object]]:
    rows: list[dict[str, object]] = []
    for epoch, val in enumerate(vals, start=1):
        rows.append(
            {
                "kind": "train_upper",
                "epoch": epoch,
                "time/train_upper_s": upper_s,
                "upper/val_greedy_objective": val,
            }
        )
        rows.append({"kind": "train_lower", "epoch": epoch, "time/train_lower_s": 2 * upper_s})
    return rows


def nearest_task(instance: Instance) -> Solution:
    """UAV 0 flies to the task nearest the depot and back; the others stay home."""
    dist = np.linalg.norm(instance.tasks - instance.depot, axis=1)
    task = int(dist.argmin())
    assert 2 * dist[task] <= instance.max_distance  # feasible, so the checker keeps it
    routes = ((task,),) + ((),) * (instance.n_uavs - 1)
    lengths = (2 * float(dist[task]),) + (0.0,) * (instance.n_uavs - 1)
    return Solution(instance.name, "one", routes, float(instance.prizes[task]), lengths)


def stay_home(instance: Instance) -> Solution:
    return Solution(instance.name, "home", ((),) * instance.n_uavs, 0.0, (0.0,) * instance.n_uavs)


def split(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "benchmarks.continuation_split", *args],
        cwd=ROOT, capture_output=True, text=True, timeout=300,
    )  # fmt: skip


def make_store(tmp_path: Path) -> str:
    store = str(tmp_path / "store")
    save_progress(store, RunProgress("ref", {}, history=history(10.0, [5.0, 6.0, 7.0])))
    save_progress(store, RunProgress("slow", {}, history=history(40.0, [5.0, 6.5])))
    return store


def test_runs_are_compared_on_normalised_time_with_paired_differences(tmp_path: Path) -> None:
    store = make_store(tmp_path)
    instances = generate_instances(*GRID)
    solutions = tmp_path / "solutions"
    solutions.mkdir()
    save_solutions(solutions / "home.jsonl", [stay_home(i) for i in instances])
    save_solutions(solutions / "one.jsonl", [nearest_task(i) for i in instances])
    # A column on the first two instances only (as PyVRP on a subset) is left out.
    save_solutions(solutions / "part.jsonl", [stay_home(i) for i in instances[:2]])
    out = tmp_path / "out"
    proc = split(
        "--runs", "slow", "ref:4", "--labels", "slow run", "first two epochs",
        "--reference", "ref", "--store", store, "--out", str(out), "--title", "a test",
        "--solutions", str(solutions), "--against", "home", "--grid", *map(str, GRID),
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    # Reference medians: 10 s an upper step, 20 s a lower one, so each epoch counts
    # 30 s whatever its measured time (120 s for the slow run). Times are taken at the
    # last upper epoch's validation: 10 + 20 + 10 s normalised, 40 + 80 + 40 measured.
    assert "reference medians (s): train_upper 10.0, train_lower 20.0" in proc.stdout
    assert "| slow run | 2 | 2 | 0.7 min | 2.7 min | 5.00 | 6.50 (2) | 5.75 |" in proc.stdout
    assert "| first two epochs | 2 | 2 | 0.7 min | 0.7 min | 5.00 | 6.00 (2) | 5.50 |" in (
        proc.stdout
    )
    # Unit prizes: one task more on every instance, with no spread.
    assert "| one | +1.000 | 0.000 |" in proc.stdout
    assert "| part |" not in proc.stdout
    with (out / "curves.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert [(r["arm"], r["normalised_s"]) for r in rows] == [
        ("slow run", "10.0"), ("slow run", "40.0"),
        ("first two epochs", "10.0"), ("first two epochs", "40.0"),
    ]  # fmt: skip
    assert (out / "curves.png").stat().st_size > 0


def test_input_mistakes_are_one_line_errors(tmp_path: Path) -> None:
    store = make_store(tmp_path)
    out = str(tmp_path / "out")
    base = ["--reference", "ref", "--store", store, "--out", out]
    cases = [
        (["--runs", "nope", *base], "no run 'nope' in the store"),
        (["--runs", "ref:9", *base], "ref:9: STEPS must be 1..6, got '9'"),
        (["--runs", "ref", "--labels", "a", "b", *base], "one --labels entry per --runs entry"),
        (["--runs", "ref", "--solutions", out, *base], "give --solutions and --against together"),
    ]
    for args, message in cases:
        proc = split(*args)
        assert proc.returncode != 0, args
        assert message in proc.stderr, (args, proc.stderr)
        assert "Traceback" not in proc.stderr
