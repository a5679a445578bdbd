"""Validation curves of runs on measured and normalised time, checked by hand."""

from __future__ import annotations

from pathlib import Path

import pytest

from benchmarks.run_curves import curve, plot_validation, pooled_medians, step_seconds
from storage.progress import RunProgress


def upper(epoch: int, seconds: float, val: float | None) -> dict[str, object]:
    row: dict[str, object] = {"kind": "train_upper", "epoch": epoch, "time/train_s": seconds}
    if val is not None:
        row["upper/val_greedy_objective"] = val
    return row


def lower(seconds: float) -> dict[str, object]:
    # Two time parts, and a rate that is not a time and must not be added.
    return {
        "kind": "train_lower",
        "epoch": 0,
        "time/train_s": seconds - 1.0,
        "time/wait_s": 1.0,
        "lower/subsets_per_s": 999.0,
    }


def run(run_id: str, history: list[dict[str, object]]) -> RunProgress:
    return RunProgress(run_id=run_id, config={}, history=history)


ALTERNATE = run("a", [upper(1, 10.0, 50.0), lower(30.0), upper(2, 12.0, 51.5), lower(40.0)])
UPPER_ONLY = run("b", [upper(1, 20.0, 50.0), upper(2, 14.0, 52.0), upper(3, 18.0, None)])


def test_step_seconds_adds_the_time_parts_only() -> None:
    assert step_seconds(lower(30.0)) == 30.0
    assert step_seconds({"kind": "x", "time/steal_fraction": 0.4, "time/a_s": 2.5}) == 2.5
    assert step_seconds({"kind": "x"}) == 0.0


def test_pooled_medians_are_per_kind_over_every_run() -> None:
    medians = pooled_medians({"a": ALTERNATE, "b": UPPER_ONLY})
    # train_upper: 10, 12, 20, 14, 18 -> 14; train_lower: 30, 40 -> 35.
    assert medians == {"train_upper": 14.0, "train_lower": 35.0}


def test_curve_on_measured_time() -> None:
    # A point after each upper epoch that was validated; lower steps add their time.
    assert curve(ALTERNATE) == [(1, 10.0, 50.0), (2, 52.0, 51.5)]
    assert curve(UPPER_ONLY) == [(1, 20.0, 50.0), (2, 34.0, 52.0)]


def test_curve_on_normalised_time_depends_only_on_the_steps_run() -> None:
    medians = {"train_upper": 14.0, "train_lower": 35.0}
    assert curve(ALTERNATE, medians) == [(1, 14.0, 50.0), (2, 63.0, 51.5)]
    assert curve(UPPER_ONLY, medians) == [(1, 14.0, 50.0), (2, 28.0, 52.0)]


def test_curve_needs_a_median_for_every_kind_it_meets() -> None:
    with pytest.raises(KeyError):
        curve(ALTERNATE, {"train_upper": 14.0})


def test_plot_validation_writes_a_figure(tmp_path: Path) -> None:
    path = tmp_path / "curves.png"
    plot_validation(
        {"alternate": ALTERNATE, "upper only": UPPER_ONLY},
        pooled_medians({"a": ALTERNATE}) | {"train_upper": 14.0},
        path,
        "two runs",
        "median per step kind",
    )
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
