"""``python -m benchmarks.allocation_gap`` on uniform instances with a shipped model:
every number comes from checked solutions, and the best of 8 lower routes of the
same allocation never executes fewer tasks than its greedy routes."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from benchmarks.allocation_gap import main, measure
from pipeline.its.local import load_dldrl_models

ROOT = Path(__file__).resolve().parents[2]
MODEL = ROOT / "checkpoints" / "dldrl-u4-n80.pt"


def test_uniform_instances_of_the_models_fleet():
    r = measure(load_dldrl_models(str(MODEL)), 4, 3, 5, 0.05, tasks=30)
    assert r["uavs"] == 4
    assert r["dldrl"] <= r["lower_aug8"]  # copy 0 of every subset is the subset itself
    assert 0 <= r["idle"] <= 4
    # A task count no method can exceed.
    assert max(r["dldrl"], r["lower_aug8"], r["rerouted"], r["pyvrp"]) <= 30


@pytest.fixture
def threads():
    """``main`` sets torch to one thread, as a benchmark should; the test process
    gets its own count back."""
    before = torch.get_num_threads()
    yield
    torch.set_num_threads(before)


def test_the_table_from_the_command_line(capsys, threads):
    args = ["--model", str(MODEL), "--tasks", "20", "--count", "2", "--subset-time", "0.05"]
    assert main(args) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith("| V | DL-DRL greedy | same allocation, best of 8 lower routes |")
    assert lines[2].startswith("| 4 | ")


@pytest.mark.parametrize(
    ("args", "message"),
    [((), "allocates to V = 4; give --tasks N"), (("--tasks", "20", "--uavs", "6"), "V = 4 only")],
)
def test_a_paper_model_needs_its_own_fleet_and_a_task_count(args, message, threads):
    with pytest.raises(SystemExit, match=message):
        main(["--model", str(MODEL), *args])
