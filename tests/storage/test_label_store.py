"""Label shards in Parquet (storage/label_store.py): round trips, checks, corruption."""

from __future__ import annotations

import numpy as np
import pyarrow as pa
import pytest

from models.lower.subproblems import Subproblem
from models.problem.generate import uniform_coords
from storage.datasets import DatasetReader, DatasetWriter
from storage.label_store import (
    INSTANCE_LABELS,
    SUBSET_LABELS,
    LabelCorruptError,
    instance_label_table,
    read_lower_labels,
    read_upper_labels,
    subset_label_table,
    table_to_instance_labels,
    table_to_subset_labels,
)
from storage.manifest import ShardCorruptError
from storage.subset_store import SCHEMA, subsets_to_table

COORDS = uniform_coords(1, 0, 2, 5)  # 2 instances of 5 tasks
ROUTES = [[[3, 0], [4]], [[], [1, 2, 0]]]


def _table() -> pa.Table:
    return instance_label_table([10, 11], COORDS, [2.0, 2.0], ROUTES, [3.0, 3.0], [0.1, 0.2])


def test_instance_labels_round_trip_with_float64_coordinates():
    rows = table_to_instance_labels(_table())
    assert rows.instance.tolist() == [10, 11]
    np.testing.assert_array_equal(rows.coords, COORDS)  # bit for bit: float64 kept
    assert rows.uav.tolist() == [[0, -1, -1, 0, 1], [1, 1, 1, -1, -1]]
    assert rows.routes == (((3, 0), (4,)), ((), (1, 2, 0)))
    assert rows.n_uavs.tolist() == [2, 2]


def test_a_task_in_two_routes_is_refused():
    with pytest.raises(ValueError, match="in two routes"):
        instance_label_table([0], COORDS[:1], [2.0], [[[1], [1]]], [2.0], [0.1])


def _subset_table() -> pa.Table:
    subs = [
        Subproblem(COORDS[0, 0], COORDS[0, 1:4], np.ones(3, np.float32), 2.0, np.array([2, 5, 7])),
        Subproblem(COORDS[1, 0], COORDS[1, 1:2], np.ones(1, np.float32), 2.0, np.array([1])),
    ]
    return subsets_to_table(subs, [0, 0], [0, 1])


def test_subset_labels_round_trip_and_a_route_must_stay_in_its_subset():
    table = subset_label_table(_subset_table(), [[7, 2], []])
    subs, routes = table_to_subset_labels(table)
    assert routes == [(7, 2), ()]
    assert [s.task_ids.tolist() for s in subs] == [[2, 5, 7], [1]]
    with pytest.raises(LabelCorruptError, match="leaves its subset"):
        table_to_subset_labels(subset_label_table(_subset_table(), [[9], []]))


def test_label_datasets_are_read_whole_and_a_flipped_byte_is_caught(tmp_path):
    w = DatasetWriter(tmp_path, "up", INSTANCE_LABELS, 2)
    w.write_shard(0, _table().slice(0, 1))
    w.write_shard(1, _table().slice(1, 1))
    w.finalize()
    labels = read_upper_labels(str(tmp_path), "up")
    assert labels.uav.tolist() == [[0, -1, -1, 0, 1], [1, 1, 1, -1, -1]]
    shard = tmp_path / "up" / "shard-00001.parquet"
    data = bytearray(shard.read_bytes())
    data[len(data) // 3] ^= 0xFF
    shard.write_bytes(bytes(data))
    with pytest.raises(ShardCorruptError):
        read_upper_labels(str(tmp_path), "up")


def test_a_subset_dataset_is_not_read_as_instance_labels(tmp_path):
    w = DatasetWriter(tmp_path, "low", SUBSET_LABELS, 1)
    w.write_shard(0, subset_label_table(_subset_table(), [[5], [1]]))
    w.finalize()
    assert len(read_lower_labels(str(tmp_path), "low")) == 2
    with pytest.raises(Exception, match="holds 'subset-labels' shards"):
        DatasetReader(tmp_path, "low", INSTANCE_LABELS)
    with pytest.raises(LabelCorruptError, match="no route column"):
        table_to_subset_labels(pa.Table.from_pylist([], schema=SCHEMA))
