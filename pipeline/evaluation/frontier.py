"""The time–quality frontier of an evaluated grid (``frontier = true`` in the grid).

Every method is a point on the plane (mean time per instance, mean objective): a
*series* is one ``[[methods]]`` entry with its budgets (PyVRP cold at 0.1-5 s, say,
or DL-DRL → PyVRP at the same budgets), drawn as one line. A point is on the
**Pareto front** of its (V, N) when no other point is at least as good in both
objective and time and better in one.

Warm against cold at equal time: for every point of a refined series (``→ PyVRP``)
the objective of cold PyVRP at the *same measured time* is interpolated linearly in
log time between the two cold points around it (none when the time is outside the
cold series' range), so the comparison does not favour the warm start with the
method's own time.
"""

from __future__ import annotations

import itertools
import math
from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from pipeline.evaluation.grid import GridConfig
from pipeline.evaluation.runner import GridRun


@dataclass(frozen=True)
class Point:
    label: str
    series: str
    time_s: float
    objective: float
    method: str = ""


def pareto(points: Sequence[Point]) -> set[str]:
    """Labels of the points that no other point dominates (more objective, less time)."""
    front = set()
    for p in points:
        dominated = any(
            q.objective >= p.objective
            and q.time_s <= p.time_s
            and (q.objective > p.objective or q.time_s < p.time_s)
            for q in points
        )
        if not dominated:
            front.add(p.label)
    return front


def interpolate(series: Sequence[Point], time_s: float) -> float | None:
    """``series``' objective at ``time_s``, linear in log time; None outside its range."""
    pts = sorted(series, key=lambda p: p.time_s)
    for a, b in itertools.pairwise(pts):
        if a.time_s <= time_s <= b.time_s:
            if b.time_s == a.time_s:
                return max(a.objective, b.objective)
            w = (math.log(time_s) - math.log(a.time_s)) / (math.log(b.time_s) - math.log(a.time_s))
            return a.objective + w * (b.objective - a.objective)
    if len(pts) == 1 and pts[0].time_s == time_s:
        return pts[0].objective
    return None


def points_by_cell(grid: GridConfig, run: GridRun) -> dict[tuple[int, int], list[Point]]:
    """The successful cells as points, per (V, N), in grid order."""
    series = {c.id: c.series for c in grid.columns}
    out: dict[tuple[int, int], list[Point]] = defaultdict(list)
    for cell in run.cells:
        if cell.ok:
            out[cell.v, cell.n].append(
                Point(
                    cell.label,
                    series[cell.column],
                    cell.mean_time,
                    cell.mean_objective,
                    cell.method,
                )
            )
    return dict(out)


def warm_against_cold(grid: GridConfig, run: GridRun) -> list[tuple[int, int, Point, float, float]]:
    """(V, N, warm point, cold objective at its time, gain in %) for every refined point
    whose time lies inside the cold PyVRP series' range."""
    rows = []
    for (v, n), points in sorted(points_by_cell(grid, run).items()):
        cold = [p for p in points if p.method == "pyvrp"]
        for p in points:
            if "→ PyVRP" not in p.label or len(cold) < 2:
                continue
            ref = interpolate(cold, p.time_s)
            if ref is not None and ref > 0:
                rows.append((v, n, p, ref, (p.objective - ref) / ref * 100.0))
    return rows


def frontier_markdown(grid: GridConfig, run: GridRun) -> str:
    """Per (V, N): every point by time, front marked; then warm against cold."""
    lines = [f"# Time–quality frontier: {grid.title or grid.name}", ""]
    for (v, n), points in sorted(points_by_cell(grid, run).items()):
        front = pareto(points)
        lines += [
            f"## U{v} N{n}",
            "",
            "| method | Obj. | time per instance | Pareto |",
            "|---|---|---|---|",
        ]
        for p in sorted(points, key=lambda p: (p.time_s, -p.objective)):
            mark = "**front**" if p.label in front else ""
            lines.append(f"| {p.label} | {p.objective:.2f} | {p.time_s:.3g} s | {mark} |")
        lines.append("")
    rows = warm_against_cold(grid, run)
    if rows:
        lines += [
            "## Warm-started against cold PyVRP at equal measured time",
            "",
            "| U | N | method | time | Obj. | cold PyVRP at that time | gain |",
            "|---|---|---|---|---|---|---|",
        ]
        for v, n, p, ref, gain in rows:
            lines.append(
                f"| {v} | {n} | {p.label} | {p.time_s:.3g} s | {p.objective:.2f} | "
                f"{ref:.2f} | {gain:+.2f} % |"
            )
        lines.append("")
    return "\n".join(lines)


def plot_frontier(grid: GridConfig, run: GridRun, out: Path) -> list[Path]:
    """One figure per (V, N): objective against time (log axis), a line per series,
    the Pareto front as a dashed staircase with its points ringed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    for (v, n), points in sorted(points_by_cell(grid, run).items()):
        fig, ax = plt.subplots(figsize=(10.0, 5.6))
        by_series: dict[str, list[Point]] = defaultdict(list)
        for p in points:
            by_series[p.series].append(p)
        for name, pts in by_series.items():
            pts = sorted(pts, key=lambda p: p.time_s)
            style = "-" if len(pts) > 1 else ""
            ax.plot(
                [p.time_s for p in pts], [p.objective for p in pts], marker="o",
                linestyle=style, label=name,
            )  # fmt: skip
        on_front = pareto(points)
        front = sorted((p for p in points if p.label in on_front), key=lambda p: p.time_s)
        xs: list[float] = []
        ys: list[float] = []
        for p in front:  # a staircase: each front point holds until the next one
            if xs:
                xs.append(p.time_s)
                ys.append(ys[-1])
            xs.append(p.time_s)
            ys.append(p.objective)
        ax.plot(xs, ys, linestyle="--", color="black", linewidth=1, label="Pareto front")
        ax.scatter(
            [p.time_s for p in front], [p.objective for p in front], s=140,
            facecolors="none", edgecolors="black", zorder=3,
        )  # fmt: skip
        ax.set_xscale("log")
        ax.set_xlabel("time per instance (s, log scale)")
        ax.set_ylabel("Obj. (mean executed tasks)")
        ax.set_title(f"{grid.title or grid.name}\nU{v} N{n}", fontsize=9)
        ax.grid(alpha=0.3, which="both")
        # Outside the axes: inside, it hides the slow learned points at the bottom.
        ax.legend(fontsize="x-small", loc="upper left", bbox_to_anchor=(1.01, 1.0))
        fig.tight_layout()
        path = out / f"frontier-u{v}-n{n}.png"
        path.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(path, dpi=110)
        plt.close(fig)
        paths.append(path)
    return paths
