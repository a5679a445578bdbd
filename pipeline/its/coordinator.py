"""The ITS coordinator: walks the schedule with rollout workers and learners on Ray.

:class:`ITSController` is the one controller of a distributed run. It owns no
model; it tells the learners (:class:`workers.learner.Learner`, one or more
replicas per layer) and the rollout workers (:class:`workers.rollout_worker.
RolloutWorker`) what to do for each step of :func:`models.training.its_schedule.its_schedule`:

* ``pretrain_lower`` / ``train_upper``: one epoch on the layer's learner.
* ``generate_lower_data``: plan the epoch's shards, send the upper weights to the
  workers by object reference (once per policy version), and dispatch the missing
  shards. It does **not** wait: the following ``train_lower`` steps stream the
  shards as they land, so lower training overlaps generation.
* ``train_lower``: the lower learner trains on its slice of shards, reading each
  one as soon as it is written, while the controller keeps the workers busy and
  replaces any that die (a dead worker's shard is rewritten by another; the store
  makes that safe, since a shard only counts once its sidecar is written).
* ``refresh_baseline``: the upper learner gets the new lower weights.

After every step the changed learners save checkpoints into the store and the
controller rewrites the run's progress record there; MLflow gets the step's
metrics. On resume the record names the cursor and the checkpoints, and finished
shards in the store are kept: only missing ones are generated. A learner that
dies (its node lost) is recreated from its last checkpoint and the step rerun.

:class:`ITSCoordinator` is the thin actor around the controller that
``pipeline/run_its.py`` creates.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import posixpath
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import ray
from ray.exceptions import GetTimeoutError, OutOfMemoryError, RayActorError

from models.allocator import with_jemalloc
from models.configs import from_dict, to_dict
from models.training.its_schedule import Step, its_schedule
from models.training.lower_data import ShardSpec
from pipeline.config import ITSRunConfig
from pipeline.its.checkpoints import solver_payload
from pipeline.its.imitation_ray import RayImitationSteps
from pipeline.its.runner import CHANGES, Metrics, progress_line, run_step, step_row
from pipeline.its.shard_plan import dataset_id, shard_plan, slice_shards
from storage.checkpoints import save_checkpoint
from storage.datasets import DatasetWriter
from storage.instance_source import check_same_instance_set, instance_set_record
from storage.manifest import load_manifest
from storage.progress import RunProgress, load_progress, run_data_root, run_dir, save_progress
from storage.subset_store import SUBSETS
from workers.learner import Learner
from workers.rollout_worker import RolloutWorker

log = logging.getLogger(__name__)

#: Upper bound on any single wait for a remote call (Ray calls always get a timeout).
CALL_TIMEOUT_S = 3600.0


class PipelineError(RuntimeError):
    """The run cannot go on (e.g. a shard failed on every retry)."""


def _check_kept_shards(writer: DatasetWriter[Any], specs: list[ShardSpec]) -> None:
    """Finished shards are kept on resume only if they are this plan's shards.

    A shard records the instance seed and range it was rolled out on; one that
    disagrees with the plan was written by another configuration, and training on
    it would silently train on the wrong data.
    """
    for rec in writer.completed_shards():
        spec = specs[rec.index]
        planned = (spec.seed, (spec.start, spec.start + spec.count))
        if (rec.seed, rec.instance_range) != planned:
            raise PipelineError(
                f"dataset {writer.dataset_id!r} at {writer.path}: shard {rec.index} holds "
                f"instances {rec.instance_range} of seed {rec.seed}, but this run plans "
                f"{planned[1]} of seed {planned[0]}; it belongs to another run or config"
            )


@dataclass
class _Generation:
    """The shards of one dataset still being written, and who writes what."""

    dataset: str
    specs: list[ShardSpec]
    queue: list[int]
    running: dict[Any, tuple[int, int]] = field(default_factory=dict)  # ref -> (shard, worker)
    attempts: dict[int, int] = field(default_factory=dict)
    started: float = field(default_factory=time.perf_counter)
    rows: int = 0


Callback = Callable[[Step, dict[str, float]], None]


class ITSController(RayImitationSteps):
    """Runs one ITS training on a Ray cluster; see the module docstring (the
    imitation phase's steps are :class:`~pipeline.its.imitation_ray.RayImitationSteps`)."""

    def __init__(
        self,
        config: ITSRunConfig,
        store: str,
        run_id: str,
        on_step: Callback | None = None,
        tracking_run_id: str = "",
        instance_set: dict[str, Any] | None = None,
    ) -> None:
        self.config = config
        self.store = store
        self.run_id = run_id
        self.dir = run_dir(store, run_id)
        self.data = run_data_root(store, run_id)  # this run's lower datasets
        self.on_step = on_step
        self.steps = list(its_schedule(config.its))
        found = load_progress(store, run_id)
        self.progress = found or RunProgress(
            run_id,
            to_dict(config),
            total_steps=len(self.steps),
            tracking_run_id=tracking_run_id,
        )
        if found is not None:  # a resume may have grown the schedule (more epochs)
            self.progress = dataclasses.replace(
                found, total_steps=len(self.steps), config=to_dict(config), status="running"
            )
        # The stored set of problem.instances, fingerprinted (run_its.py passes the
        # record it made while checking the set); a resume refuses a changed set.
        uri = config.problem.instances
        if instance_set is None:
            instance_set = instance_set_record(uri) if uri else {}
        if found is not None:
            check_same_instance_set(found.instance_set, instance_set, f"run {run_id}")
        self.progress = dataclasses.replace(self.progress, instance_set=instance_set)
        self.set_count = int(instance_set.get("count", 0))
        self.generation: _Generation | None = None
        self.workers: list[Any] = []
        self.worker_version = [-1] * config.pipeline.rollout_workers
        self.weights_ref: Any = None
        self.weights_version = -1
        self.learners: dict[str, list[Any]] = {}
        self.restarts = {"upper": 0, "lower": 0, "rollout": 0}

    # -- actors --------------------------------------------------------------------
    def _learner_options(self) -> dict[str, Any]:
        pc = self.config.pipeline
        opts: dict[str, Any] = {"num_cpus": pc.learner_cpus, "num_gpus": pc.learner_gpus}
        if pc.learner_resource:
            opts["resources"] = {pc.learner_resource: 0.001}
        return with_jemalloc(opts)

    def _start_learners(self, layer: str) -> list[Any]:
        """Create (or recreate) the replicas of ``layer`` and load its checkpoint."""
        pc = self.config.pipeline
        world = pc.upper_replicas if layer == "upper" else pc.lower_replicas
        # A replica that is only unreachable (ActorUnavailableError: a stopped or
        # partitioned process) still holds its CPUs and GPUs; kill it, or the new
        # replicas wait for those resources forever.
        for old in self.learners.pop(layer, []):
            with contextlib.suppress(Exception):
                ray.kill(old)
        pc = self.config.pipeline
        actors = [
            Learner.options(**self._learner_options()).remote(  # type: ignore[attr-defined]
                layer,
                self.config.training,
                to_dict(self.config),
                r,
                world,
                pc.learner_threads,
                pc.shard_timeout_s,
            )
            for r in range(world)
        ]
        master = _get(actors[0].address.remote()) if world > 1 else None
        ckpt = self.progress.checkpoint(layer, self.dir)  # rebuilt from the step, checked
        _get([a.setup.remote(master, not ckpt) for a in actors])
        if ckpt:
            _get([a.restore.remote(ckpt) for a in actors])
        self.learners[layer] = actors
        return actors

    def _start_worker(self, slot: int) -> Any:
        pc = self.config.pipeline
        opts: dict[str, Any] = {"num_cpus": 1}
        if pc.rollout_resource:
            opts["resources"] = {pc.rollout_resource: 0.001}
        worker = RolloutWorker.options(**with_jemalloc(opts)).remote(  # type: ignore[attr-defined]
            f"{self.run_id}-w{slot}-r{self.restarts['rollout']}",
            self.config.upper_model,
            self.data,
            self.config.layout,
            pc.rollout_threads,
        )
        self.worker_version[slot] = -1
        return worker

    def shutdown(self) -> None:
        """Stop this run's learners and workers (their resources go back to the cluster)."""
        for actor in [*(a for v in self.learners.values() for a in v), *self.workers]:
            ray.kill(actor)
        self.learners, self.workers = {}, []

    def placements(self) -> dict[str, list[dict[str, Any]]]:
        return {k: _get([a.placement.remote() for a in v]) for k, v in self.learners.items()}

    # -- the run -----------------------------------------------------------------------
    def run(self, max_steps: int | None = None) -> RunProgress:
        """Execute steps from the cursor; ``max_steps`` stops early (tests, budgets)."""
        for layer in ("upper", "lower"):
            if layer not in self.learners:
                self._start_learners(layer)
        if not self.workers:
            n = self.config.pipeline.rollout_workers
            self.workers = [self._start_worker(i) for i in range(n)]
        done = 0
        while self.progress.cursor < len(self.steps):
            if max_steps is not None and done >= max_steps:
                return self.progress
            step = self.steps[self.progress.cursor]
            metrics = self._run_with_restarts(step)
            self._commit(step, metrics, CHANGES[step.kind], metrics[f"time/{step.kind}_s"])
            done += 1
        self._drain_generation()
        self.progress = dataclasses.replace(self.progress, status="finished")
        save_progress(self.store, self.progress)
        return self.progress

    def _run_with_restarts(self, step: Step) -> Metrics:
        for attempt in range(3):
            try:
                return run_step(self, step)
            # Ray's memory monitor's kill is an OutOfMemoryError, not a RayActorError.
            except (RayActorError, OutOfMemoryError) as exc:
                layer = self._dead_learner()
                if layer is None or attempt == 2:
                    raise
                self.restarts[layer] += 1
                log.warning(
                    "step %d (%s): the %s learner died (%s); restarting it from %s",
                    step.index,
                    step.kind,
                    layer,
                    type(exc).__name__,
                    self.progress.checkpoint(layer, self.dir),
                )
                self._start_learners(layer)
        raise AssertionError("unreachable")

    def _dead_learner(self) -> str | None:
        for layer, actors in self.learners.items():
            for a in actors:
                try:
                    _get(a.pid.remote(), timeout=30)
                except (RayActorError, GetTimeoutError):
                    return layer
        return None

    def _call(self, layer: str, method: str, *args: Any) -> Any:
        """Call ``method`` on every replica of ``layer``; rank 0's result."""
        return _get([getattr(a, method).remote(*args) for a in self.learners[layer]])[0]

    # -- the steps (pipeline.its.runner.Backend) -------------------------------------
    def pretrain_lower(self, step: Step) -> Metrics:
        return dict(self._call("lower", "pretrain_lower", step.lower_epoch))

    def train_upper(self, step: Step) -> Metrics:
        return dict(self._call("upper", "train_upper", step.epoch))

    def generate_lower_data(self, step: Step) -> Metrics:
        """Hand the shards to the rollout workers and return at once: the lower
        learner trains on each shard as it lands (``train_lower``)."""
        upper_w = self._upper_weights(step.epoch)
        self._call("lower", "set_upper", upper_w)
        return self._start_generation(step)

    # -- data generation ------------------------------------------------------------
    def _upper_weights(self, version: int) -> Any:
        """An object reference to the upper weights of ``version`` (made once)."""
        if self.weights_version != version or self.weights_ref is None:
            self.weights_ref = self.learners["upper"][0].weights.remote()
            self.weights_version = version
        return self.weights_ref

    def _start_generation(self, step: Step) -> dict[str, float]:
        self._drain_generation()  # a previous dataset must be finished first
        specs = shard_plan(self.config, step, self.set_count)
        ds = dataset_id(step.epoch)
        writer = DatasetWriter(self.data, ds, SUBSETS, len(specs), worker_id="coordinator")
        missing = [] if writer.is_complete() else writer.missing_shards(verify=True)
        _check_kept_shards(writer, specs)
        self.generation = _Generation(ds, specs, missing)
        self._pump(step.epoch)
        return {
            "rollout/planned_shards": float(len(specs)),
            "rollout/missing_shards": float(len(missing)),
            "rollout/instances": float(sum(s.count for s in specs)),
        }

    def _pump(self, version: int, timeout: float = 0.0) -> None:
        """Collect finished shards, replace dead workers, hand out queued shards."""
        gen = self.generation
        if gen is None:
            return
        if gen.running:
            ready, _ = ray.wait(list(gen.running), num_returns=len(gen.running), timeout=timeout)
            for ref in ready:
                shard, slot = gen.running.pop(ref)
                try:
                    rec = _get(ref, timeout=60)
                    gen.rows += int(rec["rows"])
                except RayActorError:
                    log.warning(
                        "rollout worker %d died writing shard %d; replacing it", slot, shard
                    )
                    self.restarts["rollout"] += 1
                    self.workers[slot] = self._start_worker(slot)
                    self._requeue(gen, shard)
                except Exception as exc:  # a shard that fails on its own is retried
                    log.warning("shard %d of %s failed: %s", shard, gen.dataset, exc)
                    self._requeue(gen, shard)
        busy = {slot for _, slot in gen.running.values()}
        for slot in range(len(self.workers)):
            if slot in busy or not gen.queue:
                continue
            shard = gen.queue.pop(0)
            worker = self.workers[slot]
            if self.worker_version[slot] != version:
                # Sent once per policy version; Ray resolves the reference to the weights.
                worker.set_weights.remote(version, self._upper_weights(version))
                self.worker_version[slot] = version
            ref = worker.write_shard.remote(gen.dataset, len(gen.specs), gen.specs[shard])
            gen.running[ref] = (shard, slot)

    def _requeue(self, gen: _Generation, shard: int) -> None:
        gen.attempts[shard] = gen.attempts.get(shard, 0) + 1
        if gen.attempts[shard] > self.config.pipeline.shard_retries:
            raise PipelineError(f"{gen.dataset}: shard {shard} failed {gen.attempts[shard]} times")
        gen.queue.insert(0, shard)

    def _drain_generation(self) -> None:
        """Wait for the current dataset's last shards and write its manifest."""
        gen = self.generation
        if gen is None:
            return
        while gen.queue or gen.running:
            self._pump(self.progress.upper_version, timeout=1.0)
        DatasetWriter(self.data, gen.dataset, SUBSETS, len(gen.specs)).finalize()
        self.progress = dataclasses.replace(
            self.progress, datasets=[*self.progress.datasets, gen.dataset]
        )
        self.generation = None

    def train_lower(self, step: Step) -> Metrics:
        ds = dataset_id(step.epoch)
        specs = shard_plan(self.config, step, self.set_count)
        if self.generation is None or self.generation.dataset != ds:
            m = load_manifest(self.data, ds)
            if m is None or not m.complete:
                # Resumed in the middle of a phase: finish the half-written dataset.
                writer = DatasetWriter(self.data, ds, SUBSETS, len(specs), worker_id="coordinator")
                _check_kept_shards(writer, specs)
                self.generation = _Generation(ds, specs, writer.missing_shards(verify=True))
        lower = self.learners["lower"]
        shards = slice_shards(len(specs), step)
        refs = [a.train_lower_shards.remote(self.data, ds, shards) for a in lower]
        while True:
            self._pump(step.epoch)
            ready, _ = ray.wait(refs, num_returns=len(refs), timeout=0.5)
            if len(ready) == len(refs):
                break
        metrics: dict[str, float] = _get(refs)[0]
        gen = self.generation
        if gen is not None and not gen.queue and not gen.running:
            elapsed = time.perf_counter() - gen.started
            metrics["rollout/dataset_seconds"] = elapsed
            self._drain_generation()
        return metrics

    # -- persistence ------------------------------------------------------------------
    def _commit(self, step: Step, metrics: Metrics, changed: frozenset[str], dt: float) -> None:
        cursor = step.index + 1
        paths = {}
        for layer in sorted(changed):  # the record holds names, rebuilt into paths
            paths[layer] = RunProgress.checkpoint_name(layer, cursor)
            self._call(layer, "save", posixpath.join(self.dir, paths[layer]))
        row = step_row(step, metrics)
        old = self.progress
        version = step.epoch if step.kind == "train_upper" else old.upper_version
        self.progress = dataclasses.replace(
            old,
            cursor=cursor,
            upper_checkpoint=paths.get("upper", old.upper_checkpoint),
            lower_checkpoint=paths.get("lower", old.lower_checkpoint),
            upper_version=version,
            wall_s=old.wall_s + dt,
            history=[*old.history, row],
        )
        save_progress(self.store, self.progress)
        for layer in paths:  # the record no longer names the older ones
            previous = old.checkpoint(layer, self.dir)  # this run's own file, or StorageError
            if previous and previous != self.progress.checkpoint(layer, self.dir):
                _remove(previous)
        if self.on_step is not None:
            self.on_step(step, metrics)
        print(progress_line(step, len(self.steps), metrics), flush=True)

    def export_model(self, path: str, upper_from: str = "model") -> str:
        """Both layers in the solver's checkpoint format (``dldrl solve --model``);
        ``upper_from="baseline"`` takes the rollout baseline's upper policy."""
        upper = _get(self.learners["upper"][0].weights.remote(upper_from))
        lower = _get(self.learners["lower"][0].weights.remote())
        save_checkpoint(
            path,
            {
                **solver_payload(self.config, upper, lower),
                "history": self.progress.history,
                "wall_s": self.progress.wall_s,
                "run_id": self.run_id,
                "cursor": self.progress.cursor,
                "upper_from": upper_from,
            },
        )
        return path


def _remove(path: str) -> None:
    import os

    with contextlib.suppress(FileNotFoundError):
        os.remove(path)


def _get(refs: Any, timeout: float = CALL_TIMEOUT_S) -> Any:
    return ray.get(refs, timeout=timeout)


@ray.remote(num_cpus=0, max_restarts=0)
class ITSCoordinator:
    """The actor ``run_its.py`` creates: one controller, its MLflow run, its registry."""

    def __init__(
        self,
        config: dict[str, Any],
        store: str,
        run_id: str,
        tracking_uri: str = "",
        instance_set: dict[str, Any] | None = None,
    ) -> None:
        self.config = from_dict(ITSRunConfig, config, "coordinator config")
        self.store, self.run_id, self.tracking_uri = store, run_id, tracking_uri
        self.instance_set = instance_set  # run_its.py's record of problem.instances

    def run(self, max_steps: int | None = None) -> dict[str, Any]:
        from pipeline.tracking.run_tracker import RunTracker

        tracker = RunTracker(self.tracking_uri, self.config, self.store, self.run_id)
        ctl = ITSController(
            self.config, self.store, self.run_id, tracker.on_step, tracker.run_id, self.instance_set
        )
        tracker.attach(ctl)
        try:
            progress = ctl.run(max_steps)
            if progress.status == "finished":
                tracker.finish(ctl)
            else:
                tracker.pause()
            placements = ctl.placements()
        except BaseException:
            tracker.fail()
            raise
        finally:
            ctl.shutdown()
        return {
            "run_id": self.run_id,
            "cursor": ctl.progress.cursor,
            "total_steps": len(ctl.steps),
            "status": ctl.progress.status,
            "tracking_run_id": tracker.run_id,
            "registered": ctl.progress.registered,
            "model_path": tracker.model_path,
            "restarts": ctl.restarts,
            "placements": placements,
            "wall_s": ctl.progress.wall_s,
        }
