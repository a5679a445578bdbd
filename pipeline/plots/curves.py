"""Learning curves in the style of the paper's Fig. 4.

The paper plots each layer's training cost (minus the executed tasks) over training;
here every curve is the objective (executed tasks, higher is better:
:mod:`models.training.metrics`), so the panels are the paper's upside down. The x
axis is the ITS schedule step, the step index MLflow stores with every metric
(:mod:`pipeline.tracking.mlflow_run`), so both layers share one time axis and the
pre-training, intensive and alternate phases line up. The panels, each drawn only
when the run logged any of its metrics:

* **upper layer**: ``upper/objective`` (mean training objective of the epoch) and
  ``upper/candidate_eval_objective`` (the candidate's in the baseline challenge);
* **lower layer**: ``lower/objective`` and ``lower/candidate_eval_objective``;
* **validation**: ``upper/val_greedy_objective``, the executed tasks of the greedy
  two-layer policy on the fixed validation set (higher is better).

Values are plotted as logged; runs logged with the older cost names are migrated
first (:func:`models.training.metrics.migrate_series`). Every line has the metric
key as ``gid``. When the schedule is known, each phase is shaded and named at the
bottom.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence

import matplotlib as mpl
from matplotlib.figure import Figure

from models.training.its_schedule import Step
from models.training.metrics import LEGACY_COSTS, migrate_series

#: (panel title, y label, metric keys) in drawing order.
PANELS: tuple[tuple[str, str, tuple[str, ...]], ...] = (
    (
        "Upper layer (allocation)",
        "objective",
        ("upper/objective", "upper/candidate_eval_objective"),
    ),
    ("Lower layer (routing)", "objective", ("lower/objective", "lower/candidate_eval_objective")),
    ("Validation (greedy)", "objective (tasks executed)", ("upper/val_greedy_objective",)),
)

#: Every metric a panel can draw.
CURVE_METRICS: tuple[str, ...] = tuple(key for _, _, keys in PANELS for key in keys)
#: What to read from a run: the panels' metrics and the legacy names they replace.
READ_METRICS: tuple[str, ...] = CURVE_METRICS + tuple(
    old for old, new in LEGACY_COSTS.items() if new in CURVE_METRICS
)

_LABELS = {
    "upper/objective": "training objective",
    "upper/candidate_eval_objective": "baseline challenge: candidate",
    "lower/objective": "training objective",
    "lower/candidate_eval_objective": "baseline challenge: candidate",
    "upper/val_greedy_objective": "validation objective",
}

_PHASE_COLOURS = {
    "pretrain": "tab:green",
    "intensive": "tab:orange",
    "alternate": "tab:blue",
    "independent": "tab:gray",
    "lower-only": "tab:purple",
}

#: One metric's history: (step, value) pairs in step order.
Series = Sequence[tuple[int, float]]


def phase_spans(steps: Iterable[Step]) -> list[tuple[str, int, int]]:
    """Maximal runs of steps in one phase, as (phase, first step, last step)."""
    spans: list[tuple[str, int, int]] = []
    for step in steps:
        if spans and spans[-1][0] == step.phase and spans[-1][2] == step.index - 1:
            spans[-1] = (step.phase, spans[-1][1], step.index)
        else:
            spans.append((step.phase, step.index, step.index))
    return spans


def curves_figure(
    histories: Mapping[str, Series],
    title: str = "",
    phases: Sequence[tuple[str, int, int]] = (),
) -> Figure:
    """One panel per layer (and validation) with every logged curve of :data:`PANELS`.

    Args:
        histories: metric key -> (step, value) pairs; keys outside
            :data:`CURVE_METRICS` and empty series are ignored.
        title: the figure's title, e.g. the run's name and id.
        phases: (phase, first step, last step) spans to shade, e.g. from
            :func:`phase_spans`; empty for none.

    Raises:
        ValueError: if no series of :data:`CURVE_METRICS` has a point.
    """
    histories = migrate_series(histories)
    panels = [
        (name, ylabel, [k for k in keys if histories.get(k)]) for name, ylabel, keys in PANELS
    ]
    panels = [p for p in panels if p[2]]
    if not panels:
        raise ValueError(f"no learning-curve metric has any point (looked for {CURVE_METRICS})")
    fig = Figure(figsize=(6.4, 2.6 * len(panels)))
    axes = fig.subplots(len(panels), 1, sharex=True, squeeze=False)[:, 0]
    colours = mpl.rcParams["axes.prop_cycle"].by_key()["color"]
    for ax, (name, ylabel, keys) in zip(axes, panels, strict=True):
        for j, key in enumerate(keys):
            steps = [int(s) for s, _ in histories[key]]
            values = [float(v) for _, v in histories[key]]
            ax.plot(
                steps,
                values,
                "-" if j == 0 else "--",
                marker="." if len(steps) < 50 else None,
                color=colours[j % len(colours)],
                linewidth=1.2,
                label=f"{_LABELS.get(key, key)} ({key})",
                gid=key,
            )
        for phase, lo, hi in phases:
            ax.axvspan(lo - 0.5, hi + 0.5, color=_PHASE_COLOURS.get(phase, "0.8"), alpha=0.08)
        ax.set_title(name, fontsize=9)
        ax.set_ylabel(ylabel, fontsize=8)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="best")
    for phase, lo, hi in phases:
        axes[-1].annotate(
            phase,
            xy=((lo + hi) / 2, 0.0),
            xycoords=("data", "axes fraction"),
            xytext=(0, 3),
            textcoords="offset points",
            ha="center",
            va="bottom",
            fontsize=7,
            color=_PHASE_COLOURS.get(phase, "0.4"),
        )
    axes[-1].set_xlabel("ITS step (MLflow step)", fontsize=8)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return fig
