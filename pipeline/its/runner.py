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
from pathlib import Path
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
    "generate_labels": frozenset(),  # the labels are in the store
    "imitate_upper": frozenset({"upper"}),
    "generate_lower_labels": frozenset({"lower"}),  # the lower side's copy of the upper policy
    "imitate_lower": frozenset({"lower"}),
}


class Backend(Protocol):
    """Where the work of each step kind runs; each returns the step's metrics."""

    def pretrain_lower(self, step: Step) -> Metrics: ...

    def train_upper(self, step: Step) -> Metrics: ...

    def generate_lower_data(self, step: Step) -> Metrics: ...

    def train_lower(self, step: Step) -> Metrics: ...

    def refresh_baseline(self, step: Step) -> Metrics: ...

    def generate_labels(self, step: Step) -> Metrics: ...

    def imitate_upper(self, step: Step) -> Metrics: ...

    def generate_lower_labels(self, step: Step) -> Metrics: ...

    def imitate_lower(self, step: Step) -> Metrics: ...


#: The kernel's CPU time counters (Linux).
PROC_STAT = Path("/proc/stat")

#: Steal from this fraction up is shown on the progress line.
SHOWN_STEAL = 0.05


def cpu_ticks(stat: Path = PROC_STAT) -> tuple[int, int] | None:
    """(steal, total) clock ticks of all CPUs since boot, from the ``cpu`` line of
    ``/proc/stat``; None where there is no such file (not Linux) or it has no steal
    column. Total is user + nice + system + idle + iowait + irq + softirq + steal
    (guest time is already inside user and nice)."""
    try:
        with stat.open(encoding="ascii") as f:
            fields = f.readline().split()
    except OSError:
        return None
    if len(fields) < 9 or fields[0] != "cpu" or not all(v.isdigit() for v in fields[1:9]):
        return None
    ticks = [int(v) for v in fields[1:9]]
    return ticks[7], sum(ticks)


def steal_fraction(before: tuple[int, int] | None, after: tuple[int, int] | None) -> float | None:
    """The share of CPU time the hypervisor gave to other guests between two
    :func:`cpu_ticks` readings; None without both readings or without a tick between."""
    if before is None or after is None or after[1] <= before[1]:
        return None
    return (after[0] - before[0]) / (after[1] - before[1])


def run_step(backend: Backend, step: Step, stat: Path = PROC_STAT) -> Metrics:
    """Run ``step`` on ``backend``; the metrics gain ``time/<kind>_s`` and, on Linux,
    ``time/<kind>_steal_fraction``.

    Steal is the CPU time a virtual machine's host gave to other guests. On a shared
    VM it makes the same step take several times longer from one hour to the next,
    so each step's share is recorded next to its wall time: a timing figure taken
    with steal is not one of this machine at rest. It is measured on the node that
    runs the schedule (every node of a local cluster)."""
    ticks = cpu_ticks(stat)
    t0 = time.perf_counter()
    metrics = dict(getattr(backend, step.kind)(step))
    metrics[f"time/{step.kind}_s"] = time.perf_counter() - t0
    steal = steal_fraction(ticks, cpu_ticks(stat))
    if steal is not None:
        metrics[f"time/{step.kind}_steal_fraction"] = steal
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
    ends = ("objective", "_s", "imitation_loss", "imitation_accuracy", "labels/rows")
    shown = {k: round(v, 4) for k, v in metrics.items() if k.endswith(ends)}
    line = f"[{step.index + 1}/{total}] {step.phase} {step.kind} e={step.epoch} {shown}"
    steal = metrics.get(f"time/{step.kind}_steal_fraction", 0.0)
    if steal >= SHOWN_STEAL:
        line += f" (CPU steal {steal:.0%}: the host gave that share of the time to other VMs)"
    return line
