"""Sharded datasets: manifest written last, crash safety, resume, corruption, pickling."""

from __future__ import annotations

import hashlib
import json
import os
import pickle
import subprocess
import sys
import textwrap
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from models.problem.generate import uniform_coords
from storage.datasets import DatasetReader, DatasetWriter
from storage.filesystem import StorageError, resolve_root
from storage.instance_store import INSTANCES, InstanceSetMeta
from storage.manifest import (
    CorruptShard,
    DatasetIncompleteError,
    DatasetInfo,
    Manifest,
    ShardCorruptError,
    ShardRecord,
    load_manifest,
)
from storage.subset_store import SUBSETS, SubsetShards, subsets_to_table, table_to_subproblems

REPO = Path(__file__).resolve().parents[2]
PLANNED = 4


def shard_table(index: int) -> pa.Table:
    """A small deterministic subset table per shard (3 rows; one UAV has no tasks)."""
    rng = np.random.default_rng(index)
    from models.lower.subproblems import Subproblem

    subs = [
        Subproblem(rng.random(2), rng.random((m, 2)), np.ones(m), 2.0, np.arange(m))
        for m in (2, 0, 5)
    ]
    return subsets_to_table(subs, [index] * 3, [0, 1, 2])


def writer(root: object, **kw: object) -> DatasetWriter[pa.Table]:
    return DatasetWriter(root, "lower-e0", SUBSETS, PLANNED, **kw)  # type: ignore[arg-type]


def write(w: DatasetWriter[pa.Table], index: int) -> ShardRecord:
    return w.write_shard(
        index,
        shard_table(index),
        seed=9,
        instance_range=(10 * index, 10 * index + 1),
        policy_version=3,
    )


def complete_dataset(root: Path) -> Path:
    w = writer(root, worker_id="w0")
    for i in (2, 0, 3, 1):  # any order
        write(w, i)
    w.finalize()
    return root / "lower-e0"


def flip_byte(path: Path, pos: int) -> None:
    data = bytearray(path.read_bytes())
    data[pos] ^= 0x01
    path.write_bytes(bytes(data))


def test_write_finalize_read(tmp_path: Path) -> None:
    ds = complete_dataset(tmp_path)
    manifest = json.loads((ds / "manifest.json").read_text())
    assert manifest["complete"] is True
    assert manifest["dataset_id"] == "lower-e0"
    assert manifest["kind"] == "subsets"
    assert manifest["planned_shards"] == PLANNED
    assert manifest["format_version"] == 1
    assert manifest["total_rows"] == 3 * PLANNED
    assert [s["file"] for s in manifest["shards"]] == [f"shard-0000{i}.parquet" for i in range(4)]
    for i, s in enumerate(manifest["shards"]):
        data = (ds / s["file"]).read_bytes()
        assert s["sha256"] == hashlib.sha256(data).hexdigest()
        assert s["size_bytes"] == len(data)
        assert (s["rows"], s["seed"], s["policy_version"], s["worker_id"]) == (3, 9, 3, "w0")
        assert s["instance_range"] == [10 * i, 10 * i + 1]
    reader = DatasetReader(tmp_path, "lower-e0", SUBSETS)
    seen = []
    for rec, table in reader.iter_shards():
        seen.append(rec.index)
        assert table.equals(shard_table(rec.index))
    assert seen == [0, 1, 2, 3]
    assert reader.verify() == []
    assert reader.complete
    back = table_to_subproblems(reader.read_shard(2))
    assert [len(s.task_ids) for s in back] == [2, 0, 5]


def test_incomplete_dataset_is_refused_with_its_name(tmp_path: Path) -> None:
    w = writer(tmp_path)
    write(w, 0)
    write(w, 2)
    with pytest.raises(DatasetIncompleteError, match=r"'lower-e0'.*incomplete.*no manifest"):
        DatasetReader(tmp_path, "lower-e0", SUBSETS)
    with pytest.raises(DatasetIncompleteError, match=r"shards \[1, 3\] of 4"):
        w.finalize()
    assert load_manifest(tmp_path, "lower-e0") is None
    # Streaming: the finished shards are readable before the manifest exists.
    assert [r.index for r in w.completed_shards()] == [0, 2]
    partial = DatasetReader(tmp_path, "lower-e0", SUBSETS, allow_incomplete=True)
    assert not partial.complete
    assert [rec.index for rec, _ in partial.iter_shards()] == [0, 2]
    with pytest.raises(StorageError, match="no dataset 'other'"):
        DatasetReader(tmp_path, "other", SUBSETS)
    with pytest.raises(StorageError, match="holds 'subsets' shards, not 'instances'"):
        DatasetReader(tmp_path, "lower-e0", INSTANCES)


CRASH = textwrap.dedent(
    """
    import os, sys
    sys.path.insert(0, sys.argv[1])
    sys.path.insert(0, os.path.dirname(sys.argv[3]))
    from storage import filesystem as sfs
    from storage.datasets import DatasetWriter
    from storage.subset_store import SUBSETS
    from test_dataset_manifest import shard_table

    w = DatasetWriter(sys.argv[2], "lower-e0", SUBSETS, 4, worker_id="doomed")
    w.write_shard(0, shard_table(0))
    die = lambda *a, **k: os._exit(17)  # a kill: no cleanup, no finally blocks
    if sys.argv[4] == "before-rename":
        sfs.move_into_place = die
    else:
        sfs.atomic_write_bytes = die  # the sidecar write
    w.write_shard(1, shard_table(1))
    """
)


def crash_writer(root: Path, when: str) -> None:
    proc = subprocess.run(
        [sys.executable, "-c", CRASH, str(REPO), str(root), __file__, when],
        capture_output=True,
        text=True,
        timeout=120,
        env={**os.environ, "OMP_NUM_THREADS": "1"},
    )
    assert proc.returncode == 17, proc.stderr


@pytest.mark.parametrize("when", ["before-rename", "before-sidecar"])
def test_a_killed_writer_never_gets_its_shard_listed(tmp_path: Path, when: str) -> None:
    crash_writer(tmp_path, when)
    ds = tmp_path / "lower-e0"
    names = sorted(p.name for p in ds.iterdir())
    if when == "before-rename":
        # Only a hidden temp file: the shard name does not exist yet.
        assert "shard-00001.parquet" not in names
        assert any(n.startswith(".shard-00001.parquet.") and n.endswith(".tmp") for n in names)
    else:
        # The shard is fully written and in place, but it has no sidecar.
        assert "shard-00001.parquet" in names
        assert "shard-00001.parquet.json" not in names
    w = writer(tmp_path, worker_id="restarted")
    assert w.missing_shards() == [1, 2, 3]
    assert [r.index for r in w.completed_shards()] == [0]
    with pytest.raises(DatasetIncompleteError, match=r"\[1, 2, 3\]"):
        w.finalize()
    assert not (ds / "manifest.json").exists()
    for i in w.missing_shards():
        write(w, i)
    m = w.finalize()
    assert [s.index for s in m.shards] == [0, 1, 2, 3]
    assert [s.worker_id for s in m.shards] == ["doomed", "restarted", "restarted", "restarted"]
    assert DatasetReader(tmp_path, "lower-e0", SUBSETS).read_shard(1).equals(shard_table(1))


def test_two_writers_with_disjoint_shards_give_exactly_the_plan(tmp_path: Path) -> None:
    planned = 10
    owners = {"even": range(0, planned, 2), "odd": range(1, planned, 2)}

    def run(worker: str) -> list[int]:
        w = DatasetWriter(tmp_path, "ds", SUBSETS, planned, worker_id=worker)
        for i in reversed(owners[worker]):
            w.write_shard(i, shard_table(i), seed=i, policy_version=1)
        return w.missing_shards()

    with ThreadPoolExecutor(2) as pool:
        list(pool.map(run, owners))
    m = DatasetWriter(tmp_path, "ds", SUBSETS, planned, worker_id="coordinator").finalize()
    assert [s.index for s in m.shards] == list(range(planned))
    assert [s.worker_id for s in m.shards] == ["even", "odd"] * 5
    assert [s.seed for s in m.shards] == list(range(planned))
    files = sorted(p.name for p in (tmp_path / "ds").iterdir())
    expected = [f"shard-{i:05d}.parquet" for i in range(planned)]
    assert files == sorted(
        [*expected, *(f + ".json" for f in expected), "dataset.json", "manifest.json"]
    )
    reader = DatasetReader(tmp_path, "ds", SUBSETS)
    rows = pa.concat_tables(t for _, t in reader.iter_shards())
    assert rows["instance"].to_pylist() == [i for i in range(planned) for _ in range(3)]


def test_resume_writes_only_the_missing_shards(tmp_path: Path) -> None:
    first = writer(tmp_path, worker_id="first")
    done = {i: write(first, i) for i in (0, 2)}
    before = {
        i: (tmp_path / "lower-e0" / f"shard-0000{i}.parquet").stat().st_mtime_ns for i in done
    }
    resumed = writer(tmp_path, worker_id="second")
    todo = resumed.missing_shards()
    assert todo == [1, 3]
    for i in todo:
        write(resumed, i)
    m = resumed.finalize()
    for i, rec in done.items():
        assert m.shards[i] == rec  # the same record: not rewritten
        path = tmp_path / "lower-e0" / f"shard-0000{i}.parquet"
        assert path.stat().st_mtime_ns == before[i]
    assert [s.worker_id for s in m.shards] == ["first", "second", "first", "second"]


def test_flipped_byte_and_truncation_are_caught_by_sha256_and_size(tmp_path: Path) -> None:
    ds = complete_dataset(tmp_path)
    flip_byte(ds / "shard-00001.parquet", 200)
    truncated = ds / "shard-00003.parquet"
    truncated.write_bytes(truncated.read_bytes()[:-7])
    reader = DatasetReader(tmp_path, "lower-e0", SUBSETS)
    with pytest.raises(ShardCorruptError, match=r"'lower-e0': shard 1 .*sha256") as info:
        reader.read_shard(1)
    assert isinstance(info.value, ValueError)
    assert (info.value.dataset_id, info.value.index) == ("lower-e0", 1)
    assert info.value.file == "shard-00001.parquet"
    with pytest.raises(ShardCorruptError, match=r"shard 3 \(shard-00003.parquet\).*size"):
        reader.read_shard(3)
    problems = reader.verify()
    assert [p.index for p in problems] == [1, 3]
    assert "sha256" in problems[0].reason
    assert "size" in problems[1].reason
    assert reader.read_shard(0).equals(shard_table(0))  # the others stay readable
    with pytest.raises(ShardCorruptError):
        list(reader.iter_shards())


def test_without_the_sidecar_check_parquet_itself_catches_damage(tmp_path: Path) -> None:
    ds = complete_dataset(tmp_path)
    shard = ds / "shard-00001.parquet"
    col = pq.ParquetFile(shard).metadata.row_group(0).column(3)
    flip_byte(
        shard, (col.dictionary_page_offset or col.data_page_offset) + col.total_compressed_size - 1
    )
    truncated = ds / "shard-00002.parquet"
    truncated.write_bytes(truncated.read_bytes()[:-7])
    reader = DatasetReader(tmp_path, "lower-e0", SUBSETS, verify_checksums=False)
    with pytest.raises(ShardCorruptError, match=r"shard 1 .*CRC checksum"):
        reader.read_shard(1)
    with pytest.raises(ShardCorruptError, match=r"shard 2 .*magic bytes"):
        reader.read_shard(2)
    # ...and with page verification off too, the flipped byte would be read silently.
    lax = DatasetReader(
        tmp_path, "lower-e0", SubsetShards(verify_page_checksums=False), verify_checksums=False
    )
    assert not lax.read_shard(1).equals(shard_table(1))


def test_corrupt_shard_is_regenerated_after_invalidate(tmp_path: Path) -> None:
    ds = complete_dataset(tmp_path)
    flip_byte(ds / "shard-00002.parquet", 100)
    w = writer(tmp_path)
    with pytest.raises(StorageError, match="is complete"):
        write(w, 2)
    bad = [p.index for p in DatasetReader(tmp_path, "lower-e0", SUBSETS).verify()]
    w.invalidate(bad)
    # While it is being regenerated no reader may trust the dataset.
    with pytest.raises(DatasetIncompleteError, match="manifest is not complete"):
        DatasetReader(tmp_path, "lower-e0", SUBSETS)
    assert w.missing_shards() == [2]
    write(w, 2)
    w.finalize()
    reader = DatasetReader(tmp_path, "lower-e0", SUBSETS)
    assert reader.verify() == []
    assert reader.read_shard(2).equals(shard_table(2))


def test_finalize_refuses_a_shard_damaged_after_its_sidecar(tmp_path: Path) -> None:
    w = writer(tmp_path)
    for i in range(PLANNED):
        write(w, i)
    flip_byte(tmp_path / "lower-e0" / "shard-00000.parquet", 50)
    # The cheap check (sidecar + size) does not read the file; verify=True does.
    assert w.missing_shards() == []
    assert w.missing_shards(verify=True) == [0]
    with pytest.raises(ShardCorruptError, match=r"shard 0 .*sha256"):
        w.finalize()
    assert not (tmp_path / "lower-e0" / "manifest.json").exists()


def test_a_manifest_with_duplicates_or_gaps_is_refused(tmp_path: Path) -> None:
    ds = complete_dataset(tmp_path)
    m = json.loads((ds / "manifest.json").read_text())
    m["shards"][2] = m["shards"][1]
    (ds / "manifest.json").write_text(json.dumps(m))
    with pytest.raises(StorageError, match=r"once each.*\[0, 1, 1, 3\]"):
        DatasetReader(tmp_path, "lower-e0", SUBSETS)


def test_writers_must_agree_on_the_plan(tmp_path: Path) -> None:
    writer(tmp_path)
    with pytest.raises(StorageError, match="planned as kind 'subsets' with 4 shards"):
        DatasetWriter(tmp_path, "lower-e0", SUBSETS, 5)
    with pytest.raises(StorageError, match="planned as kind 'subsets'"):
        DatasetWriter(tmp_path, "lower-e0", INSTANCES, 4)
    with pytest.raises(ValueError, match=r"outside 0\.\.3"):
        writer(tmp_path).write_shard(4, shard_table(4))
    with pytest.raises(ValueError, match="planned_shards"):
        DatasetWriter(tmp_path, "x", SUBSETS, 0)


def test_instance_set_dataset_with_zarr_shards(tmp_path: Path) -> None:
    w = DatasetWriter(f"file://{tmp_path}", "val-n6", INSTANCES, 2, worker_id="gen")
    for i in (1, 0):
        coords = uniform_coords(5, 8 * i, 8, 6)
        meta = InstanceSetMeta(n_tasks=6, count=8, max_distance=2.0, seed=5, start=8 * i)
        w.write_shard(i, (coords, meta), seed=5, instance_range=(8 * i, 8 * i + 8))
    m = w.finalize()
    assert [s.rows for s in m.shards] == [8, 8]
    reader = DatasetReader(f"file://{tmp_path}", "val-n6", INSTANCES)
    got = np.concatenate([c for _, (c, _) in reader.iter_shards()])
    assert np.array_equal(got, uniform_coords(5, 0, 16, 6))
    # One byte of one Zarr chunk: the directory digest catches it, and without
    # that check the chunk's crc32c does.
    [chunk] = [
        p
        for p in (tmp_path / "val-n6" / "shard-00001.zarr" / "coords" / "c").rglob("*")
        if p.is_file()
    ]
    flip_byte(chunk, 5)
    with pytest.raises(ShardCorruptError, match=r"shard 1 .*sha256"):
        reader.read_shard(1)
    lax = DatasetReader(tmp_path, "val-n6", INSTANCES, verify_checksums=False)
    with pytest.raises(ShardCorruptError, match=r"shard 1 .*checksum"):
        lax.read_shard(1)


def test_dataset_on_a_mock_filesystem() -> None:
    root = resolve_root("mock:///bucket")
    w = DatasetWriter(root, "ds", SUBSETS, 2)
    w.write_shard(1, shard_table(1))
    w.write_shard(0, shard_table(0))
    w.finalize()
    tables = [t for _, t in DatasetReader(root, "ds", SUBSETS).iter_shards()]
    assert tables[0].equals(shard_table(0))
    assert tables[1].equals(shard_table(1))


def test_metadata_survives_pickle(tmp_path: Path) -> None:
    ds = complete_dataset(tmp_path)
    m = load_manifest(tmp_path, "lower-e0")
    assert m is not None
    for obj in (
        m,
        m.info,
        m.shards[0],
        CorruptShard(1, "shard-00001.parquet", "size"),
        SUBSETS,
        INSTANCES,
    ):
        assert pickle.loads(pickle.dumps(obj)) == obj
    assert isinstance(m, Manifest)
    assert isinstance(m.info, DatasetInfo)
    err = ShardCorruptError("lower-e0", 3, "shard-00003.parquet", "sha256 differs")
    back = pickle.loads(pickle.dumps(err))
    assert (
        str(back)
        == str(err)
        == "dataset 'lower-e0': shard 3 (shard-00003.parquet) is corrupt: sha256 differs"
    )
    assert (back.dataset_id, back.index, back.file, back.reason) == (
        "lower-e0",
        3,
        "shard-00003.parquet",
        "sha256 differs",
    )
    inc = pickle.loads(pickle.dumps(DatasetIncompleteError("dataset 'x' is incomplete")))
    assert str(inc) == "dataset 'x' is incomplete"
    # The manifest on disk and the one in memory agree field for field.
    assert Manifest.from_json(json.loads((ds / "manifest.json").read_text()), "m") == m
