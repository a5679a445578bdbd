"""The ``LabelWorker`` Ray actor: writes teacher-label shards into the run's store.

It knows nothing of teachers. The controller sends it a *shard builder*, a
picklable callable ``build(index) -> pyarrow.Table`` (the pipeline's
:mod:`pipeline.labels.teacher` builders, which solve with PyVRP and check every
solution), and the worker writes the table through
:class:`~storage.datasets.DatasetWriter`: a temporary name, the rename, then the
sidecar. A worker that dies mid-shard leaves no sidecar, so the shard still counts
as missing and another worker writes it again. It takes the rollout workers'
resources (one CPU, the rollout resource when the cluster names one).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import Any

import pyarrow as pa
import ray
import torch

from storage.datasets import DatasetWriter
from storage.manifest import ShardFormat

ShardBuilder = Callable[[int], pa.Table]


def write_label_shard(
    writer: DatasetWriter[pa.Table], build: ShardBuilder, index: int, seed: int | None = None
) -> dict[str, Any]:
    """Build shard ``index`` and write it; its record (as JSON) for the caller."""
    table = build(index)
    rng = getattr(build, "instance_range", None)
    record = writer.write_shard(
        index, table, seed=seed, instance_range=rng(index) if callable(rng) else None
    )
    return record.to_json()


@ray.remote(num_cpus=1)
class LabelWorker:
    def __init__(self, worker_id: str, store_root: str, threads: int = 1) -> None:
        torch.set_num_threads(threads)  # one core per actor: no oversubscription
        self.worker_id = worker_id
        self.store_root = store_root

    def write_shard(
        self,
        dataset_id: str,
        fmt: ShardFormat[pa.Table],
        planned_shards: int,
        build: ShardBuilder,
        index: int,
        seed: int | None = None,
    ) -> dict[str, Any]:
        writer = DatasetWriter(
            self.store_root, dataset_id, fmt, planned_shards, worker_id=self.worker_id
        )
        return write_label_shard(writer, build, index, seed)

    def pid(self) -> int:
        return os.getpid()
