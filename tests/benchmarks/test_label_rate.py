"""benchmarks/label_rate.py measures through the pipeline's own label builder."""

from __future__ import annotations

import pytest

from benchmarks.label_rate import cpu_name, measure


def test_a_label_rate_row_has_its_rates_and_the_labels_quality():
    row = measure(10, 2, 0.01, 2)
    assert row["count"] == 2
    assert row["labels_per_cpu_s"] > 0
    assert row["labels_per_wall_s"] > 0
    assert 0 < row["visited_share"] <= 1
    assert row["objective"] == pytest.approx(row["visited_share"] * 10, abs=0.01)
    assert cpu_name()
