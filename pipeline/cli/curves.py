"""``dldrl curves RUN --out curves.png``: learning curves of an MLflow run (paper Fig. 4).

RUN is an MLflow run id, or else the name of a run in ``--experiment`` (default
``dldrl``, the experiment ``dldrl its`` logs to; ``dldrl its`` names a run after the
stem of its ``--out`` checkpoint, so ``runs/its.pt`` is run ``its``). A name that
matches several runs is an error listing their ids. The store is ``--tracking-uri``
(an absolute sqlite URI), by default :func:`pipeline.tracking.mlflow_run.default_tracking_uri`
(``$MLFLOW_TRACKING_URI``, else ``~/.dldrl/mlflow.db``); it must already exist.

Reads the histories of :data:`pipeline.plots.curves.CURVE_METRICS` with
``MlflowClient.get_metric_history`` and plots them per layer. When the run's params
hold its ITS schedule (``its.*``, as ``dldrl its`` logs them) the phases are shaded.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
from pathlib import Path
from typing import Any

from models.errors import InputError
from models.training.its_schedule import ITSConfig, its_schedule
from pipeline.cli.argtypes import int_at_least
from pipeline.plots.curves import CURVE_METRICS, READ_METRICS, curves_figure, phase_spans
from pipeline.tracking.mlflow_run import check_tracking_uri, default_tracking_uri

log = logging.getLogger(__name__)


def add_parser(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = subparsers.add_parser(
        "curves",
        help="plot an ITS run's learning curves from MLflow (paper Fig. 4)",
        description="Plot the upper- and lower-layer cost and the validation objective "
        "of an MLflow run per ITS step. RUN is a run id or a run name in --experiment.",
    )
    p.add_argument("run", metavar="RUN", help="MLflow run id, or run name in --experiment")
    p.add_argument(
        "--tracking-uri",
        help="MLflow store, sqlite:////abs/path.db (default: $MLFLOW_TRACKING_URI, "
        "else ~/.dldrl/mlflow.db)",
    )
    p.add_argument("--experiment", default="dldrl", help="where to look RUN up by name")
    p.add_argument("--dpi", type=int_at_least(10), default=150, help="resolution (default 150)")
    p.add_argument("--out", type=Path, required=True, metavar="IMAGE", help="e.g. curves.png")


def _store_path(uri: str) -> Path:
    return Path(uri.removeprefix("sqlite:///"))


def resolve_run(client: Any, run: str, experiment: str) -> Any:
    """The MLflow run with id ``run``, else the single run named ``run`` in ``experiment``.

    Raises:
        InputError: when neither exists, or the name matches several runs.
    """
    from mlflow.exceptions import MlflowException

    with contextlib.suppress(MlflowException):  # not a run id: try it as a name
        return client.get_run(run)
    found = client.get_experiment_by_name(experiment)
    if found is None:
        raise InputError(
            f"run {run!r}: no run has this id, and there is no experiment "
            f"{experiment!r} to look it up by name in"
        )
    quote = '"' if "'" in run else "'"
    if quote in run and "'" in run:
        raise InputError(f"run {run!r}: no run has this id (and the name holds both quotes)")
    matches = client.search_runs(
        [found.experiment_id],
        filter_string=f"attributes.run_name = {quote}{run}{quote}",
        order_by=["attributes.start_time DESC"],
        max_results=20,
    )
    if not matches:
        raise InputError(
            f"run {run!r}: no run has this id or this name in experiment {experiment!r}"
        )
    if len(matches) > 1:
        ids = ", ".join(m.info.run_id for m in matches[:5])
        raise InputError(
            f"run {run!r}: {len(matches)} runs in experiment {experiment!r} have this name "
            f"({ids}{', ...' if len(matches) > 5 else ''}); pass a run id"
        )
    return matches[0]


def metric_histories(client: Any, run_id: str) -> dict[str, list[tuple[int, float]]]:
    """Metric key -> (step, value) in step order, for every key of ``CURVE_METRICS``
    and the legacy cost names they replace (``curves_figure`` migrates those).

    A step logged twice (a resumed run repeats the interrupted step) keeps its
    latest value.
    """
    out: dict[str, list[tuple[int, float]]] = {}
    for key in READ_METRICS:
        latest: dict[int, tuple[int, float]] = {}
        for m in client.get_metric_history(run_id, key):
            if m.step not in latest or m.timestamp >= latest[m.step][0]:
                latest[int(m.step)] = (int(m.timestamp), float(m.value))
        if latest:
            out[key] = [(step, latest[step][1]) for step in sorted(latest)]
    return out


def _phases(params: dict[str, str]) -> list[tuple[str, int, int]]:
    """Phase spans of the run's schedule, or none when its params do not give it."""
    try:
        cfg = ITSConfig(
            pretrain_epochs=int(params["its.pretrain_epochs"]),
            epochs=int(params["its.epochs"]),
            intensive_epochs=int(params["its.intensive_epochs"]),
            continuous_epochs=int(params["its.continuous_epochs"]),
            variant=params.get("its.variant", "its"),  # type: ignore[arg-type]
        )
    except (KeyError, ValueError):
        return []
    return phase_spans(its_schedule(cfg))


def run(args: argparse.Namespace) -> int:
    uri = check_tracking_uri(args.tracking_uri) if args.tracking_uri else default_tracking_uri()
    store = _store_path(uri)
    if not store.is_file():  # MLflow would silently create an empty store there
        raise InputError(f"tracking URI {uri!r}: no MLflow store at {store}")
    from mlflow import MlflowClient

    client = MlflowClient(tracking_uri=uri)
    found = resolve_run(client, args.run, args.experiment)
    run_id = found.info.run_id
    histories = metric_histories(client, run_id)
    if not histories:
        logged = ", ".join(sorted(found.data.metrics)) or "no metrics"
        raise InputError(
            f"run {args.run!r} ({run_id}) has none of the learning-curve metrics "
            f"{', '.join(CURVE_METRICS)}; it logged {logged}"
        )
    name = found.info.run_name or ""
    fig = curves_figure(
        histories,
        title=f"{name} ({run_id[:8]})" if name else run_id,
        phases=_phases(found.data.params),
    )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    try:
        fig.savefig(args.out, dpi=args.dpi)
    except ValueError as exc:  # an unknown image format
        raise InputError(f"--out {args.out}: {exc}") from None
    points = sum(len(v) for v in histories.values())
    print(f"plotted {len(histories)} curves ({points} points) of run {run_id} -> {args.out}")
    return 0
