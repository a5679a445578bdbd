"""The imitation phase's steps on Ray, for :class:`~pipeline.its.coordinator.ITSController`.

Label shards are written by Ray label workers (:mod:`workers.label_worker`), as
many as the run's rollout workers unless ``imitate.workers`` says otherwise, with
the rollout workers' resources: the rollout workers are stopped for the while
(they would hold those CPUs idle) and started again for the next rollout. The
learners read the finished datasets from the store by id and run their
imitation epochs; the lower learner first takes the imitated upper weights, so
that its evaluation sets are the new policy's allocations.
"""

from __future__ import annotations

from typing import Any

import ray

from models.training.its_schedule import Step
from pipeline.config import ITSRunConfig
from pipeline.its.imitation_plan import Metrics, generate, lower_label_run, upper_label_run
from pipeline.labels.generate import LabelRun, generate_ray
from storage.manifest import Manifest

#: How long a learner's imitation epoch or a weights fetch may take.
CALL_TIMEOUT_S = 6 * 3600.0


class RayImitationSteps:
    """The Backend's imitation steps and ``refresh_baseline``; mixed into the controller."""

    config: ITSRunConfig
    run_id: str
    data: str
    workers: list[Any]
    learners: dict[str, list[Any]]

    def _call(self, layer: str, method: str, *args: Any) -> Any: ...  # the controller's

    def _start_worker(self, slot: int) -> Any: ...  # the controller's

    def refresh_baseline(self, step: Step) -> Metrics:
        lower_w = self.learners["lower"][0].weights.remote()
        if step.phase == "imitate":  # the imitated pair becomes the rollout baseline
            return dict(self._call("upper", "adopt_baseline", lower_w))
        return dict(self._call("upper", "refresh_baseline", lower_w))

    def _label_root(self) -> str:
        return self.config.imitate.label_store or self.data

    def _write_labels(self, run: LabelRun) -> Manifest:
        pc = self.config.pipeline
        for worker in self.workers:  # their CPUs go to the label workers meanwhile
            ray.kill(worker)
        try:
            return generate_ray(
                run,
                self.config.imitate.workers or pc.rollout_workers,
                resource=pc.rollout_resource,
                threads=pc.rollout_threads,
            )
        finally:
            self.workers = [self._start_worker(k) for k in range(len(self.workers))]

    def generate_labels(self, step: Step) -> Metrics:
        run = upper_label_run(self.config, self._label_root())
        return generate(run, self._write_labels, step, "labels")

    def imitate_upper(self, step: Step) -> Metrics:
        run = upper_label_run(self.config, self._label_root())
        settings = self.config.imitate.settings
        return dict(self._call("upper", "imitate_upper", run.root, run.dataset_id, settings))

    def _lower_labels(self) -> tuple[LabelRun, Any]:
        ref = self.learners["upper"][0].weights.remote()
        weights = ray.get(ref, timeout=CALL_TIMEOUT_S)
        return lower_label_run(self.config, self._label_root(), weights, self.run_id), ref

    def generate_lower_labels(self, step: Step) -> Metrics:
        run, ref = self._lower_labels()
        self._call("lower", "set_upper", ref)
        return generate(run, self._write_labels, step, "lower_labels")

    def imitate_lower(self, step: Step) -> Metrics:
        run, _ = self._lower_labels()
        settings = self.config.imitate.settings
        teacher = None
        if settings.lower_teacher_subsets:  # the upper labels' subsets too
            upper = upper_label_run(self.config, self._label_root())
            generate(upper, self._write_labels, step, "labels")
            teacher = upper.dataset_id
        return dict(
            self._call("lower", "imitate_lower", run.root, run.dataset_id, settings, teacher)
        )
