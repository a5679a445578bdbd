"""One ITS step runner for both executors.

Algorithm 1's steps (:mod:`models.training.its_schedule`) are run by
:func:`run_step` over a :class:`Backend`: the single-process executor
(:mod:`pipeline.its.local`) and the Ray coordinator (:mod:`pipeline.its.coordinator`)
each implement the five step kinds, and differ only in where the work runs. Both
plan a step's lower-layer shards with :mod:`pipeline.its.shard_plan`, roll each
shard with :func:`models.training.lower_data.rollout_subsets` (seeded from the
shard, so any worker gives the same subsets), train a lower epoch on its slice of
whole shards in index order, and record the same history row and progress line.
``tests/pipeline/its/test_backends_agree.py`` runs one config through both and
compares the lower data and the final weights.
"""

from __future__ import annotations

import time
from typing import Any, Protocol

from models.training.its_schedule import Step, StepKind

Metrics = dict[str, float]

#: Which layer's training state each step kind changes (and so must checkpoint).
CHANGES: dict[StepKind, frozenset[str]] = {
    "pretrain_lower": frozenset({"lower"}),
    "train_upper": frozenset({"upper"}),
    "generate_lower_data": frozenset({"lower"}),  # the lower side's copy of the upper policy
    "train_lower": frozenset({"lower"}),
    "refresh_baseline": frozenset({"upper"}),  # the upper side's copy of the lower model
}


class Backend(Protocol):
    """Where the work of each step kind runs; each returns the step's metrics."""

    def pretrain_lower(self, step: Step) -> Metrics: ...

    def train_upper(self, step: Step) -> Metrics: ...

    def generate_lower_data(self, step: Step) -> Metrics: ...

    def train_lower(self, step: Step) -> Metrics: ...

    def refresh_baseline(self, step: Step) -> Metrics: ...


def run_step(backend: Backend, step: Step) -> Metrics:
    """Run ``step`` on ``backend``; the metrics gain ``time/<kind>_s``."""
    t0 = time.perf_counter()
    metrics = dict(getattr(backend, step.kind)(step))
    metrics[f"time/{step.kind}_s"] = time.perf_counter() - t0
    return metrics


def step_row(step: Step, metrics: Metrics) -> dict[str, Any]:
    """One learning-curve row: where in the schedule, then the step's metrics."""
    return {
        "step": step.index,
        "kind": step.kind,
        "phase": step.phase,
        "epoch": step.epoch,
        **metrics,
    }


def progress_line(step: Step, total: int, metrics: Metrics) -> str:
    """The line both executors print after a step: objectives and seconds."""
    shown = {k: round(v, 4) for k, v in metrics.items() if k.endswith(("objective", "_s"))}
    return f"[{step.index + 1}/{total}] {step.phase} {step.kind} e={step.epoch} {shown}"
