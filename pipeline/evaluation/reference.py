"""Each method against published reference values (best-known solutions), per instance.

A grid with ``reference = "path/to/best_known.csv"`` (columns ``instance``,
``best_known`` and ``source``; more are kept but unused) reports, for every
successful column, the ratio ``objective / best_known`` of each instance the CSV
names, and their mean. Instances whose best-known value is 0 (none of their tasks
is reachable) have no ratio; they are counted apart, with how many the method
matched.

``reference.md`` holds the summary (one row per V and column, and an "all" row
per column when the grid has several V) and the per-instance table; ``reference.csv``
one row per (instance, column) with the objective, the best-known value, the ratio
and the source.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

from models.errors import InputError
from models.input_limits import read_input_text
from pipeline.evaluation.grid import GridConfig
from pipeline.evaluation.runner import CellResult, GridRun


@dataclass(frozen=True)
class Reference:
    value: float
    source: str


def load_reference(path: str | Path) -> dict[str, Reference]:
    """``{instance name: Reference}`` from a CSV with ``instance,best_known,source``.

    Raises:
        InputError: naming the file and line for a missing column or a bad value.
    """
    p = Path(path)
    try:
        text = read_input_text(p)  # within the byte cap (models/input_limits.py), UTF-8
    except OSError as exc:
        raise InputError(f"reference file {str(p)!r} cannot be read: {exc}") from None
    rows = list(csv.DictReader(text.splitlines()))
    needed = {"instance", "best_known"}
    if not rows or not needed <= set(rows[0]):
        raise InputError(f"{p}: needs a header with columns instance, best_known (and source)")
    out: dict[str, Reference] = {}
    for line, row in enumerate(rows, start=2):
        name = (row.get("instance") or "").strip()
        try:
            value = float(row.get("best_known") or "")
        except ValueError:
            value = math.nan
        if not name or not math.isfinite(value) or value < 0:
            raise InputError(f"{p}, line {line}: needs an instance name and a best_known >= 0")
        if name in out:
            raise InputError(f"{p}, line {line}: instance {name!r} appears twice")
        out[name] = Reference(value, (row.get("source") or "").strip())
    return out


def _names(run: GridRun, cell: CellResult) -> list[str]:
    return [i.name for i in run.sets[cell.v, cell.n].instances[: cell.count]]


@dataclass(frozen=True)
class RatioSummary:
    """One column's ratios on a set of instances."""

    ratios: list[float]
    zero_refs: int  # instances with best-known 0
    zero_matched: int  # of which the method also scored 0
    missing: int  # instances the reference does not name

    @property
    def mean(self) -> float:
        return math.fsum(self.ratios) / len(self.ratios) if self.ratios else math.nan

    @property
    def worst(self) -> float:
        return min(self.ratios) if self.ratios else math.nan


def ratios(run: GridRun, cells: list[CellResult], ref: dict[str, Reference]) -> RatioSummary:
    """The ratio to the reference of every instance of ``cells`` (successful ones)."""
    out: list[float] = []
    zero = matched = missing = 0
    for cell in cells:
        if not cell.ok:
            continue
        for name, obj in zip(_names(run, cell), cell.objectives, strict=True):
            r = ref.get(name)
            if r is None:
                missing += 1
            elif r.value == 0:
                zero += 1
                matched += obj == 0
            else:
                out.append(obj / r.value)
    return RatioSummary(out, zero, matched, missing)


def reference_markdown(grid: GridConfig, run: GridRun, ref: dict[str, Reference]) -> str:
    columns = list(grid.columns)
    lines = [f"# {grid.title or grid.name}: against the best-known solutions", ""]
    lines.append(
        f"Ratio: objective / best-known value (`{grid.reference}`), averaged over the "
        "instances whose best-known value is positive; worst: the lowest ratio. Every "
        "objective was recomputed by the checker. Time: mean wall-clock seconds per instance."
    )
    lines += [
        "",
        "| V | Method | Instances | Mean ratio | Worst | Time |",
        "|---|---|---:|---:|---:|---:|",
    ]
    notes: list[str] = []
    groups = [(f"U{v}", [v]) for v in grid.uavs]
    if len(grid.uavs) > 1:
        groups.append(("all", list(grid.uavs)))
    for tag, vs in groups:
        for col in columns:
            cells = [c for c in run.cells if c.column == col.id and c.v in vs]
            if not cells:
                continue
            if not all(c.ok for c in cells):
                lines.append(f"| {tag} | {col.label} | | error | | |")
                continue
            s = ratios(run, cells, ref)
            times = [t for c in cells for t in c.times]
            lines.append(
                f"| {tag} | {col.label} | {len(s.ratios)} | {s.mean:.4f} | {s.worst:.4f} | "
                f"{math.fsum(times) / len(times):.2f}s |"
            )
            if s.zero_refs and tag != "all":
                notes.append(
                    f"{col.label}, {tag}: {s.zero_refs} instance(s) with best-known 0 "
                    f"(no task reachable), matched on {s.zero_matched}."
                )
            if s.missing and tag != "all":
                notes.append(f"{col.label}, {tag}: {s.missing} instance(s) not in the reference.")
    if notes:
        lines += ["", "Notes:", ""] + [f"- {n}" for n in notes]
    lines += ["", "## Per instance", ""]
    head = ["Instance", "Best known"] + [c.label for c in columns]
    lines += ["| " + " | ".join(head) + " |", "|---|---:|" + "---:|" * len(columns)]
    by = {(c.column, c.v): c for c in run.cells}
    for v in grid.uavs:
        insts = run.sets[v, grid.tasks[0]].instances if (v, grid.tasks[0]) in run.sets else []
        for k, inst in enumerate(insts):
            r = ref.get(inst.name)
            row = [inst.name, "" if r is None else f"{r.value:g}"]
            for col in columns:
                c = by.get((col.id, v))
                if c is None or not c.ok or k >= c.count:
                    row.append("")
                else:
                    row.append(f"{c.objectives[k]:g}")
            lines.append("| " + " | ".join(row) + " |")
    sources = sorted({r.source for r in ref.values() if r.source})
    if sources:
        lines += ["", "Sources of the best-known values:", ""] + [f"- {s}" for s in sources]
    return "\n".join(lines) + "\n"


def write_reference_tables(grid: GridConfig, run: GridRun, out: Path) -> list[Path]:
    """``reference.md`` and ``reference.csv`` under ``out``."""
    ref = load_reference(grid.reference)
    md = out / "reference.md"
    md.write_text(reference_markdown(grid, run, ref), encoding="utf-8")
    path = out / "reference.csv"
    with path.open("w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(["V", "instance", "column", "label", "objective", "time s", "best_known",
                    "ratio", "source"])  # fmt: skip
        for cell in run.cells:
            if not cell.ok:
                continue
            for name, obj, t in zip(_names(run, cell), cell.objectives, cell.times, strict=True):
                r = ref.get(name)
                ratio = "" if r is None or r.value == 0 else repr(obj / r.value)
                w.writerow([cell.v, name, cell.column, cell.label, repr(obj), repr(t),
                            "" if r is None else repr(r.value), ratio,
                            "" if r is None else r.source])  # fmt: skip
    return [md, path]
