"""MLflow for a distributed ITS run: one run per training, continued on resume.

The coordinator reports each step here. Metrics go through
:class:`pipeline.tracking.mlflow_run.MLflowCallbacks` (one batched call per step). When the
upper baseline is replaced (a significantly better upper policy), when a retrained
lower layer makes the baseline's policy score better on its evaluation set
(:func:`lower_improved`), and at the end, the model is exported from the learners
and registered with the ``champion`` alias; the end also logs the learning-curve
figure (like the paper's Fig. 4) and a route figure (like Fig. 3) as artifacts.
"""

from __future__ import annotations

import logging
import tempfile
from pathlib import Path
from typing import TYPE_CHECKING, Any

from models.configs import flatten
from models.training.its_schedule import Step
from pipeline.config import ITSRunConfig
from storage.progress import load_progress, run_best_val_path, run_model_path, save_progress

if TYPE_CHECKING:
    from pipeline.its.coordinator import ITSController

log = logging.getLogger(__name__)


def model_name(config: ITSRunConfig) -> str:
    p = config.problem
    return config.pipeline.model_name or f"dldrl-u{p.n_uavs}-n{p.n_tasks}"


def start_models(config: ITSRunConfig) -> dict[str, str]:
    """``lower_init_model`` / ``upper_init_model``: the registry version each init was
    downloaded from, for the MLflow run's params (which hold only the cached path)."""
    from pipeline.tracking.registry import cached_model_uri

    inits = {"lower_init": config.lower_init, "upper_init": config.upper_init}
    uris = {f"{key}_model": cached_model_uri(path) for key, path in inits.items() if path}
    return {key: uri for key, uri in uris.items() if uri is not None}


def lower_improved(history: list[dict[str, Any]], metrics: dict[str, float]) -> bool:
    """Whether a ``refresh_baseline`` step's objective (the accepted upper policy with
    the retrained lower layer, on the baseline's evaluation set) beats every value
    known on that set: the one the upper policy had when it was accepted and every
    refresh since. ``history`` is the run's rows before this step. The evaluation
    set changes only when the baseline accepts a policy, so the search stops there;
    an acceptance recorded without its value (older records) leaves only the refreshes.
    """
    value = metrics.get("baseline/upper_eval_objective")
    if value is None:
        return False
    known: list[float] = []
    for row in reversed(history):
        if row["kind"] == "refresh_baseline" and "baseline/upper_eval_objective" in row:
            known.append(float(row["baseline/upper_eval_objective"]))
        elif row["kind"] == "train_upper" and row.get("upper/baseline_updated", 0.0) >= 1.0:
            if "baseline/upper_eval_objective" in row:
                known.append(float(row["baseline/upper_eval_objective"]))
            break
    return not known or value > max(known)


#: The alias of the version with the best greedy validation so far.
BEST_VAL = "best-val"
VAL_KEY = "upper/val_greedy_objective"


def best_val_improved(history: list[dict[str, Any]], metrics: dict[str, float]) -> bool:
    """Whether a ``train_upper`` step's greedy validation (the policy in training with
    the current lower layer, on the fixed validation set) beats every earlier one of
    the run. ``history`` is the run's rows before this step."""
    value = metrics.get(VAL_KEY)
    if value is None:
        return False
    known = [float(r[VAL_KEY]) for r in history if r["kind"] == "train_upper" and VAL_KEY in r]
    return not known or value > max(known)


def missing_registrations(
    registered: list[dict[str, Any]], versions: list[dict[str, Any]]
) -> list[dict[str, Any]]:
    """The entries of ``registered`` (a progress record's list) plus every version in
    ``versions`` (the registry's versions logged by this run: ``name``, ``version``,
    ``tags``) that it lacks, in version order. A run stopped while MLflow was creating
    a version, or before its record was saved again, leaves such a version out; its
    tags say its step and why, unless the stop came before they were set."""
    known = {(r["name"], str(r["version"])) for r in registered}
    found = []
    for v in versions:
        if (v["name"], str(v["version"])) in known:
            continue
        tags = v.get("tags", {})
        step = str(tags.get("step", ""))
        found.append(
            {
                "name": v["name"],
                "version": str(v["version"]),
                "step": int(step) if step.isdigit() else None,
                "why": tags.get("why") or "stopped during its registration",
            }
        )
    return sorted([*registered, *found], key=lambda r: (r["name"], int(r["version"])))


class RunTracker:
    def __init__(self, tracking_uri: str, config: ITSRunConfig, store: str, run_id: str) -> None:
        self.config, self.store, self.its_run_id = config, store, run_id
        self.tracking_uri = tracking_uri
        self.model_path = run_model_path(store, run_id)
        self.best_val_path = run_best_val_path(store, run_id)
        self.ctl: ITSController | None = None
        self.callbacks: Any = None
        self.run_id = ""
        if not tracking_uri:
            return
        from pipeline.tracking.mlflow_run import MLflowCallbacks

        found = load_progress(store, run_id)
        previous = found.tracking_run_id if found is not None else ""
        self.callbacks = MLflowCallbacks(
            tracking_uri,
            experiment=config.pipeline.experiment,
            run_name=run_id,
            run_id=previous or None,
            params=None
            if previous
            else {**flatten(config), **start_models(config), "its_run_id": run_id},
        )
        self.run_id = self.callbacks.run_id

    def attach(self, ctl: ITSController) -> None:
        import dataclasses

        self.ctl = ctl
        if self.run_id and ctl.progress.tracking_run_id != self.run_id:
            ctl.progress = dataclasses.replace(ctl.progress, tracking_run_id=self.run_id)
        if self.run_id and ctl.progress.cursor > 0:
            self._recover_registrations(ctl)

    def _recover_registrations(self, ctl: ITSController) -> None:
        """On resume, list the versions this run registered that its record lacks."""
        import dataclasses

        from pipeline.tracking.registry import versions_of_run

        versions = versions_of_run(self.tracking_uri, model_name(self.config), self.run_id)
        merged = missing_registrations(ctl.progress.registered, versions)
        if len(merged) == len(ctl.progress.registered):
            return
        added = [r["version"] for r in merged if r not in ctl.progress.registered]
        log.info("the record now lists version(s) %s, registered before the stop", added)
        ctl.progress = dataclasses.replace(ctl.progress, registered=merged)
        save_progress(self.store, ctl.progress)

    def on_step(self, step: Step, metrics: dict[str, float]) -> None:
        if self.callbacks is None:
            return
        self.callbacks.on_step(step, metrics)
        pc = self.config.pipeline
        if not (pc.register and pc.register_improvements):
            return
        if step.kind == "train_upper":
            self._upper_registrations(step, metrics)
        elif (
            step.kind == "refresh_baseline"
            and self.ctl is not None
            and lower_improved(self.ctl.progress.history[:-1], metrics)
        ):
            # The lower layer was retrained under the accepted upper policy, and the
            # pair now scores better on the baseline's evaluation set: register that
            # pair, so a run stopped later ships its newer lower layer too.
            self._register(step.index + 1, "lower improvement", upper_from="baseline")

    def _upper_registrations(self, step: Step, metrics: dict[str, float]) -> None:
        """An accepted policy takes ``@champion``, a best validation ``@best-val``;
        one version takes both when a step brings both."""
        accepted = metrics.get("upper/baseline_updated", 0.0) >= 1.0
        best = (
            self.config.pipeline.register_best_val
            and self.ctl is not None
            and best_val_improved(self.ctl.progress.history[:-1], metrics)
        )
        picks = [("champion", "baseline improvement")] if accepted else []
        picks += [(BEST_VAL, "best validation")] if best else []
        if picks:
            aliases, whys = zip(*picks, strict=True)
            self._register(step.index + 1, ", ".join(whys), aliases=aliases)

    def _register(
        self,
        cursor: int,
        why: str,
        upper_from: str = "model",
        aliases: tuple[str, ...] = ("champion",),
    ) -> None:
        """Export the model to each alias's file in the run (``model.pt`` for
        ``@champion``, ``model-best-val.pt`` for ``@best-val``) and register it as
        a new version under ``aliases``."""
        import dataclasses
        import shutil

        from pipeline.tracking.registry import register_model

        ctl = self.ctl
        if ctl is None or not self.callbacks:
            return
        path, *copies = (self.best_val_path if a == BEST_VAL else self.model_path for a in aliases)
        ctl.export_model(path, upper_from)
        for copy in copies:
            shutil.copyfile(path, copy)
        p = self.config.problem
        upper_epochs = sum(r["kind"] == "train_upper" for r in ctl.progress.history)
        lower_epochs = sum(
            r["kind"] in ("train_lower", "pretrain_lower") for r in ctl.progress.history
        )
        name = model_name(self.config)
        version = register_model(
            self.tracking_uri,
            self.run_id,
            path,
            name,
            aliases,
            tags={
                "n_uavs": "any" if p.mission is not None else str(p.n_uavs),
                "n_tasks": str(p.n_tasks),
                "device": self.config.device,
                "its_run_id": self.its_run_id,
                "step": str(cursor),
                "why": why,
                "upper_instances_seen": str(upper_epochs * self.config.upper.epoch_size),
                "lower_subsets_seen": str(lower_epochs * self.config.lower.epoch_size),
            },
        )
        log.info("registered %s version %s (%s)", name, version, why)
        ctl.progress = dataclasses.replace(
            ctl.progress,
            registered=[
                *ctl.progress.registered,
                {"name": name, "version": version, "step": cursor, "why": why},
            ],
        )
        # Saved now, not with the next step: a stop before that step ends would
        # otherwise drop this version from the record.
        save_progress(self.store, ctl.progress)

    def finish(self, ctl: ITSController) -> None:
        if self.callbacks is None:
            ctl.export_model(self.model_path)
            return
        if self.config.pipeline.register:
            self._register(ctl.progress.cursor, "end of training")
        else:
            ctl.export_model(self.model_path)
        save_progress(self.store, ctl.progress)
        self._log_figures(ctl)
        self.callbacks.finish("FINISHED")

    def _log_figures(self, ctl: ITSController) -> None:
        try:
            import matplotlib

            matplotlib.use("Agg")
            from pipeline.tracking.figures import history_curves, routes_of_model
        except ImportError as exc:  # figures are a nicety; training results are not lost
            log.warning("no figures logged: %s", exc)
            return
        client = self.callbacks.client
        with tempfile.TemporaryDirectory() as tmp:
            curves = Path(tmp) / "learning_curves.png"
            history_curves(ctl.progress.history, self.config, self.its_run_id).savefig(
                curves, dpi=110
            )
            client.log_artifact(self.run_id, str(curves), "figures")
            routes = Path(tmp) / "routes.png"
            routes_of_model(self.model_path, self.config).savefig(routes, dpi=110)
            client.log_artifact(self.run_id, str(routes), "figures")

    def pause(self) -> None:
        if self.callbacks is not None:
            self.callbacks.client.update_run(self.run_id, status="SCHEDULED")

    def fail(self) -> None:
        if self.callbacks is not None:
            self.callbacks.finish("FAILED")
