"""Write a label dataset with either executor: in this process, or on Ray label workers.

Both executors ask the store which shards are missing (:meth:`DatasetWriter.
missing_shards`), so a stopped generation resumes where it stopped, and both call
the same builder for each index: the shards they write are equal. Progress is one
line per finished shard on ``progress`` (labels so far, labels per second, ETA);
``on_shard`` receives each shard's record, for MLflow metrics.
"""

from __future__ import annotations

import logging
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, TextIO

import pyarrow as pa

from models.allocator import with_jemalloc
from storage.datasets import DatasetWriter
from storage.manifest import Manifest, ShardFormat
from workers.label_worker import LabelWorker, ShardBuilder, write_label_shard

log = logging.getLogger(__name__)

#: How long one shard may take on a worker before the generation gives up on it.
SHARD_TIMEOUT_S = 3600.0
#: Attempts per shard (a worker that dies, or a shard that fails on its own).
MAX_ATTEMPTS = 3

OnShard = Callable[[dict[str, Any]], None]


@dataclass(frozen=True)
class LabelRun:
    """Where a label dataset goes and how it is built: ``build(index)`` for each of
    ``planned`` shards into ``dataset_id`` of the store at ``root``."""

    root: str
    dataset_id: str
    fmt: ShardFormat[pa.Table]
    planned: int
    build: ShardBuilder
    seed: int | None = None


class _Progress:
    def __init__(self, run: LabelRun, todo: int, out: TextIO | None) -> None:
        self.run, self.todo, self.out = run, todo, out
        self.done = self.rows = 0
        self.t0 = time.perf_counter()

    def shard(self, rec: dict[str, Any]) -> None:
        self.done += 1
        self.rows += int(rec["rows"])
        if self.out is None:
            return
        dt = time.perf_counter() - self.t0
        rate = self.rows / max(dt, 1e-9)
        eta = dt / self.done * (self.todo - self.done)
        print(
            f"labels {self.run.dataset_id}: shard {rec['index']} written "
            f"({self.done}/{self.todo} this run, {self.rows} rows, {rate:.2f} rows/s, "
            f"ETA {eta:.0f} s)",
            file=self.out,
            flush=True,
        )


def generate_local(
    run: LabelRun, progress: TextIO | None = sys.stderr, on_shard: OnShard | None = None
) -> Manifest:
    """Write every missing shard in this process, then the manifest."""
    writer = DatasetWriter(run.root, run.dataset_id, run.fmt, run.planned)
    if writer.is_complete():
        return _manifest(writer)
    todo = writer.missing_shards()
    prog = _Progress(run, len(todo), progress)
    for index in todo:
        rec = write_label_shard(writer, run.build, index, run.seed)
        prog.shard(rec)
        if on_shard is not None:
            on_shard(rec)
    return writer.finalize()


def generate_ray(
    run: LabelRun,
    workers: int,
    *,
    resource: str = "",
    threads: int = 1,
    progress: TextIO | None = sys.stderr,
    on_shard: OnShard | None = None,
) -> Manifest:
    """Write every missing shard on ``workers`` Ray label workers (the caller has
    connected to Ray), replacing workers that die, then the manifest.

    Raises:
        RuntimeError: a shard failed :data:`MAX_ATTEMPTS` times (the message holds
            its last error); the shards written so far stay in the store.
    """
    import ray
    from ray.exceptions import GetTimeoutError, RayActorError

    if workers < 1:
        raise ValueError(f"label workers must be >= 1, got {workers}")
    writer = DatasetWriter(run.root, run.dataset_id, run.fmt, run.planned)
    if writer.is_complete():
        return _manifest(writer)
    queue = writer.missing_shards()
    prog = _Progress(run, len(queue), progress)
    opts: dict[str, Any] = {"num_cpus": 1}
    if resource:
        opts["resources"] = {resource: 0.001}
    restarts = 0

    def start(slot: int) -> Any:
        name = f"{run.dataset_id}-l{slot}-r{restarts}"
        return LabelWorker.options(**with_jemalloc(opts)).remote(  # type: ignore[attr-defined]
            name, run.root, threads
        )

    actors = [start(k) for k in range(min(workers, len(queue)))]
    build_ref = ray.put(run.build)
    running: dict[Any, tuple[int, int, float]] = {}  # ref -> (shard, slot, started)
    attempts: dict[int, int] = {}
    try:
        while queue or running:
            busy = {slot for _, slot, _ in running.values()}
            for slot in range(len(actors)):
                if slot in busy or not queue:
                    continue
                index = queue.pop(0)
                ref = actors[slot].write_shard.remote(
                    run.dataset_id, run.fmt, run.planned, build_ref, index, run.seed
                )
                running[ref] = (index, slot, time.perf_counter())
            ready, _ = ray.wait(list(running), num_returns=1, timeout=5.0)
            for ref in ready:
                index, slot, _ = running.pop(ref)
                try:
                    rec = ray.get(ref, timeout=60)
                except (RayActorError, GetTimeoutError) as exc:
                    log.warning("label worker %d died writing shard %d; replacing it", slot, index)
                    restarts += 1
                    actors[slot] = start(slot)
                    _retry(queue, attempts, index, exc)
                    continue
                except Exception as exc:  # a shard that fails on its own is retried
                    _retry(queue, attempts, index, exc)
                    continue
                prog.shard(rec)
                if on_shard is not None:
                    on_shard(rec)
            now = time.perf_counter()
            for index, slot, t in list(running.values()):
                if now - t > SHARD_TIMEOUT_S:
                    ray.kill(actors[slot])
                    log.warning(
                        "shard %d ran past %.0f s; its worker is replaced", index, SHARD_TIMEOUT_S
                    )
    finally:
        for a in actors:
            ray.kill(a)
    return writer.finalize()


def _retry(queue: list[int], attempts: dict[int, int], index: int, exc: BaseException) -> None:
    attempts[index] = attempts.get(index, 0) + 1
    if attempts[index] >= MAX_ATTEMPTS:
        raise RuntimeError(f"label shard {index} failed {MAX_ATTEMPTS} times: {exc}") from exc
    log.warning("label shard %d failed (%s); retrying", index, exc)
    queue.append(index)


def _manifest(writer: DatasetWriter[pa.Table]) -> Manifest:
    from storage.manifest import load_manifest

    m = load_manifest(writer.root, writer.dataset_id)
    assert m is not None
    return m
