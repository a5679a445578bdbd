"""MLflow at the edge: an :class:`~pipeline.its.local.ITSCallbacks` that logs to a store.

The training loop never imports MLflow; it reports each step's namespaced metrics
(``upper/objective``, ``lower/objective``, ``upper/baseline_p_value``, ``time/…``;
docs/METRICS.md) through this class. Metrics of a step go in one ``log_batch`` call
(each call costs tens of milliseconds on sqlite), with the step index as MLflow's
step. The resolved config is logged once as params. A resumed run continues the same
MLflow run id.
"""

from __future__ import annotations

import math
import os
import time
from pathlib import Path
from typing import Any

from models.errors import InputError
from models.training.its_schedule import Step

#: MLflow accepts at most 100 params per log_batch call.
_PARAMS_PER_BATCH = 100


#: Where the project keeps its MLflow store and registry when nothing else is said.
DEFAULT_HOME = "~/.dldrl"


def default_tracking_uri() -> str:
    """``$MLFLOW_TRACKING_URI``, else the sqlite store under ``$DLDRL_HOME`` (``~/.dldrl``).

    The README set-up registers the shipped models here, so that
    ``models:/dldrl-u4-n80@champion`` resolves with no environment variable set.
    """
    env = os.environ.get("MLFLOW_TRACKING_URI")
    if env:
        return check_tracking_uri(env)
    home = Path(os.environ.get("DLDRL_HOME", DEFAULT_HOME)).expanduser().resolve()
    home.mkdir(parents=True, exist_ok=True)
    return f"sqlite:///{home / 'mlflow.db'}"


def check_tracking_uri(uri: str) -> str:
    """Only absolute sqlite URIs: MLflow 3.18 has no file store, and Ray jobs run
    in a temporary copy of the working directory, so relative paths would vanish."""
    if not uri.startswith("sqlite:////"):
        raise InputError(
            f"tracking URI {uri!r}: use an absolute sqlite URI, e.g. sqlite:////abs/path/mlflow.db"
        )
    return uri


def experiment_id(client: Any, name: str, tracking_uri: str) -> str:
    """The id of experiment ``name``, created with its artifacts next to the database.

    MLflow's default artifact location is ``./mlruns`` under the *current working
    directory*: a run started from a clone would write its models into the clone, and
    a ``ray job submit`` run into Ray's temporary copy of the working directory, which
    is deleted with the job, so the registered model could no longer be pulled.
    """
    found = client.get_experiment_by_name(name)
    if found is not None:
        return str(found.experiment_id)
    db = Path(check_tracking_uri(tracking_uri).removeprefix("sqlite:///"))
    root = (db.parent / "mlartifacts").as_uri()
    return str(client.create_experiment(name, artifact_location=root))


class MLflowCallbacks:
    """Log ITS steps to one MLflow run (created, or continued by ``run_id``)."""

    def __init__(
        self,
        tracking_uri: str,
        experiment: str = "dldrl",
        run_name: str | None = None,
        run_id: str | None = None,
        params: dict[str, Any] | None = None,
    ) -> None:
        from mlflow import MlflowClient

        self.client = MlflowClient(tracking_uri=check_tracking_uri(tracking_uri))
        if run_id:
            self.run_id = self.client.get_run(run_id).info.run_id
            self.client.update_run(self.run_id, status="RUNNING")
        else:
            exp_id = experiment_id(self.client, experiment, tracking_uri)
            self.run_id = self.client.create_run(exp_id, run_name=run_name).info.run_id
            if params:
                self.log_params(params)

    def log_params(self, params: dict[str, Any]) -> None:
        from mlflow.entities import Param

        items = [Param(k, str(v)) for k, v in sorted(params.items())]
        for i in range(0, len(items), _PARAMS_PER_BATCH):
            self.client.log_batch(self.run_id, params=items[i : i + _PARAMS_PER_BATCH])

    def on_step(self, step: Step, metrics: dict[str, float]) -> None:
        from mlflow.entities import Metric

        now = int(time.time() * 1000)
        batch = [
            Metric(key, float(value), now, step.index)
            for key, value in metrics.items()
            if isinstance(value, int | float) and math.isfinite(value)
        ]
        if batch:
            self.client.log_batch(self.run_id, metrics=batch)

    def finish(self, status: str = "FINISHED") -> None:
        self.client.set_terminated(self.run_id, status=status)
