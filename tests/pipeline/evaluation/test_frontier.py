"""The time–quality frontier: Pareto front and log-time interpolation by hand, then a
tiny ``frontier = true`` grid end to end (real PyVRP, real files)."""

from __future__ import annotations

import contextlib
import io

import pytest

from pipeline.cli.main import main
from pipeline.evaluation.frontier import Point, interpolate, pareto


def _p(label: str, t: float, obj: float, series: str = "s") -> Point:
    return Point(label, series, t, obj)


def test_pareto_keeps_exactly_the_undominated_points():
    points = [
        _p("fast", 0.01, 10.0),
        _p("slow-better", 1.0, 20.0),
        _p("slow-worse", 1.0, 15.0),  # dominated by slow-better (same time, less)
        _p("dominated", 0.5, 9.0),  # fast is quicker and better
        _p("middle", 0.1, 12.0),
        _p("tie-twin", 0.1, 12.0),  # equal points do not dominate each other
    ]
    assert pareto(points) == {"fast", "slow-better", "middle", "tie-twin"}


def test_interpolation_is_linear_in_log_time_and_none_outside():
    cold = [_p("a", 0.1, 100.0), _p("b", 1.0, 120.0), _p("c", 10.0, 125.0)]
    assert interpolate(cold, 0.1) == pytest.approx(100.0)
    assert interpolate(cold, 10**-0.5) == pytest.approx(110.0)  # halfway in log time
    assert interpolate(cold, 1.0) == pytest.approx(120.0)
    assert interpolate(cold, 10**0.5) == pytest.approx(122.5)
    assert interpolate(cold, 0.05) is None
    assert interpolate(cold, 11.0) is None


GRID = """\
title = "tiny frontier"
uavs = [2]
tasks = [15, 20]
count = 3
count_by_n = {{ 20 = 2 }}
frontier = true

[[methods]]
method = "kmeans-vnd"

[[methods]]
method = "kmeans-vnd"
refine = "pyvrp"
refine_time = [0.05, 0.2]

[[methods]]
method = "pyvrp"
time_limit = [0.05, 0.1, 0.3]
"""


def test_frontier_grid_writes_tables_plots_and_the_equal_time_comparison(tmp_path):
    grid = tmp_path / "frontier.toml"
    grid.write_text(GRID.format())
    out = tmp_path / "eval"
    err = io.StringIO()
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(err):
        argv = ["evaluate", "--config", str(grid), "--out", str(out), "--no-mlflow", "--quiet"]
        code = main(argv)
    assert code == 0, err.getvalue()
    md = (out / "frontier.md").read_text()
    assert "## U2 N15" in md
    assert "## U2 N20" in md
    assert "**front**" in md
    assert "| K-means+VND → PyVRP 0.2 s |" in md
    table = (out / "table.md").read_text()
    assert "3 at N = 15, 2 at N = 20 per V" in table
    for n in (15, 20):
        png = out / f"frontier-u2-n{n}.png"
        assert png.is_file()
        assert png.stat().st_size > 10_000
    # Every refined point either lies inside cold PyVRP's time range and is compared,
    # or lies outside it; the comparison table names only refined methods.
    if "equal measured time" in md:
        section = md.split("equal measured time")[1]
        rows = [r for r in section.splitlines() if r.startswith("| 2 |")]
        assert rows
        assert all("→ PyVRP" in r for r in rows)
