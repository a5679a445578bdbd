"""Lower-layer subproblem datasets in Parquet: one row per UAV subset (ragged).

Schema (:data:`SCHEMA`)::

    instance      int64                              index of the source instance
    uav           int16                              UAV v of that instance
    depot         fixed_size_list<float32, 2>        [2]
    tasks         list<fixed_size_list<float32, 2>>  [m, 2], m >= 0 (a UAV may get none)
    task_ids      list<int32>                        [m] ids into the source instance
    prizes        list<float32>                      [m]
    max_distance  float32                            D
    end           fixed_size_list<float32, 2>        [2], only in tables of missions
                                                     with an end depot (MISSION_SCHEMA)

Coordinates, prizes and D are stored as float32, half the bytes of float64 and what
the networks consume anyway. A :class:`~models.lower.subproblems.Subproblem` read back
holds float64 arrays of those float32 values, so it differs from the original by
float32 rounding (relative 6e-8). That is safe because no stored length is trusted:
route lengths are always recomputed in float64 by the checker, from the instance.

Files are written with Parquet page checksums (CRC-32 of every data page) and read
with checksum verification on, so a flipped byte in page data raises even without
the sha256 that :mod:`storage.manifest` keeps per shard. The Arrow schema carries
``dldrl.format`` metadata so that a foreign Parquet file is refused.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, ClassVar, NamedTuple

import numpy as np
import numpy.typing as npt
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.fs as pafs
import pyarrow.parquet as pq
import torch

from models.lower.subproblems import Subproblem, SubproblemBatch
from storage import filesystem as sfs
from storage.filesystem import StorageError, StoreRoot, resolve_root
from storage.manifest import ShardFormat

__all__ = [
    "FORMAT",
    "SCHEMA",
    "SUBSETS",
    "SubsetCorruptError",
    "SubsetShards",
    "batch_indices",
    "read_parquet",
    "read_subsets",
    "subsets_to_table",
    "table_to_subproblems",
    "write_parquet",
    "write_subsets",
]

FORMAT = "dldrl-subsets/1"
_FORMAT_KEY = b"dldrl.format"
_XY = pa.list_(pa.float32(), 2)

SCHEMA = pa.schema(
    [
        pa.field("instance", pa.int64(), nullable=False),
        pa.field("uav", pa.int16(), nullable=False),
        pa.field("depot", _XY, nullable=False),
        pa.field("tasks", pa.list_(_XY), nullable=False),
        pa.field("task_ids", pa.list_(pa.int32()), nullable=False),
        pa.field("prizes", pa.list_(pa.float32()), nullable=False),
        pa.field("max_distance", pa.float32(), nullable=False),
    ],
    metadata={_FORMAT_KEY: FORMAT.encode()},
)

#: The schema of subsets that end at an end depot: :data:`SCHEMA` plus ``end``.
MISSION_SCHEMA = SCHEMA.append(pa.field("end", _XY, nullable=False))


def _schema(names: Sequence[str]) -> pa.Schema:
    return MISSION_SCHEMA if "end" in names else SCHEMA


_I32 = np.iinfo(np.int32)
_I16 = np.iinfo(np.int16)


class SubsetCorruptError(StorageError):
    """A Parquet subset file fails its page checksums, cannot be parsed or is foreign."""


def batch_indices(
    n_instances: int, n_uavs: int, first_instance: int = 0
) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64]]:
    """``(instance, uav)`` of the rows of :func:`models.adapter.subproblems_from_allocation`.

    Row ``b*V + v`` is UAV ``v`` of instance ``first_instance + b``; both are [B*V].
    """
    inst = np.repeat(np.arange(n_instances, dtype=np.int64) + first_instance, n_uavs)
    uav = np.tile(np.arange(n_uavs, dtype=np.int64), n_instances)
    return inst, uav


class _Flat(NamedTuple):
    """R subsets with K tasks in all, flattened in row order."""

    depot: npt.NDArray[Any]  # [R, 2]
    counts: npt.NDArray[np.int64]  # [R] tasks per subset
    tasks: npt.NDArray[Any]  # [K, 2]
    task_ids: npt.NDArray[Any]  # [K]
    prizes: npt.NDArray[Any]  # [K]
    max_distance: npt.NDArray[Any]  # [R]
    end: npt.NDArray[Any] | None  # [R, 2], or None when every route returns


def _flat_from_batch(batch: SubproblemBatch) -> _Flat:
    ids = batch.task_ids.detach().cpu().numpy()  # [R, n]
    coords = batch.coords.detach().cpu().numpy()  # [R, n+1, 2]
    prizes = batch.prizes.detach().cpu().numpy()  # [R, n+1]
    # Real slots are those with a task id. In the nslot layout the spare slots hold
    # copies of the last task (eq. 9) and must not be stored as tasks.
    real = ids >= 0
    # Boolean indexing walks rows in order, so each row's tasks stay contiguous
    # and in slot order: exactly the layout a list column wants.
    return _Flat(
        coords[:, 0],
        real.sum(axis=1).astype(np.int64),
        coords[:, 1:][real],
        ids[real],
        prizes[:, 1:][real],
        batch.max_length.detach().cpu().numpy(),
        None if batch.end is None else batch.end.detach().cpu().numpy(),
    )


def _flat_from_subproblems(subs: Sequence[Subproblem]) -> _Flat:
    for k, s in enumerate(subs):
        m = np.shape(s.tasks)[0] if np.ndim(s.tasks) == 2 else -1
        if (
            np.shape(s.depot) != (2,)
            or np.shape(s.tasks) != (m, 2)
            or np.shape(s.prizes) != (m,)
            or np.shape(s.task_ids) != (m,)
        ):
            raise ValueError(
                f"subset {k}: expected depot [2], tasks [m, 2], prizes [m], task_ids [m]; got "
                f"{np.shape(s.depot)}, {np.shape(s.tasks)}, {np.shape(s.prizes)}, "
                f"{np.shape(s.task_ids)}"
            )
    counts = np.array([np.shape(s.tasks)[0] for s in subs], dtype=np.int64)
    return _Flat(
        np.array([s.depot for s in subs], dtype=np.float64).reshape(len(subs), 2),
        counts,
        np.concatenate([np.asarray(s.tasks, np.float64).reshape(-1, 2) for s in subs])
        if subs
        else np.empty((0, 2)),
        np.concatenate([np.asarray(s.task_ids, np.int64) for s in subs])
        if subs
        else np.empty(0, np.int64),
        np.concatenate([np.asarray(s.prizes, np.float64) for s in subs]) if subs else np.empty(0),
        np.array([s.max_distance for s in subs], dtype=np.float64),
        np.array([s.depot if s.end is None else s.end for s in subs], np.float64).reshape(-1, 2)
        if any(s.end is not None for s in subs)
        else None,
    )


def _as_f32(name: str, a: npt.ArrayLike) -> npt.NDArray[np.float32]:
    out = np.ascontiguousarray(a, dtype=np.float32)
    # Checked after the cast: a float64 beyond float32's range becomes inf here.
    if not np.isfinite(out).all():
        raise ValueError(f"{name} must be finite (as float32)")
    return out


def _as_int(name: str, a: npt.ArrayLike, lo: int, hi: int, rows: int) -> npt.NDArray[np.int64]:
    out = np.asarray(a)
    if out.shape != (rows,):
        raise ValueError(f"{name} must have shape [{rows}], got {out.shape}")
    if out.size and not np.issubdtype(out.dtype, np.integer):
        raise ValueError(f"{name} must be integers, got {out.dtype}")
    out = out.astype(np.int64)
    if out.size and (out.min() < lo or out.max() > hi):
        raise ValueError(f"{name} must lie in [{lo}, {hi}]")
    return out


def subsets_to_table(
    subsets: Sequence[Subproblem] | SubproblemBatch,
    instance: npt.ArrayLike,
    uav: npt.ArrayLike,
) -> pa.Table:
    """Rows of :data:`SCHEMA` for R subsets.

    Args:
        subsets: R :class:`Subproblem` objects, or a padded :class:`SubproblemBatch`
            of R rows (either layout; slots with task id -1 are padding and dropped).
        instance: [R] instance index of each subset.
        uav: [R] UAV of each subset, in [0, 32767]. For the output of
            :func:`models.adapter.subproblems_from_allocation` use
            :func:`batch_indices`.

    Returns:
        A table with R rows; values stored as float32 (see the module docstring).
    """
    if isinstance(subsets, SubproblemBatch):
        depot, counts, tasks, ids, prizes, max_d, end = _flat_from_batch(subsets)
    else:
        depot, counts, tasks, ids, prizes, max_d, end = _flat_from_subproblems(subsets)
    rows = int(counts.shape[0])
    inst = _as_int("instance", instance, int(np.iinfo(np.int64).min), np.iinfo(np.int64).max, rows)
    uavs = _as_int("uav", uav, 0, int(_I16.max), rows)
    ids32 = _as_int("task_ids", ids, 0, int(_I32.max), int(ids.shape[0])).astype(np.int32)
    # int32 offsets: a list column of one shard never holds 2^31 tasks.
    offsets = pa.array(np.concatenate([[0], np.cumsum(counts)]).astype(np.int32))
    xy = pa.FixedSizeListArray.from_arrays(pa.array(_as_f32("tasks", tasks).reshape(-1)), 2)
    arrays = [
        pa.array(inst, pa.int64()),
        pa.array(uavs.astype(np.int16), pa.int16()),
        pa.FixedSizeListArray.from_arrays(pa.array(_as_f32("depot", depot).reshape(-1)), 2),
        pa.ListArray.from_arrays(offsets, xy),
        pa.ListArray.from_arrays(offsets, pa.array(ids32)),
        pa.ListArray.from_arrays(offsets, pa.array(_as_f32("prizes", prizes))),
        pa.array(_as_f32("max_distance", max_d), pa.float32()),
    ]
    if end is None:
        return pa.Table.from_arrays(arrays, schema=SCHEMA)
    arrays.append(pa.FixedSizeListArray.from_arrays(pa.array(_as_f32("end", end).reshape(-1)), 2))
    return pa.Table.from_arrays(arrays, schema=MISSION_SCHEMA)


def shard_table(subsets: SubproblemBatch, start: int, n_uavs: int) -> pa.Table:
    """The table of one rollout shard: ``subsets`` are the V subsets of each of its
    instances ``start, start + 1, ...``, instance-major (as
    :func:`models.adapter.subproblems_from_allocation` makes them)."""
    count = subsets.size // n_uavs
    instance, uav = batch_indices(count, n_uavs, start)
    subsets = subsets.to("cpu")
    flying = subsets.max_length > 0  # a mission's padded fleet: absent UAVs have range 0
    if not bool(flying.all()):
        rows = torch.nonzero(flying).squeeze(1)
        subsets, instance, uav = subsets.index(rows), instance[rows.numpy()], uav[rows.numpy()]
    return subsets_to_table(subsets, instance, uav)


def _check_schema(schema: pa.Schema, where: str) -> None:
    problems = []
    for f in _schema(schema.names):
        i = schema.get_field_index(f.name)
        if i < 0:
            problems.append(f"column {f.name!r} is missing")
        elif not schema.field(i).type.equals(f.type):
            problems.append(f"column {f.name!r} is {schema.field(i).type}, expected {f.type}")
    if problems:
        raise StorageError(f"{where}: not a subset table: " + "; ".join(problems))


def _values(arr: pa.Array | pa.ChunkedArray, name: str, where: str) -> pa.Array:
    """One contiguous array without nulls at any nesting level."""
    a = arr.combine_chunks() if isinstance(arr, pa.ChunkedArray) else arr
    level = a
    while True:
        if level.null_count:
            raise StorageError(f"{where}: column {name!r} has nulls")
        if isinstance(level, pa.ListArray | pa.FixedSizeListArray):
            level = level.flatten()
        else:
            return a


def table_to_subproblems(table: pa.Table, where: str = "subset table") -> list[Subproblem]:
    """The :class:`Subproblem` of every row, in row order.

    Arrays come back as float64 holding the stored float32 values (task_ids int64).
    ``instance`` and ``uav`` stay in the table: ``table["instance"].to_numpy()``.

    Raises:
        StorageError: the table does not have the subset schema, has nulls, or a row
            whose ``tasks``, ``task_ids`` and ``prizes`` differ in length.
    """
    _check_schema(table.schema, where)
    cols = {
        f.name: _values(table.column(f.name), f.name, where) for f in _schema(table.schema.names)
    }
    lens = pc.list_value_length(cols["tasks"]).to_numpy(zero_copy_only=False)
    for name in ("task_ids", "prizes"):
        other = pc.list_value_length(cols[name]).to_numpy(zero_copy_only=False)
        if not np.array_equal(lens, other):
            bad = int(np.flatnonzero(lens != other)[0])
            raise StorageError(f"{where}: row {bad} has {lens[bad]} tasks but {other[bad]} {name}")
    # flatten() honours slicing offsets, unlike .values; two levels for the xy pairs.
    tasks = cols["tasks"].flatten().flatten().to_numpy().astype(np.float64).reshape(-1, 2)
    ids = cols["task_ids"].flatten().to_numpy().astype(np.int64)
    prizes = cols["prizes"].flatten().to_numpy().astype(np.float64)
    depot = cols["depot"].flatten().to_numpy().astype(np.float64).reshape(-1, 2)
    max_d = cols["max_distance"].to_numpy().astype(np.float64)
    end = (
        cols["end"].flatten().to_numpy().astype(np.float64).reshape(-1, 2)
        if "end" in cols
        else None
    )
    cuts = np.cumsum(lens)[:-1]
    return (
        [
            Subproblem(
                depot=depot[k],
                tasks=t,
                prizes=p,
                max_distance=float(max_d[k]),
                task_ids=i,
                end=None if end is None else end[k],
            )
            for k, (t, p, i) in enumerate(
                zip(
                    np.split(tasks, cuts),
                    np.split(prizes, cuts),
                    np.split(ids, cuts),
                    strict=True,
                )
            )
        ]
        if table.num_rows
        else []
    )


def write_parquet(fs: pafs.FileSystem, path: str, table: pa.Table) -> None:
    """Write ``table`` (the subset schema) to ``path`` with page checksums; no rename."""
    _check_schema(table.schema, path)
    schema = _schema(table.schema.names)
    table = table.select(schema.names).cast(schema)
    with fs.open_output_stream(path) as out:
        pq.write_table(
            table,
            out,
            compression="zstd",
            write_page_checksum=True,
            # Only the index columns repeat; dictionary-encoding coordinates wastes time.
            use_dictionary=["instance", "uav"],
        )


def read_parquet(fs: pafs.FileSystem, path: str, *, verify_page_checksums: bool = True) -> pa.Table:
    """Read a subset file, verifying every page's CRC.

    Raises:
        SubsetCorruptError: a page checksum fails, the file is truncated or not ours.
    """
    table = read_format_file(
        fs, path, FORMAT, SubsetCorruptError, "subset", verify_page_checksums=verify_page_checksums
    )
    _check_schema(table.schema, path)
    return table


def read_format_file(
    fs: pafs.FileSystem,
    path: str,
    fmt: str,
    error: type[StorageError],
    what: str,
    *,
    verify_page_checksums: bool = True,
) -> pa.Table:
    """Read one of our Parquet files (``what``: "subset", "label"), verifying every
    page's CRC and its ``dldrl.format`` metadata ``fmt``.

    Raises:
        StorageError: there is no such file.
        error: a page checksum fails, the file is truncated or not a ``fmt`` file.
    """
    try:
        with fs.open_input_file(path) as f:
            table = pq.ParquetFile(f, page_checksum_verification=verify_page_checksums).read()
    except FileNotFoundError:
        raise StorageError(f"no {what} file at {path}") from None
    except (pa.ArrowException, OSError, ValueError) as exc:
        # CRC failures surface as OSError, a damaged footer as ArrowInvalid.
        raise error(f"{what} file {path} is corrupt: {exc}") from exc
    if (table.schema.metadata or {}).get(_FORMAT_KEY) != fmt.encode():
        raise error(f"{path}: not a {fmt} file")
    return table


def write_subsets(root: str | os.PathLike[str] | StoreRoot, name: str, table: pa.Table) -> str:
    """Write one subset file ``<root>/<name>`` atomically (temp name, rename); its path."""
    r = resolve_root(root)
    final = r.join(sfs.check_name(name, "subset file name"))
    r.fs.create_dir(r.path, recursive=True)
    tmp = sfs.temp_path(final)
    try:
        write_parquet(r.fs, tmp, table)
        sfs.move_into_place(r.fs, tmp, final)
    except BaseException:
        sfs.remove(r.fs, tmp)
        raise
    return final


def read_subsets(root: str | os.PathLike[str] | StoreRoot, name: str) -> pa.Table:
    """Read ``<root>/<name>`` with page-checksum verification."""
    r = resolve_root(root)
    return read_parquet(r.fs, r.join(sfs.check_name(name, "subset file name")))


@dataclass(frozen=True)
class SubsetShards(ShardFormat[pa.Table]):
    """Dataset shards that are each one Parquet file of subset rows.

    ``verify_page_checksums=False`` exists for tests and forensics only.
    """

    kind: ClassVar[str] = "subsets"
    suffix: ClassVar[str] = ".parquet"
    verify_page_checksums: bool = True

    def write(self, fs: pafs.FileSystem, path: str, data: pa.Table) -> int:
        write_parquet(fs, path, data)
        return int(data.num_rows)

    def read(self, fs: pafs.FileSystem, path: str) -> pa.Table:
        return read_parquet(fs, path, verify_page_checksums=self.verify_page_checksums)


SUBSETS = SubsetShards()
