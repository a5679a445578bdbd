"""The metric vocabulary: trainers emit objectives; legacy cost rows migrate."""

from __future__ import annotations

import pytest

from models.training.metrics import LEGACY_COSTS, migrate_row, migrate_series
from models.training.reinforce import EpochStats


def _stats(cost: float, candidate: float | None) -> EpochStats:
    return EpochStats(0, cost, 0.5, 1.0, 1e-4, 100, 2.0, False, None, candidate)


def test_epoch_metrics_are_objectives_larger_is_better():
    m = _stats(-7.25, -7.5).metrics("lower")
    assert m["lower/objective"] == 7.25
    assert m["lower/candidate_eval_objective"] == 7.5
    assert m["lower/instances_per_s"] == 50.0
    assert not any(k.endswith("cost") for k in m)
    assert "lower/candidate_eval_objective" not in _stats(-1.0, None).metrics("lower")


def test_every_legacy_cost_key_maps_into_the_same_namespace():
    for old, new in LEGACY_COSTS.items():
        assert old.split("/")[0] == new.split("/")[0]
        assert old.endswith("cost")
        assert new.endswith("objective")


def test_migrate_row_flips_the_sign_and_keeps_the_rest():
    row = {"step": 3, "upper/cost": -41.5, "upper/loss": 2.0, "baseline/upper_eval_cost": -40.0}
    assert migrate_row(row) == {
        "step": 3,
        "upper/loss": 2.0,
        "upper/objective": 41.5,
        "baseline/upper_eval_objective": 40.0,
    }
    current = {"upper/objective": 9.0, "upper/loss": 1.0}
    assert migrate_row(current) == current


@pytest.mark.parametrize("values", [[(0, -1.0)], [(0, -3.0), (4, -2.5)]])
def test_migrate_series_flips_each_point(values):
    out = migrate_series({"lower/cost": values, "upper/val_greedy_objective": [(1, 5.0)]})
    assert out["lower/objective"] == [(s, -v) for s, v in values]
    assert out["upper/val_greedy_objective"] == [(1, 5.0)]
    assert "lower/cost" not in out
