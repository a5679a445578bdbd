"""``dldrl plot`` (paper Fig. 3) and ``dldrl curves`` (paper Fig. 4)."""

from __future__ import annotations

import itertools
import re
from pathlib import Path

import numpy as np
import pytest
from mlflow import MlflowClient
from testkit import run_cli

from classical.common import make_solution
from models.problem.instance import Instance
from models.problem.io import save_instances, save_solutions
from models.training.its_schedule import ITSConfig, Step, its_schedule
from pipeline.cli.curves import metric_histories
from pipeline.plots.curves import curves_figure, phase_spans
from pipeline.plots.routes import plot_routes, route_figure
from pipeline.tracking.mlflow_run import MLflowCallbacks

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"

#: 8 tasks, 3 UAVs: UAV 0 flies 0 -> 1 -> 0, UAV 1 stays home, UAV 2 flies 2 -> 3;
#: tasks 4..7 stay unvisited (7 is out of reach).
INSTANCE = Instance(
    depot=np.array([0.5, 0.5]),
    tasks=np.array(
        [[0.2, 0.5], [0.3, 0.8], [0.8, 0.5], [0.7, 0.2], [0.9, 0.9], [0.1, 0.1], [0.5, 0.6], [5, 5]]
    ),
    n_uavs=3,
    max_distance=2.0,
    name="tiny",
)
ROUTES = [[1, 0], [], [2, 3]]


def _one_error_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("dldrl: error: ")
    return lines[0]


# -- routes ------------------------------------------------------------------------


def test_route_figure_has_one_line_per_route_and_marks_unvisited_tasks():
    sol = make_solution(INSTANCE, ROUTES, "hand", 0.0)
    ax = plot_routes(INSTANCE, sol).axes[0]
    lines = ax.get_lines()
    assert len(lines) == 2  # the empty route draws nothing
    depot = INSTANCE.depot
    for line, route in zip(lines, [r for r in ROUTES if r], strict=True):
        expected = np.vstack([depot, INSTANCE.tasks[route], depot])  # depot -> tasks -> depot
        np.testing.assert_array_equal(np.column_stack(line.get_data()), expected)
    assert lines[0].get_color() != lines[1].get_color()
    by_gid = {c.get_gid(): c for c in ax.collections if c.get_gid() != "visited"}
    unvisited = by_gid["unvisited"].get_offsets()
    np.testing.assert_array_equal(unvisited, INSTANCE.tasks[[4, 5, 6, 7]])
    np.testing.assert_array_equal(by_gid["depot"].get_offsets(), [depot])
    assert "objective 4" in ax.get_title()
    assert "V=3, N=8, D=2" in ax.get_title()


def test_all_draws_one_axes_per_instance():
    sol = make_solution(INSTANCE, ROUTES, "hand", 0.0)
    empty = make_solution(INSTANCE, [], "none", 0.0)
    fig = route_figure([INSTANCE, INSTANCE, INSTANCE], [sol, empty, sol])
    visible = [ax for ax in fig.axes if ax.get_visible()]
    assert len(visible) == 3  # on a 2x2 grid, the fourth is hidden
    assert [len(ax.get_lines()) for ax in visible] == [2, 0, 2]
    assert len(visible[1].collections[0].get_offsets()) == 8  # nothing visited


@pytest.fixture
def files(tmp_path: Path) -> dict[str, Path]:
    other = INSTANCE.with_name("other")
    paths = {k: tmp_path / f"{k}.json" for k in ("inst", "two", "sol", "long", "renamed")}
    save_instances(paths["inst"], [INSTANCE])
    save_instances(paths["two"], [INSTANCE, other])
    save_solutions(paths["sol"], [make_solution(INSTANCE, ROUTES, "hand", 0.0)])
    save_solutions(paths["long"], [make_solution(INSTANCE, [[7]], "hand", 0.0)])
    save_solutions(paths["renamed"], [make_solution(other, ROUTES, "hand", 0.0)])
    return paths


def test_plot_command_writes_a_png(files, tmp_path):
    out = tmp_path / "figs" / "routes.png"
    code, stdout, err = run_cli(["plot", str(files["inst"]), str(files["sol"]), "--out", str(out)])
    assert code == 0, err
    assert out.read_bytes().startswith(PNG_MAGIC)
    assert out.stat().st_size > 5000
    assert "drew 1 solution" in stdout


@pytest.mark.parametrize(
    ("inst", "sol", "extra", "message"),
    [
        ("two", "sol", [], "has 2 instances but .* has 1 solutions"),
        ("inst", "long", [], "solution 0 .* fails the check.*exceeds max_distance"),
        ("inst", "renamed", [], "solution name 'other' does not match instance name 'tiny'"),
        ("inst", "sol", ["--index", "1"], "--index 1: .* has 1 instances"),
        ("inst", "inst", [], "solution 0 .*unknown field"),
        ("inst", "missing", [], "missing.json: No such file"),
    ],
)
def test_plot_bad_inputs_exit_2_with_one_line(files, tmp_path, inst, sol, extra, message):
    sol_path = files.get(sol, tmp_path / f"{sol}.json")
    out = tmp_path / "r.png"
    code, _, err = run_cli(["plot", str(files[inst]), str(sol_path), *extra, "--out", str(out)])
    assert code == 2
    assert re.search(message, _one_error_line(err)), err
    assert not out.exists()


def test_plot_unknown_image_format_is_exit_2(files, tmp_path):
    code, _, err = run_cli(
        ["plot", str(files["inst"]), str(files["sol"]), "--out", str(tmp_path / "r.xyz")]
    )
    assert code == 2
    assert "--out" in _one_error_line(err)


# -- curves ------------------------------------------------------------------------

ITS = ITSConfig(pretrain_epochs=2, epochs=3, intensive_epochs=2, continuous_epochs=2)


def _fake_metrics(step: Step) -> dict[str, float]:
    """Distinct values per step, so a plotted point can only come from its own step."""
    if step.kind in ("pretrain_lower", "train_lower"):
        return {"lower/objective": 10.0 - 0.5 * step.index, "lower/loss": 1.0}
    if step.kind == "train_upper":
        return {
            "upper/objective": 20.0 + step.index,
            "upper/candidate_eval_objective": 21.0 + step.index,
            "upper/val_greedy_objective": 30.0 + step.index / 4,
        }
    return {"baseline/upper_eval_objective": 1.0}


@pytest.fixture(scope="module")
def store(tmp_path_factory: pytest.TempPathFactory) -> tuple[str, str, dict[str, list]]:
    """A real sqlite MLflow store (migrating it costs seconds: once per module) with one
    ITS-like run ``tiny`` logged through the project's own callbacks."""
    db = tmp_path_factory.mktemp("mlflow") / "mlflow.db"
    uri = f"sqlite:///{db}"
    params = {f"its.{k}": v for k, v in vars(ITS).items()}
    cbs = MLflowCallbacks(uri, "dldrl", run_name="tiny", params=params)
    logged: dict[str, list[tuple[int, float]]] = {}
    for step in its_schedule(ITS):
        metrics = _fake_metrics(step)
        cbs.on_step(step, metrics)
        for key, value in metrics.items():
            logged.setdefault(key, []).append((step.index, value))
    cbs.finish()
    for name in ("twin", "twin"):  # two runs of one name
        MLflowCallbacks(uri, "dldrl", run_name=name).finish()
    return uri, cbs.run_id, logged


def test_curve_panels_hold_exactly_the_logged_values(store):
    uri, run_id, logged = store
    histories = metric_histories(MlflowClient(tracking_uri=uri), run_id)
    assert set(histories) == {
        "upper/objective",
        "upper/candidate_eval_objective",
        "lower/objective",
        "upper/val_greedy_objective",
    }
    fig = curves_figure(histories, phases=phase_spans(its_schedule(ITS)))
    titles = [ax.get_title() for ax in fig.axes]
    assert titles == ["Upper layer (allocation)", "Lower layer (routing)", "Validation (greedy)"]
    drawn = {line.get_gid(): line for ax in fig.axes for line in ax.get_lines()}
    assert set(drawn) == set(histories)
    for key, line in drawn.items():
        steps, values = zip(*logged[key], strict=True)
        np.testing.assert_array_equal(line.get_xdata(), steps)
        np.testing.assert_array_equal(line.get_ydata(), values)
    upper = [line.get_gid() for line in fig.axes[0].get_lines()]
    assert upper == ["upper/objective", "upper/candidate_eval_objective"]


def test_curves_of_a_run_logged_with_the_legacy_cost_names_are_migrated():
    # Runs logged before docs/METRICS.md's vocabulary have upper/cost = -objective.
    legacy = {"upper/cost": [(0, -5.0), (3, -6.5)], "lower/candidate_eval_cost": [(1, -2.0)]}
    fig = curves_figure(legacy)
    drawn = {line.get_gid(): line for ax in fig.axes for line in ax.get_lines()}
    assert set(drawn) == {"upper/objective", "lower/candidate_eval_objective"}
    np.testing.assert_array_equal(drawn["upper/objective"].get_ydata(), [5.0, 6.5])
    np.testing.assert_array_equal(drawn["lower/candidate_eval_objective"].get_ydata(), [2.0])


def test_phase_spans_follow_the_schedule():
    spans = phase_spans(its_schedule(ITS))
    assert [s[0] for s in spans] == ["pretrain", "intensive", "alternate"]
    assert spans[0][1] == 0
    assert all(a[2] + 1 == b[1] for a, b in itertools.pairwise(spans))


def test_curves_command_by_id_and_by_name(store, tmp_path):
    uri, run_id, _ = store
    for run in (run_id, "tiny"):
        out = tmp_path / f"{run}.png"
        code, stdout, err = run_cli(["curves", run, "--tracking-uri", uri, "--out", str(out)])
        assert code == 0, err
        assert out.read_bytes().startswith(PNG_MAGIC)
        assert out.stat().st_size > 5000
        assert run_id in stdout


@pytest.mark.parametrize(
    ("run", "extra", "message"),
    [
        ("nope", [], "run 'nope': no run has this id or this name in experiment 'dldrl'"),
        ("tiny", ["--experiment", "other"], "no experiment 'other'"),
        ("twin", [], "2 runs in experiment 'dldrl' have this name"),
        ("twin-id", [], "has none of the learning-curve metrics"),
    ],
)
def test_curves_bad_runs_exit_2_with_one_line(store, tmp_path, run, extra, message):
    uri = store[0]
    if run == "twin-id":  # a run that logged no metric at all
        client = MlflowClient(tracking_uri=uri)
        exp = client.get_experiment_by_name("dldrl")
        run = client.search_runs([exp.experiment_id], "attributes.run_name = 'twin'")[0]
        run = run.info.run_id
    out = tmp_path / "c.png"
    code, _, err = run_cli(["curves", run, "--tracking-uri", uri, *extra, "--out", str(out)])
    assert code == 2
    assert message in _one_error_line(err)
    assert not out.exists()


def test_curves_missing_or_relative_store_is_exit_2(tmp_path):
    out = str(tmp_path / "c.png")
    missing = f"sqlite:///{tmp_path / 'none.db'}"
    code, _, err = run_cli(["curves", "x", "--tracking-uri", missing, "--out", out])
    assert code == 2
    assert "no MLflow store at" in _one_error_line(err)
    assert not (tmp_path / "none.db").exists()  # not created as a side effect
    code, _, err = run_cli(["curves", "x", "--tracking-uri", "sqlite:///rel.db", "--out", out])
    assert code == 2
    assert "absolute sqlite URI" in _one_error_line(err)
