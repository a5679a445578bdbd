"""Teacher labels in Parquet: shards of labelled instances and of labelled subsets.

Two shard kinds, both written through :class:`~storage.datasets.DatasetWriter`
(temp name and rename, a sha256 sidecar per shard, the manifest last, resume by
missing shard), with Parquet page checksums as in :mod:`storage.subset_store`.

**Instance labels** (:data:`INSTANCE_LABELS`, one row per instance; the upper
layer's labels)::

    instance      int64                 index of the instance in its seeded stream
    depot         fixed_size_list<float64, 2>
    tasks         list<fixed_size_list<float64, 2>>   [N, 2]
    max_distance  float64               D
    n_uavs        int16                 V
    uav           list<int16>           [N] the teacher's UAV of each task, -1 unvisited
    routes        list<list<int32>>     [V][...] each UAV's route, task ids in order
    objective     float64               the prize the routes collect (checker-verified)
    teacher_s     float64               seconds the teacher spent on this instance

Coordinates are float64 here (unlike subset shards): a teacher's route may end
within a rounding of D, and float32 coordinates could make it infeasible.

**Subset labels** (:data:`SUBSET_LABELS`; the lower layer's): the subset schema
of :mod:`storage.subset_store` plus ``route list<int32>``, the teacher's route of
that subset in visiting order (task ids of the source instance).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
import numpy.typing as npt
import pyarrow as pa
import pyarrow.fs as pafs
import pyarrow.parquet as pq

from models.lower.subproblems import Subproblem
from models.training.imitation import LowerLabels, UpperLabels, teacher_subsets
from models.training.labels import allocation_from_routes
from storage.filesystem import StorageError
from storage.manifest import ShardFormat
from storage.subset_store import (
    MISSION_SCHEMA,
    SCHEMA,
    read_format_file,
    table_to_subproblems,
)

__all__ = [
    "INSTANCE_LABELS",
    "INSTANCE_LABEL_SCHEMA",
    "SUBSET_LABELS",
    "InstanceLabelRows",
    "LabelCorruptError",
    "instance_label_table",
    "read_instance_labels",
    "read_lower_labels",
    "read_upper_labels",
    "subset_label_table",
    "table_to_instance_labels",
    "table_to_subset_labels",
]

_FORMAT_KEY = b"dldrl.format"
INSTANCE_FORMAT = "dldrl-instance-labels/1"
SUBSET_FORMAT = "dldrl-subset-labels/1"
_XY64 = pa.list_(pa.float64(), 2)

INSTANCE_LABEL_SCHEMA = pa.schema(
    [
        pa.field("instance", pa.int64(), nullable=False),
        pa.field("depot", _XY64, nullable=False),
        pa.field("tasks", pa.list_(_XY64), nullable=False),
        pa.field("max_distance", pa.float64(), nullable=False),
        pa.field("n_uavs", pa.int16(), nullable=False),
        pa.field("uav", pa.list_(pa.int16()), nullable=False),
        pa.field("routes", pa.list_(pa.list_(pa.int32())), nullable=False),
        pa.field("objective", pa.float64(), nullable=False),
        pa.field("teacher_s", pa.float64(), nullable=False),
    ],
    metadata={_FORMAT_KEY: INSTANCE_FORMAT.encode()},
)


def _subset_label_schema(base: pa.Schema) -> pa.Schema:
    return base.append(pa.field("route", pa.list_(pa.int32()), nullable=False)).with_metadata(
        {_FORMAT_KEY: SUBSET_FORMAT.encode()}
    )


SUBSET_LABEL_SCHEMA = _subset_label_schema(SCHEMA)
MISSION_SUBSET_LABEL_SCHEMA = _subset_label_schema(MISSION_SCHEMA)


class LabelCorruptError(StorageError):
    """A label file fails its page checksums, cannot be parsed, or is not a label file."""


@dataclass(frozen=True)
class InstanceLabelRows:
    """Decoded instance labels of one N: coords [M, N+1, 2] (depot first), D [M],
    V [M], the teacher's UAV of each task [M, N] (-1 unvisited), its routes, its
    objectives [M] and the instance indices [M]."""

    instance: npt.NDArray[np.int64]
    coords: npt.NDArray[np.float64]
    max_distance: npt.NDArray[np.float64]
    n_uavs: npt.NDArray[np.int64]
    uav: npt.NDArray[np.int64]
    routes: tuple[tuple[tuple[int, ...], ...], ...]
    objective: npt.NDArray[np.float64]
    teacher_s: npt.NDArray[np.float64]


def instance_label_table(
    instance: Sequence[int],
    coords: npt.ArrayLike,
    max_distance: Sequence[float],
    routes: Sequence[Sequence[Sequence[int]]],
    objective: Sequence[float],
    teacher_s: Sequence[float],
) -> pa.Table:
    """Rows of :data:`INSTANCE_LABEL_SCHEMA` for M instances of N tasks.

    coords: [M, N+1, 2] with the depot first; routes[m]: one route per UAV.

    Raises:
        ValueError: a route names a task outside 0..N-1 or a task twice.
    """
    xy = np.asarray(coords, dtype=np.float64)
    m = len(instance)
    if xy.ndim != 3 or xy.shape[0] != m or xy.shape[2] != 2:
        raise ValueError(f"coords must be [{m}, N+1, 2], got {xy.shape}")
    n = xy.shape[1] - 1
    uav = np.full((m, n), -1, dtype=np.int16)
    for i, inst_routes in enumerate(routes):
        try:
            uav[i] = allocation_from_routes(n, inst_routes)
        except ValueError as exc:
            raise ValueError(f"instance {instance[i]}: {exc}") from None
    flat_xy = pa.FixedSizeListArray.from_arrays(pa.array(xy[:, 1:].reshape(-1)), 2)
    task_offsets = pa.array(np.arange(m + 1, dtype=np.int32) * n)
    routes_arr = pa.array(
        [[[int(t) for t in r] for r in rs] for rs in routes], pa.list_(pa.list_(pa.int32()))
    )
    arrays = [
        pa.array(np.asarray(instance, dtype=np.int64)),
        pa.FixedSizeListArray.from_arrays(pa.array(xy[:, 0].reshape(-1)), 2),
        pa.ListArray.from_arrays(task_offsets, flat_xy),
        pa.array(np.asarray(max_distance, dtype=np.float64)),
        pa.array(np.asarray([len(r) for r in routes], dtype=np.int16)),
        pa.ListArray.from_arrays(task_offsets, pa.array(uav.reshape(-1))),
        routes_arr,
        pa.array(np.asarray(objective, dtype=np.float64)),
        pa.array(np.asarray(teacher_s, dtype=np.float64)),
    ]
    return pa.Table.from_arrays(arrays, schema=INSTANCE_LABEL_SCHEMA)


def table_to_instance_labels(table: pa.Table, where: str = "label table") -> InstanceLabelRows:
    """Decode an instance-label table whose instances all have the same N.

    Raises:
        LabelCorruptError: the table is not of this schema, or its rows disagree.
    """
    if not table.schema.equals(INSTANCE_LABEL_SCHEMA, check_metadata=False):
        raise LabelCorruptError(f"{where}: not an instance-label table")
    m = table.num_rows
    cols = {name: table.column(name).combine_chunks() for name in table.schema.names}
    lengths = np.asarray(cols["tasks"].value_lengths(), dtype=np.int64) if m else np.zeros(0)
    if m and (lengths != lengths[0]).any():
        raise LabelCorruptError(f"{where}: instances of different N in one label table")
    n = int(lengths[0]) if m else 0
    tasks = np.asarray(cols["tasks"].flatten().flatten(), dtype=np.float64).reshape(m, n, 2)
    depot = np.asarray(cols["depot"].flatten(), dtype=np.float64).reshape(m, 1, 2)
    uav = np.asarray(cols["uav"].flatten(), dtype=np.int64)
    if uav.size != m * n:
        raise LabelCorruptError(f"{where}: the uav lists do not hold one UAV per task")
    routes = tuple(tuple(tuple(int(t) for t in r) for r in rs) for rs in cols["routes"].to_pylist())
    n_uavs = np.asarray(cols["n_uavs"], dtype=np.int64)
    for i, rs in enumerate(routes):
        if len(rs) != n_uavs[i]:
            raise LabelCorruptError(f"{where}: row {i} has {len(rs)} routes for V = {n_uavs[i]}")
    return InstanceLabelRows(
        instance=np.asarray(cols["instance"], dtype=np.int64),
        coords=np.concatenate([depot, tasks], axis=1),
        max_distance=np.asarray(cols["max_distance"], dtype=np.float64),
        n_uavs=n_uavs,
        uav=uav.reshape(m, n),
        routes=routes,
        objective=np.asarray(cols["objective"], dtype=np.float64),
        teacher_s=np.asarray(cols["teacher_s"], dtype=np.float64),
    )


def subset_label_table(subsets: pa.Table, routes: Sequence[Sequence[int]]) -> pa.Table:
    """A subset table (:mod:`storage.subset_store`) with each row's teacher route."""
    if len(routes) != subsets.num_rows:
        raise ValueError(f"{subsets.num_rows} subsets but {len(routes)} routes")
    schema = _subset_label_schema(subsets.schema.remove_metadata())
    col = pa.array([[int(t) for t in r] for r in routes], pa.list_(pa.int32()))
    return pa.Table.from_arrays([*subsets.columns, col], schema=schema)


def table_to_subset_labels(
    table: pa.Table, where: str = "label table"
) -> tuple[list[Subproblem], list[tuple[int, ...]]]:
    """The subsets of a subset-label table and the teacher route of each.

    Raises:
        LabelCorruptError: not a subset-label table, or a route names a task that is
            not in its subset.
    """
    names = table.schema.names
    if "route" not in names:
        raise LabelCorruptError(f"{where}: not a subset-label table (no route column)")
    base = table.drop_columns(["route"])
    subs = table_to_subproblems(base.replace_schema_metadata(SCHEMA.metadata), where)
    routes = [tuple(int(t) for t in r) for r in table.column("route").to_pylist()]
    for k, (s, r) in enumerate(zip(subs, routes, strict=True)):
        if not set(r) <= {int(t) for t in s.task_ids}:
            raise LabelCorruptError(f"{where}: row {k}'s route leaves its subset")
    return subs, routes


def _write(fs: pafs.FileSystem, path: str, table: pa.Table) -> None:
    with fs.open_output_stream(path) as out:
        pq.write_table(table, out, compression="zstd", write_page_checksum=True)


def _read(fs: pafs.FileSystem, path: str, fmt: str) -> pa.Table:
    return read_format_file(fs, path, fmt, LabelCorruptError, "label")


@dataclass(frozen=True)
class InstanceLabelShards(ShardFormat[pa.Table]):
    kind: ClassVar[str] = "instance-labels"
    suffix: ClassVar[str] = ".parquet"

    def write(self, fs: pafs.FileSystem, path: str, data: pa.Table) -> int:
        if not data.schema.equals(INSTANCE_LABEL_SCHEMA, check_metadata=False):
            raise ValueError(f"{path}: the table is not of the instance-label schema")
        _write(fs, path, data.cast(INSTANCE_LABEL_SCHEMA))
        return int(data.num_rows)

    def read(self, fs: pafs.FileSystem, path: str) -> pa.Table:
        return _read(fs, path, INSTANCE_FORMAT)


@dataclass(frozen=True)
class SubsetLabelShards(ShardFormat[pa.Table]):
    kind: ClassVar[str] = "subset-labels"
    suffix: ClassVar[str] = ".parquet"

    def write(self, fs: pafs.FileSystem, path: str, data: pa.Table) -> int:
        if "route" not in data.schema.names:
            raise ValueError(f"{path}: the table has no route column")
        _write(fs, path, data)
        return int(data.num_rows)

    def read(self, fs: pafs.FileSystem, path: str) -> pa.Table:
        return _read(fs, path, SUBSET_FORMAT)


INSTANCE_LABELS = InstanceLabelShards()
SUBSET_LABELS = SubsetLabelShards()


def read_upper_labels(root: str, dataset_id: str) -> UpperLabels:
    """Every instance label of a complete dataset, as the upper layer's labels."""
    rows = read_instance_labels(root, dataset_id)
    return UpperLabels(rows.coords, rows.uav)


def read_instance_labels(root: str, dataset_id: str) -> InstanceLabelRows:
    """Every instance label of a complete dataset, its routes included."""
    from storage.datasets import DatasetReader

    reader = DatasetReader(root, dataset_id, INSTANCE_LABELS)
    parts = [
        table_to_instance_labels(t, f"{dataset_id}/shard {rec.index}")
        for rec, t in reader.iter_shards()
    ]
    if not parts:
        raise StorageError(f"label dataset {dataset_id!r} holds no shards")

    def cat(name: str) -> np.ndarray:
        return np.concatenate([getattr(p, name) for p in parts])

    return InstanceLabelRows(
        instance=cat("instance"),
        coords=cat("coords"),
        max_distance=cat("max_distance"),
        n_uavs=cat("n_uavs"),
        uav=cat("uav"),
        routes=tuple(r for p in parts for r in p.routes),
        objective=cat("objective"),
        teacher_s=cat("teacher_s"),
    )


def read_lower_labels(
    root: str, dataset_id: str, teacher_dataset: str | None = None
) -> LowerLabels:
    """Every subset label of a complete dataset, as the lower layer's labels."""
    from storage.datasets import DatasetReader

    reader = DatasetReader(root, dataset_id, SUBSET_LABELS)
    subs: list[Subproblem] = []
    routes: list[tuple[int, ...]] = []
    for rec, t in reader.iter_shards():
        s, r = table_to_subset_labels(t, f"{dataset_id}/shard {rec.index}")
        subs += s
        routes += r
    if not subs:
        raise StorageError(f"label dataset {dataset_id!r} holds no subsets")
    if teacher_dataset:  # the subsets of the teacher's own allocations, free labels
        rows = read_instance_labels(root, teacher_dataset)
        more = teacher_subsets(rows.coords, rows.max_distance, rows.routes)
        subs += list(more.subsets)
        routes += [tuple(r) for r in more.routes]
    return LowerLabels(subs, routes)
