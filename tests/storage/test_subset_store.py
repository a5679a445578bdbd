"""Parquet subset files: schema, round trips (float32), page checksums and bad input."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from models.adapter import subproblems_from_allocation
from models.lower.subproblems import Subproblem, pad_subproblems
from models.problem.generate import uniform_coords
from storage.filesystem import StorageError, resolve_root
from storage.subset_store import (
    SCHEMA,
    SubsetCorruptError,
    batch_indices,
    read_parquet,
    read_subsets,
    subsets_to_table,
    table_to_subproblems,
    write_subsets,
)

torch.set_num_threads(1)


def f32(a: np.ndarray) -> np.ndarray:
    """What float32 storage gives back: the float32 value, as float64."""
    return np.asarray(a, dtype=np.float32).astype(np.float64)


def make_subsets(seed: int, sizes: list[int]) -> list[Subproblem]:
    rng = np.random.default_rng(seed)
    return [
        Subproblem(
            depot=rng.random(2),
            tasks=rng.random((m, 2)),
            prizes=rng.random(m) + 0.5,
            max_distance=float(rng.uniform(1.0, 3.0)),
            task_ids=rng.permutation(50)[:m].astype(np.int64),
        )
        for m in sizes
    ]


def assert_same(back: list[Subproblem], subs: list[Subproblem]) -> None:
    assert len(back) == len(subs)
    for b, s in zip(back, subs, strict=True):
        assert b.tasks.dtype == b.depot.dtype == b.prizes.dtype == np.float64
        assert b.task_ids.dtype == np.int64
        assert b.tasks.shape == (len(s.task_ids), 2)
        assert np.array_equal(b.depot, f32(s.depot))
        assert np.array_equal(b.tasks, f32(s.tasks))
        assert np.array_equal(b.prizes, f32(s.prizes))
        assert np.array_equal(b.task_ids, s.task_ids)
        assert b.max_distance == float(np.float32(s.max_distance))
        # float32 storage is within float32 rounding of the float64 input.
        np.testing.assert_allclose(b.tasks, s.tasks, rtol=1e-7, atol=1e-7)


def test_round_trip_with_empty_and_single_task_subsets(tmp_path: Path) -> None:
    subs = make_subsets(0, [0, 1, 4, 0, 3])
    table = subsets_to_table(subs, instance=[5, 5, 5, 6, 6], uav=[0, 1, 2, 0, 1])
    write_subsets(tmp_path, "a.parquet", table)
    back_table = read_subsets(tmp_path, "a.parquet")
    assert back_table["instance"].to_pylist() == [5, 5, 5, 6, 6]
    assert back_table["uav"].to_pylist() == [0, 1, 2, 0, 1]
    assert back_table["tasks"].to_pylist()[0] == []
    assert back_table["task_ids"].to_pylist()[1] == [int(subs[1].task_ids[0])]
    assert_same(table_to_subproblems(back_table), subs)
    assert [p.name for p in tmp_path.iterdir()] == ["a.parquet"]


def test_parquet_schema_has_the_required_column_types(tmp_path: Path) -> None:
    path = write_subsets(tmp_path, "a.parquet", subsets_to_table(make_subsets(1, [2]), [0], [0]))
    arrow = pq.read_schema(path)
    expected = {
        "instance": pa.int64(),
        "uav": pa.int16(),
        "depot": pa.list_(pa.float32(), 2),
        "tasks": pa.list_(pa.list_(pa.float32(), 2)),
        "task_ids": pa.list_(pa.int32()),
        "prizes": pa.list_(pa.float32()),
        "max_distance": pa.float32(),
    }
    assert arrow.names == list(expected)
    for name, typ in expected.items():
        assert arrow.field(name).type.equals(typ), name
    assert arrow.metadata[b"dldrl.format"] == b"dldrl-subsets/1"
    pf = pq.ParquetFile(path)
    physical = {c.path: c.physical_type for c in pf.schema}
    assert physical["tasks.list.element.list.element"] == "FLOAT"
    assert physical["instance"] == "INT64"
    assert pf.metadata.row_group(0).column(0).compression == "ZSTD"


def test_round_trip_of_an_adapter_batch_in_both_layouts() -> None:
    b, n, v = 3, 6, 3
    coords = torch.from_numpy(uniform_coords(4, 0, b, n))
    prizes = torch.rand(b, n, generator=torch.Generator().manual_seed(0))
    # Instance 0 gives UAV 2 nothing; instance 2 gives UAV 0 a single task.
    uav = torch.tensor([[0, 1, 0, 1, 1, 0], [2, 2, 1, 0, 1, 2], [1, 2, 2, 1, 1, 0]])
    max_len = torch.tensor([2.0, 1.5, 3.0], dtype=torch.float64)
    inst, uavs = batch_indices(b, v, first_instance=100)
    assert inst.tolist() == [100, 100, 100, 101, 101, 101, 102, 102, 102]
    assert uavs.tolist() == [0, 1, 2] * 3
    compact = subproblems_from_allocation(coords, prizes, max_len, uav, v, layout="compact")
    nslot = subproblems_from_allocation(coords, prizes, max_len, uav, v, layout="nslot")
    table = subsets_to_table(compact, inst, uavs)
    # The nslot layout repeats tasks in its spare slots; none of that is stored.
    assert table.equals(subsets_to_table(nslot, inst, uavs))
    counts = [len(x) for x in table["task_ids"].to_pylist()]
    assert counts == [3, 3, 0, 1, 2, 3, 1, 3, 2]
    assert sum(counts) == b * n  # every task in exactly one subset
    # Padding the stored subsets again gives back the adapter's batch.
    again = pad_subproblems(table_to_subproblems(table), layout="compact")
    assert torch.equal(again.task_ids, compact.task_ids)
    assert torch.equal(again.choosable, compact.choosable)
    assert torch.equal(again.node_valid, compact.node_valid)
    torch.testing.assert_close(again.coords, compact.coords, rtol=0, atol=1e-7)
    torch.testing.assert_close(again.prizes, compact.prizes)
    torch.testing.assert_close(again.max_length, compact.max_length)


@settings(max_examples=40)
@given(
    sizes=st.lists(st.integers(0, 6), max_size=12),
    seed=st.integers(0, 2**16),
    start=st.integers(0, 12),
)
def test_property_round_trip_of_any_slice(sizes: list[int], seed: int, start: int) -> None:
    subs = make_subsets(seed, sizes)
    table = subsets_to_table(subs, np.arange(len(subs)), np.zeros(len(subs), dtype=np.int64))
    # A sliced table has non-zero list offsets: the reader must honour them.
    lo = min(start, len(subs))
    assert_same(table_to_subproblems(table.slice(lo)), subs[lo:])


def test_flipped_page_byte_fails_the_page_checksum(tmp_path: Path) -> None:
    path = write_subsets(
        tmp_path, "a.parquet", subsets_to_table(make_subsets(2, [5, 7]), [0, 0], [0, 1])
    )
    col = pq.ParquetFile(path).metadata.row_group(0).column(3)  # tasks
    # The last byte of a column chunk is inside the data of its last page (the page
    # header, which the CRC does not cover, comes first).
    pos = (col.dictionary_page_offset or col.data_page_offset) + col.total_compressed_size - 1
    data = bytearray(Path(path).read_bytes())
    data[pos] ^= 0x01
    Path(path).write_bytes(bytes(data))
    r = resolve_root(tmp_path)
    with pytest.raises(SubsetCorruptError, match="CRC") as info:
        read_subsets(tmp_path, "a.parquet")
    assert "a.parquet" in str(info.value)
    # Without verification the damage is read silently: the check is what catches it.
    silently = table_to_subproblems(read_parquet(r.fs, path, verify_page_checksums=False))
    assert not np.array_equal(silently[1].tasks, f32(make_subsets(2, [5, 7])[1].tasks))


def test_truncated_file_is_detected(tmp_path: Path) -> None:
    path = write_subsets(tmp_path, "a.parquet", subsets_to_table(make_subsets(3, [4]), [0], [0]))
    Path(path).write_bytes(Path(path).read_bytes()[:-20])
    with pytest.raises(SubsetCorruptError, match=r"a\.parquet"):
        read_subsets(tmp_path, "a.parquet")


def test_foreign_parquet_file_is_refused(tmp_path: Path) -> None:
    pq.write_table(pa.table({"x": [1, 2]}), tmp_path / "foreign.parquet")
    with pytest.raises(SubsetCorruptError, match="not a dldrl-subsets/1 file"):
        read_subsets(tmp_path, "foreign.parquet")


def test_bad_tables_are_refused() -> None:
    table = subsets_to_table(make_subsets(4, [2, 3]), [0, 0], [0, 1])
    with pytest.raises(StorageError, match="'prizes' is missing"):
        table_to_subproblems(table.drop_columns(["prizes"]))
    short = table.set_column(
        5,
        pa.field("prizes", pa.list_(pa.float32())),
        pa.array([[1.0, 1.0], [1.0]], pa.list_(pa.float32())),
    )
    with pytest.raises(StorageError, match="row 1 has 3 tasks but 1 prizes"):
        table_to_subproblems(short)
    nulls = table.set_column(0, SCHEMA.field("instance"), pa.array([0, None], pa.int64()))
    with pytest.raises(StorageError, match="'instance' has nulls"):
        table_to_subproblems(nulls)


def test_bad_subsets_are_refused() -> None:
    subs = make_subsets(5, [2, 1])
    with pytest.raises(ValueError, match=r"instance must have shape \[2\]"):
        subsets_to_table(subs, [0], [0, 1])
    with pytest.raises(ValueError, match="uav must lie in"):
        subsets_to_table(subs, [0, 0], [0, 40000])
    bad = Subproblem(subs[0].depot, subs[0].tasks, subs[0].prizes[:1], 2.0, subs[0].task_ids)
    with pytest.raises(ValueError, match="subset 0"):
        subsets_to_table([bad], [0], [0])
    nan = Subproblem(subs[0].depot, subs[0].tasks * np.nan, subs[0].prizes, 2.0, subs[0].task_ids)
    with pytest.raises(ValueError, match="tasks must be finite"):
        subsets_to_table([nan], [0], [0])


def test_empty_table_round_trips(tmp_path: Path) -> None:
    table = subsets_to_table([], [], [])
    assert table.num_rows == 0
    write_subsets(tmp_path, "e.parquet", table)
    assert table_to_subproblems(read_subsets(tmp_path, "e.parquet")) == []
