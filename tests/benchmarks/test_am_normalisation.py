"""``python -m benchmarks.am_normalisation`` on two instances with the shipped model:
the sets are what PyVRP flew, and the table's recalls come from checked solutions."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from benchmarks.am_normalisation import flown_sets, main, recall
from classical.pyvrp_solver import solve_pyvrp
from models.problem.generate import generate_instances
from models.problem.instance import Instance, Solution

ROOT = Path(__file__).resolve().parents[2]
MODEL = ROOT / "checkpoints" / "dldrl-cont2-u4-n80.pt"


def test_each_set_is_one_pyvrp_route_and_a_full_tour_has_recall_one() -> None:
    sets = flown_sets(30, 2, 1, 4, 10.0, 50)
    (inst,) = generate_instances(30, 2, 1, 4)
    flown = [r for r in solve_pyvrp(inst, 10.0, iterations=50).routes if r]
    assert [s.n_tasks for s in sets] == [len(r) for r in flown]
    for s, r in zip(sets, flown, strict=True):
        assert np.array_equal(s.tasks, inst.tasks[sorted(r)])
        assert np.array_equal(s.depot, inst.depot)
        assert (s.n_uavs, s.max_distance) == (1, 2.0)
    # Hand-worked: a tour of both tasks of a 2-task set, and one of a 4-task set's
    # tasks: mean recall (1 + 1/4) / 2, pooled (2 + 1) / 6.
    two = Instance(np.zeros(2), np.array([[0.1, 0.0], [0.1, 0.1]]), 1, 2.0)
    four = Instance(np.zeros(2), np.full((4, 2), 0.2), 1, 2.0)
    tour = Solution("", "am", ((0, 1),), 2.0, (0.1 + 0.1 + np.sqrt(0.02),), 0.0)
    one = Solution("", "am", ((0,),), 1.0, (2 * np.sqrt(0.08),), 0.0)
    assert recall([two, four], [tour, one]) == pytest.approx((0.625, 3 / 6))


@pytest.fixture
def threads():
    """``main`` sets torch to one thread; the test process gets its own count back."""
    before = torch.get_num_threads()
    yield
    torch.set_num_threads(before)


def test_the_table_from_the_command_line(capsys, threads) -> None:
    args = ["--model", str(MODEL), "--tasks", "40", "--count", "2", "--pyvrp-iterations", "50"]
    assert main(args) == 0
    out = capsys.readouterr().out
    assert out.startswith("CPU: ")
    lines = out.splitlines()
    assert "| normalisation | mean recall | pooled recall | mean D shown | s per set |" in lines
    row = next(line for line in lines if line.startswith("| range (--method am) |"))
    # Any subset of a unit-square instance is at most 1 wide: all are shown at D = 2.
    assert row.split("|")[4].strip() == "2.00"
