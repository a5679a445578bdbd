"""The metric vocabulary every trainer, executor and figure shares (docs/METRICS.md).

One sign convention: **objective, larger is better** (executed tasks, or total
prize). Trainers minimise a cost internally (REINFORCE's cost is minus the
objective); everything they emit is the objective. Names are ``<space>/<what>``
with ``upper/``, ``lower/``, ``baseline/``, ``rollout/`` and ``time/`` spaces.

Runs and curve files written before this vocabulary used costs
(``upper/cost`` = minus ``upper/objective``); :func:`migrate_row` and
:func:`migrate_series` turn them into the current names, so old MLflow runs and
shipped curves plot and compare with new ones.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

#: legacy cost key -> current objective key (the value's sign flips).
LEGACY_COSTS: dict[str, str] = {
    "upper/cost": "upper/objective",
    "lower/cost": "lower/objective",
    "upper/candidate_eval_cost": "upper/candidate_eval_objective",
    "lower/candidate_eval_cost": "lower/candidate_eval_objective",
    "baseline/upper_eval_cost": "baseline/upper_eval_objective",
}


def migrate_row(row: Mapping[str, Any]) -> dict[str, Any]:
    """``row`` with every legacy cost key replaced by its objective (sign flipped);
    a row that already has the objective keeps it and drops the legacy key."""
    out = {k: v for k, v in row.items() if k not in LEGACY_COSTS}
    for old, new in LEGACY_COSTS.items():
        if old in row and new not in row and row[old] is not None:
            out[new] = -float(row[old])
    return out


Series = Sequence[tuple[int, float]]


def migrate_series(histories: Mapping[str, Series]) -> dict[str, Series]:
    """Metric histories (key -> (step, value) pairs) under the current names."""
    out = {k: v for k, v in histories.items() if k not in LEGACY_COSTS}
    for old, new in LEGACY_COSTS.items():
        if histories.get(old) and not histories.get(new):
            out[new] = [(step, -float(value)) for step, value in histories[old]]
    return out
