"""Registering a retrained lower layer under the accepted upper policy: when the
pair beats what is known on the baseline's evaluation set (``lower_improved``), and
the upper policy the export then takes (the rollout baseline's)."""

from __future__ import annotations

from typing import Any

import pytest
import torch
from testkit import MICRO_TOML

from models.configs import load_config, to_dict
from models.training.baselines import RolloutBaseline, WarmupBaseline
from models.training.layers import UpperLayer, build_models
from pipeline.cli.ship import metadata
from pipeline.config import ITSRunConfig
from pipeline.tracking.run_tracker import lower_improved

KEY = "baseline/upper_eval_objective"


def _accepted(value: float | None) -> dict[str, object]:
    row: dict[str, object] = {"kind": "train_upper", "upper/baseline_updated": 1.0}
    if value is not None:
        row[KEY] = value
    return row


def _refresh(value: float) -> dict[str, object]:
    return {"kind": "refresh_baseline", KEY: value}


REJECTED = {"kind": "train_upper", "upper/baseline_updated": 0.0}
LOWER = {"kind": "train_lower"}


@pytest.mark.parametrize(
    ("history", "value", "expected"),
    [
        # Accepted at 10.0 on the new set: a refresh must beat it, then every refresh since.
        ([_accepted(10.0), LOWER], 10.5, True),
        ([_accepted(10.0), LOWER], 9.5, False),
        ([_accepted(10.0), LOWER], 10.0, False),  # equal is not better
        ([_accepted(10.0), _refresh(10.5), REJECTED, LOWER], 10.4, False),
        ([_accepted(10.0), _refresh(10.5), REJECTED, LOWER], 10.6, True),
        # Values before the last acceptance were on another evaluation set.
        ([_refresh(99.0), _accepted(10.0), LOWER], 10.5, True),
        ([_accepted(12.0), _refresh(13.0), _accepted(10.0), LOWER], 10.5, True),
        # A record from before acceptances carried their value: the refreshes only.
        ([_accepted(None), LOWER], 1.0, True),
        ([_accepted(None), _refresh(5.0), LOWER], 4.0, False),
        # No acceptance yet (the initial policy): every refresh so far counts.
        ([REJECTED, _refresh(3.0), LOWER], 3.5, True),
        ([], 3.5, True),
    ],
)
def test_lower_improved(history, value, expected) -> None:
    assert lower_improved(history, {KEY: value}) is expected


def test_a_refresh_without_a_rollout_baseline_never_registers() -> None:
    assert lower_improved([_accepted(10.0)], {}) is False


def _rollout(layer: UpperLayer) -> RolloutBaseline[Any]:
    bl = layer.trainer.baseline
    rollout = bl.rollout if isinstance(bl, WarmupBaseline) else bl
    assert isinstance(rollout, RolloutBaseline)
    return rollout


@pytest.mark.parametrize("accepted", [True, False])
def test_the_baseline_upper_is_the_accepted_policy_not_the_trained_one(accepted: bool) -> None:
    cfg = load_config(MICRO_TOML, ITSRunConfig)
    upper, lower = build_models(cfg)
    layer = UpperLayer(cfg, upper, lower)
    before = {k: v.clone() for k, v in layer.baseline_upper().state_dict().items()}
    for k, v in upper.state_dict().items():
        assert torch.equal(before[k], v)  # the baseline starts as a copy
    # The epoch's challenge decides by the baseline's costs on its evaluation set:
    # shifted far up (a baseline any policy beats) or down (one none beats), the
    # outcome is fixed whatever the epoch's training did.
    rollout = _rollout(layer)
    rollout.values = rollout.values + (1e3 if accepted else -1e3)
    metrics = layer.train_epoch(0)
    assert metrics["upper/baseline_updated"] == (1.0 if accepted else 0.0)
    trained = upper.state_dict()
    assert any(not torch.equal(before[k], trained[k]) for k in trained)  # it did train
    held = layer.baseline_upper().state_dict()
    if accepted:
        assert all(torch.equal(held[k], trained[k]) for k in trained)
        # the accepted policy's value on the new evaluation set, freshly computed
        assert metrics[KEY] == -float(rollout.values.mean())
        assert abs(metrics[KEY]) < 1e3
    else:
        assert all(torch.equal(held[k], before[k]) for k in before)
        assert KEY not in metrics


def _progress(history: list[dict[str, object]]) -> dict[str, object]:
    cfg = load_config(MICRO_TOML, ITSRunConfig)
    return {"config": to_dict(cfg), "history": history, "wall_s": 12.0, "run_id": "r"}


def test_shipped_metadata_of_a_baseline_export_names_its_upper_policy() -> None:
    rows = [
        {"kind": "train_upper", "epoch": 1, "upper/baseline_updated": 1.0,
         "upper/val_greedy_objective": 5.0, KEY: 6.0},
        {"kind": "train_lower", "epoch": 1},
        {"kind": "refresh_baseline", "epoch": 1, KEY: 6.5},
        {"kind": "train_upper", "epoch": 2, "upper/baseline_updated": 0.0,
         "upper/val_greedy_objective": 4.0},
    ]  # fmt: skip
    model = metadata(_progress(rows), "m", "micro.toml", "cpu", "test")
    assert model["final_val_greedy_objective"] == 4.0  # the policy in training
    assert "upper_policy" not in model
    base = metadata(_progress(rows), "m", "micro.toml", "cpu", "test", upper_from="baseline")
    assert base["upper_policy"] == "the rollout baseline's, accepted at upper epoch 1"
    assert base["final_val_greedy_objective"] is None  # no validation scored this pair
    assert base["final_eval_objective"] == 6.5
    assert "rollout baseline's evaluation set" in base["eval_set"]
    assert base["upper_epochs"] == model["upper_epochs"] == 2
