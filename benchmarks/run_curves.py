"""Validation curves of ITS runs from their progress records, on two time axes.

Shared by the benchmarks that compare runs (``benchmarks.its_ablation``,
``benchmarks.continuation_split``). A run's progress record
(:class:`storage.progress.RunProgress`) holds one history row per schedule step, with
the step's own times (``time/*_s``) and, after each upper epoch, the greedy
validation objective. Wall time is the sum of those step times. Because this VM's
speed drifts between runs (CPU steal), a second axis counts each step at a fixed
median time of its kind, so that two runs differ in time only by which steps they
ran.
"""

from __future__ import annotations

import statistics
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from storage.progress import RunProgress

#: (upper epoch, seconds so far, greedy validation objective).
Point = tuple[int, float, float]


def step_seconds(row: Mapping[str, Any]) -> float:
    """A history row's time: the sum of its ``time/*_s`` parts."""
    return float(sum(v for k, v in row.items() if k.startswith("time/") and k.endswith("_s")))


def pooled_medians(runs: Mapping[str, RunProgress]) -> dict[str, float]:
    """Median seconds of each step kind over every step of every run."""
    times: dict[str, list[float]] = {}
    for progress in runs.values():
        for row in progress.history:
            times.setdefault(str(row["kind"]), []).append(step_seconds(row))
    return {kind: statistics.median(v) for kind, v in times.items()}


def curve(progress: RunProgress, medians: Mapping[str, float] | None = None) -> list[Point]:
    """(upper epoch, seconds so far, greedy validation objective) after each upper
    epoch. Seconds are the steps' measured times, or with ``medians`` each step
    counts the median of its kind."""
    elapsed = 0.0
    rows = []
    for row in progress.history:
        elapsed += step_seconds(row) if medians is None else medians[str(row["kind"])]
        if row.get("kind") == "train_upper" and "upper/val_greedy_objective" in row:
            rows.append((int(row["epoch"]), elapsed, float(row["upper/val_greedy_objective"])))
    return rows


def plot_validation(
    runs: Mapping[str, RunProgress],
    medians: Mapping[str, float],
    path: Path,
    title: str,
    normalised_label: str,
) -> None:
    """Three panels of greedy validation, one line per labelled run: against the
    upper epoch, the measured wall time and the normalised time."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(14, 4), sharey=True)
    for label, progress in runs.items():
        measured, normalised = curve(progress), curve(progress, medians)
        values = [p[2] for p in measured]
        axes[0].plot([p[0] for p in measured], values, marker=".", label=label)
        axes[1].plot([p[1] / 60 for p in measured], values, marker=".", label=label)
        axes[2].plot([p[1] / 60 for p in normalised], values, marker=".", label=label)
    axes[0].set_xlabel("upper epoch")
    axes[1].set_xlabel("measured wall time (min)")
    axes[2].set_xlabel(f"normalised time (min): {normalised_label}")
    axes[0].set_ylabel("greedy validation objective (tasks done)")
    axes[0].legend()
    for ax in axes:
        ax.grid(alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
