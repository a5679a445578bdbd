"""Tables, the generalisation plot and the MLflow run of an evaluated grid.

Layout of the tables, as in the paper's Tables II-IV: one row per (V, method), one
group of columns per N with **Obj.** (mean objective over the cell's instances, as
recomputed by the checker), **Gap** (eq. 20) and **Time** (mean wall-clock seconds
per instance). The gap compares a cell with the best column of the same (V, N):

    Gap = (Obj_best - Obj) / Obj_best x 100 %                                  (20)

so the best column of every (V, N) has gap 0. Cells that failed (a solution the
checker rejected, a solver crash) show ``error`` and take no part in ``Obj_best``.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from pipeline.evaluation.grid import CLASSICAL, GridConfig
from pipeline.evaluation.runner import CellResult, GridRun

#: The MLflow experiment of evaluation runs.
EXPERIMENT = "dldrl-eval"

#: MLflow accepts at most 1000 metrics and 100 params per log_batch call.
_METRICS_PER_BATCH = 1000
_PARAMS_PER_BATCH = 100


def gaps(cells: Sequence[CellResult]) -> dict[str, float]:
    """Eq. 20 for every successful cell, keyed by :attr:`CellResult.key`."""
    best: dict[tuple[int, int], float] = {}
    for c in cells:
        if c.ok:
            best[c.v, c.n] = max(best.get((c.v, c.n), -math.inf), c.mean_objective)
    out = {}
    for c in cells:
        if c.ok:
            b = best[c.v, c.n]
            out[c.key] = 0.0 if b <= 0 else (b - c.mean_objective) / b * 100.0
    return out


def _rows(grid: GridConfig, run: GridRun) -> list[tuple[int, str, str, dict[int, CellResult]]]:
    """(V, column id, label, {N: cell}) in grid order, for columns with any cell at V."""
    by = {(c.v, c.column, c.n): c for c in run.cells}
    rows = []
    for v in grid.uavs:
        for col in grid.columns:
            cells = {n: by[v, col.id, n] for n in grid.tasks if (v, col.id, n) in by}
            if cells:
                rows.append((v, col.id, col.label, cells))
    return rows


def _workers_line(run: GridRun) -> str:
    classical = sorted({c.workers for c in run.cells if c.method in CLASSICAL})
    if not classical:
        return "Workers: every method ran in one process."
    counts = str(classical[0]) if len(classical) == 1 else f"{classical[0]} to {classical[-1]}"
    return (
        f"Workers: classical methods (OR-Tools, PyVRP, K-means+VND, HiGHS) solved instances "
        f"in parallel on {counts} worker process(es), one instance each at a time; learned "
        "methods ran batched in one process."
    )


def markdown_table(grid: GridConfig, run: GridRun, device: str) -> str:
    g = gaps(run.cells)
    lines = [f"# {grid.title or grid.name}", ""]
    sources = sorted({s.source for s in run.sets.values()})
    sizes = {n: len(s.instances) for (_, n), s in run.sets.items()}
    if len(set(sizes.values())) <= 1:
        per = f"{next(iter(sizes.values()), 0)} per (V, N)"
    else:
        per = ", ".join(f"{k} at N = {n}" for n, k in sorted(sizes.items())) + " per V"
    lines.append(f"Instances: {per}; " + "; ".join(f"`{s}`" for s in sources) + ".")
    lines.append("")
    lines.append(
        "Obj.: mean objective (executed tasks) recomputed by the checker. Gap: eq. (20), "
        "(Obj_best - Obj) / Obj_best x 100 % against the best method of the same V and N. "
        f"Time: mean wall-clock seconds per instance (learned methods on {device})."
    )
    lines.append("")
    lines.append(_workers_line(run))
    lines.append("")
    head = ["V", "Method"]
    for n in grid.tasks:
        head += [f"N={n} Obj.", "Gap", "Time"]
    lines.append("| " + " | ".join(head) + " |")
    lines.append("|" + "---|---|" + "---:|" * (len(head) - 2))
    notes: list[str] = []
    for v, _, label, cells in _rows(grid, run):
        row = [f"U{v}", label]
        for n in grid.tasks:
            c = cells.get(n)
            if c is None:
                row += ["", "", ""]
            elif not c.ok:
                row += ["error", "", ""]
                notes.append(f"{label}, U{v} N={n}: error: {' | '.join(c.errors)}")
            else:
                row += [f"{c.mean_objective:.2f}", f"{g[c.key]:.2f}%", f"{c.mean_time:.2f}s"]
        lines.append("| " + " | ".join(row) + " |")
        for n, c in cells.items():
            if c.ok and c.count != sizes.get(n, c.count):
                notes.append(f"{label}, U{v} N={n}: on the first {c.count} instances only.")
            if c.ok and c.bounds is not None:
                proven = sum(bool(o) for o in c.optimal or [])
                notes.append(
                    f"{label}, U{v} N={n}: mean proven bound {c.mean_bound:.2f}; optimal on "
                    f"{proven}/{c.count} instances."
                )
    if notes:
        lines += ["", "Notes:", ""] + [f"- {note}" for note in notes]
    return "\n".join(lines) + "\n"


def write_tables(grid: GridConfig, run: GridRun, out: Path, device: str) -> list[Path]:
    """``table.md`` and ``table.csv`` (paper layout) and ``cells.csv`` (one row per cell)."""
    out.mkdir(parents=True, exist_ok=True)
    g = gaps(run.cells)
    md = out / "table.md"
    md.write_text(markdown_table(grid, run, device), encoding="utf-8")

    wide = out / "table.csv"
    with wide.open("w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        head = ["V", "method", "column"]
        for n in grid.tasks:
            head += [f"N{n} obj", f"N{n} gap %", f"N{n} time s"]
        w.writerow(head)
        for v, col_id, label, cells in _rows(grid, run):
            row: list[Any] = [v, label, col_id]
            for n in grid.tasks:
                c = cells.get(n)
                if c is None:
                    row += ["", "", ""]
                elif not c.ok:
                    row += ["error", "", ""]
                else:
                    row += [repr(c.mean_objective), repr(g[c.key]), repr(c.mean_time)]
            w.writerow(row)

    long = out / "cells.csv"
    with long.open("w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(
            [
                "V", "N", "column", "label", "method", "status", "instances", "obj", "gap %",
                "time s", "workers", "cell wall s", "bound", "proven optimal", "trained N",
                "cached", "errors",
            ]
        )  # fmt: skip
        for c in run.cells:
            w.writerow(
                [
                    c.v, c.n, c.column, c.label, c.method, c.status, c.count,
                    repr(c.mean_objective) if c.ok else "", repr(g[c.key]) if c.ok else "",
                    repr(c.mean_time) if c.ok else "", c.workers, f"{c.wall_s:.3f}",
                    repr(c.mean_bound) if c.bounds else "",
                    sum(bool(o) for o in c.optimal) if c.optimal is not None else "",
                    c.trained_at or "", int(c.cached), " | ".join(c.errors),
                ]
            )  # fmt: skip
    return [md, wide, long]


def plot_generalisation(grid: GridConfig, run: GridRun, path: Path) -> Path:
    """Objective against N, one line per column, one panel per V (the paper's Figs. 6-7).

    A model trained at one N is labelled with it and starred at that N.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(grid.uavs), figsize=(6.4 * len(grid.uavs), 4.8), squeeze=False)
    for ax, v in zip(axes[0], grid.uavs, strict=True):
        for _, _, label, cells in (r for r in _rows(grid, run) if r[0] == v):
            ok = sorted((n, c) for n, c in cells.items() if c.ok)
            if not ok:
                continue
            trained = {c.trained_at for _, c in ok}
            name = label
            if len(trained) == 1 and 0 not in trained:
                name = f"{label} [U{v}-{trained.pop()}]"
            elif len(trained) > 1:
                name = f"{label} [trained at each N]"
            xs = [n for n, _ in ok]
            ys = [c.mean_objective for _, c in ok]
            (line,) = ax.plot(xs, ys, marker="o", label=name)
            starred = [(n, c.mean_objective) for n, c in ok if c.trained_at == n]
            if starred:
                ax.plot(
                    *zip(*starred, strict=True),
                    marker="*",
                    markersize=14,
                    linestyle="",
                    color=line.get_color(),
                )
        ax.set_title(f"U{v}")
        ax.set_xlabel("N (tasks of the test problems)")
        ax.set_ylabel("Obj. (mean executed tasks)")
        ax.set_xticks(list(grid.tasks))
        ax.grid(alpha=0.3)
        if ax.lines:
            ax.legend(fontsize="small")
    # Two short lines: a long grid title would run off the figure's edges.
    fig.suptitle(
        f"{grid.title or grid.name}\ngeneralisation (star: the model's training N)",
        fontsize=9,
    )
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def log_mlflow(
    tracking_uri: str,
    grid: GridConfig,
    run: GridRun,
    files: Sequence[Path],
    params: dict[str, Any],
    solutions: Path | None = None,
) -> str:
    """One run in experiment :data:`EXPERIMENT`: the grid as params, every cell's
    ``obj/U{V}/N{N}/{column}``, ``gap/...``, ``time/...`` (and ``bound/...`` for the
    MILP) as metrics, the tables and the plot as artifacts, and the per-instance
    solution files of ``solutions`` (a folder) under ``solutions/``. Returns the run id."""
    import time

    from mlflow import MlflowClient
    from mlflow.entities import Metric, Param

    from pipeline.tracking.mlflow_run import check_tracking_uri, experiment_id

    client = MlflowClient(tracking_uri=check_tracking_uri(tracking_uri))
    exp_id = experiment_id(client, EXPERIMENT, tracking_uri)
    run_id: str = client.create_run(exp_id, run_name=grid.name).info.run_id
    items = [Param(k, str(v)[:6000]) for k, v in sorted(params.items())]
    for i in range(0, len(items), _PARAMS_PER_BATCH):
        client.log_batch(run_id, params=items[i : i + _PARAMS_PER_BATCH])
    now = int(time.time() * 1000)
    g = gaps(run.cells)
    metrics = []
    for c in run.cells:
        if not c.ok:
            continue
        where = f"U{c.v}/N{c.n}/{c.column}"
        metrics += [
            Metric(f"obj/{where}", c.mean_objective, now, 0),
            Metric(f"gap/{where}", g[c.key], now, 0),
            Metric(f"time/{where}", c.mean_time, now, 0),
        ]
        if c.bounds and math.isfinite(c.mean_bound):
            metrics.append(Metric(f"bound/{where}", c.mean_bound, now, 0))
    for i in range(0, len(metrics), _METRICS_PER_BATCH):
        client.log_batch(run_id, metrics=metrics[i : i + _METRICS_PER_BATCH])
    for f in files:
        client.log_artifact(run_id, str(f))
    if solutions is not None and solutions.is_dir():
        client.log_artifacts(run_id, str(solutions), "solutions")
    client.set_terminated(run_id, status="FAILED" if run.failed else "FINISHED")
    return run_id


def _torch_threads() -> int:
    import torch

    return int(torch.get_num_threads())


def grid_params(grid: GridConfig, workers: int) -> dict[str, Any]:
    """The grid as flat MLflow params."""
    params: dict[str, Any] = {
        "name": grid.name,
        "title": grid.title,
        "uavs": ",".join(map(str, grid.uavs)),
        "tasks": ",".join(map(str, grid.tasks)),
        "count": grid.count,
        "count_by_n": ",".join(f"{n}:{k}" for n, k in sorted(grid.count_by_n.items())),
        "seed": grid.seed,
        "max_distance": grid.max_distance,
        "instances": grid.instances or "generated",
        "device": grid.device,
        "workers": workers,
        "torch_threads": _torch_threads(),
    }
    for col in grid.columns:
        opts = [f"method={col.method}", f"decode={col.decode}"]
        for name in ("model", "samples", "time_limit", "seed", "count", "train_n"):
            value = getattr(col, name)
            if value not in ("", 0, None):
                opts.append(f"{name}={value}")
        if col.ortools_gls:
            opts.append("ortools_gls=true")
        if col.polish:
            opts.append("polish=pyvrp-ls")
        if col.augment > 1:
            opts.append(f"augment={col.augment}")
        if col.lower_augment > 1:
            opts.append(f"lower_augment={col.lower_augment}")
        if col.lower_samples:
            opts.append(f"lower_samples={col.lower_samples}")
        if col.lower_top:
            opts.append(f"lower_top={col.lower_top}")
        if col.refine_time is not None:
            opts.append(f"refine=pyvrp refine_time={col.refine_time:g}")
        if col.uavs is not None:
            opts.append(f"uavs={','.join(map(str, col.uavs))}")
        if col.tasks is not None:
            opts.append(f"tasks={','.join(map(str, col.tasks))}")
        params[f"column/{col.id}"] = " ".join(opts)
    return params
