"""Stored records are data, not paths (issue 37 §3), on real stores in tmp_path.

Whoever can write the shared store can write ``progress.json`` and the manifests. A
record naming a checkpoint outside its run, a field of the wrong type, a manifest
``file`` that climbs out of its dataset, or a name with a trailing newline is
refused with a :class:`StorageError` that names the field, and no file is loaded,
joined into a path or removed.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pytest

from models.configs import load_config
from models.lower.subproblems import Subproblem
from pipeline.config import ITSRunConfig
from storage.datasets import DatasetReader, DatasetWriter
from storage.filesystem import StorageError, check_name
from storage.manifest import load_manifest
from storage.progress import (
    RunProgress,
    checkpoint_name,
    checkpoint_path,
    load_progress,
    run_dir,
    save_progress,
)
from storage.subset_store import SUBSETS, subsets_to_table

REPO = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize("name", ["run1\n", "run1\r", "run1\n\n", "a/b", "..", ".x", "-x", "", 7])
def test_names_must_match_in_full(name: Any) -> None:
    with pytest.raises(StorageError, match="must be one path component"):
        check_name(name, "run id")


def test_good_names_pass() -> None:
    for name in ("run1", "a.b_c-d", "_x", "9"):
        assert check_name(name, "run id") == name
    with pytest.raises(StorageError):
        run_dir("/tmp/store", "run1\n")  # where run directories are made


# --- the progress record -------------------------------------------------------------


def _record(store: Path, **fields: Any) -> Path:
    """A real record of run ``r`` at cursor 3, then ``fields`` written over its JSON."""
    base = RunProgress(
        "r",
        {"problem": {}},
        cursor=3,
        total_steps=9,
        upper_checkpoint=checkpoint_name("upper", 3),
        lower_checkpoint=checkpoint_name("lower", 2),
        tracking_run_id="0123456789abcdef0123456789abcdef",
    )
    save_progress(str(store), base)
    path = store / "runs" / "r" / "progress.json"
    d = json.loads(path.read_text(encoding="utf-8"))
    path.write_text(json.dumps({**d, **fields}), encoding="utf-8")
    return path


def test_a_checkpoint_is_rebuilt_from_the_run_directory_and_its_step(tmp_path: Path) -> None:
    _record(tmp_path)
    progress = load_progress(str(tmp_path), "r")
    assert progress is not None
    directory = str(tmp_path / "runs" / "r")
    assert progress.upper_checkpoint == "checkpoints/upper-000003.pt"  # stored as a name
    assert progress.checkpoint("upper", directory) == f"{directory}/checkpoints/upper-000003.pt"
    assert progress.checkpoint("lower", directory) == checkpoint_path(directory, "lower", 2)
    # Records written before the names: this run's own absolute path is accepted.
    legacy = checkpoint_path(directory, "upper", 3)
    _record(tmp_path, upper_checkpoint=legacy)
    again = load_progress(str(tmp_path), "r")
    assert again is not None
    assert again.checkpoint("upper", directory) == legacy
    _record(tmp_path, upper_checkpoint="", lower_checkpoint="")
    fresh = load_progress(str(tmp_path), "r")
    assert fresh is not None
    assert fresh.checkpoint("upper", directory) == ""


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("upper_checkpoint", "/etc/passwd"),
        ("upper_checkpoint", "checkpoints/../../../victim/upper-000001.pt"),
        ("upper_checkpoint", "/elsewhere/runs/r/checkpoints/upper-000001.pt"),  # another store
        ("upper_checkpoint", "RUNS/other/checkpoints/upper-000001.pt"),  # another run
        ("upper_checkpoint", "checkpoints/lower-000001.pt"),  # the other layer's file
        ("upper_checkpoint", "checkpoints/upper-000004.pt"),  # beyond the cursor (3)
        ("upper_checkpoint", "checkpoints/upper-000000.pt"),
        ("upper_checkpoint", "checkpoints/upper-0000001.pt"),
        ("lower_checkpoint", "checkpoints/lower-000001.pt\n"),
        ("lower_checkpoint", "./checkpoints/lower-000001.pt"),
    ],
)
def test_any_other_checkpoint_value_is_refused(tmp_path: Path, field: str, value: str) -> None:
    value = value.replace("RUNS", str(tmp_path / "runs"))
    _record(tmp_path, **{field: value})
    with pytest.raises(StorageError) as info:
        load_progress(str(tmp_path), "r")
    message = str(info.value)
    assert f"progress field {field!r} is {value!r}, not checkpoints/" in message
    assert "no file is loaded or removed" in message


@pytest.mark.parametrize(
    ("field", "value", "says"),
    [
        ("run_id", "other", "the record is run 'other''s, not 'r''s"),
        ("run_id", 5, "progress field 'run_id' 5 must be one path component"),
        ("cursor", "3", "progress field 'cursor' must be an integer >= 0, got '3'"),
        ("cursor", -1, "progress field 'cursor' must be an integer >= 0, got -1"),
        ("cursor", True, "progress field 'cursor' must be an integer >= 0, got True"),
        ("total_steps", 2.0, "progress field 'total_steps' must be an integer >= 0"),
        ("upper_version", None, "progress field 'upper_version' must be an integer >= 0"),
        ("upper_checkpoint", 3, "progress field 'upper_checkpoint' must be a string"),
        ("tracking_run_id", "a b", "progress field 'tracking_run_id' must be an MLflow run id"),
        ("status", "done", "progress field 'status' must be one of running, finished"),
        ("wall_s", "1", "progress field 'wall_s' must be a finite number"),
        ("wall_s", float("nan"), "progress field 'wall_s' must be a finite number"),
        ("wall_s", -1.0, "progress field 'wall_s' must be a number >= 0"),
        ("config", [], "progress field 'config' must be a JSON object"),
        ("instance_set", "x", "progress field 'instance_set' must be a JSON object"),
        ("history", {}, "progress field 'history' must be a list of JSON objects"),
        ("history", [1], "progress field 'history' must be a list of JSON objects"),
        ("registered", [[]], "progress field 'registered' must be a list of JSON objects"),
        ("datasets", "lower-e0", "progress field 'datasets' must be a list of dataset ids"),
        ("datasets", ["../x"], "progress field 'datasets[0]' '../x' must be one path"),
        ("extra", 1, "bad progress record: "),
    ],
)
def test_every_field_is_type_checked(tmp_path: Path, field: str, value: Any, says: str) -> None:
    _record(tmp_path, **{field: value})
    with pytest.raises(StorageError) as info:
        load_progress(str(tmp_path), "r")
    assert says in str(info.value)


def test_a_deeply_nested_record_is_refused_not_recursed(tmp_path: Path) -> None:
    path = _record(tmp_path)
    path.write_text('{"history": ' + "[" * 100_000 + "]" * 100_000 + "}", encoding="utf-8")
    with pytest.raises(StorageError, match="JSON nested 100001 levels deep"):
        load_progress(str(tmp_path), "r")


def test_the_coordinator_refuses_a_hostile_record_and_removes_nothing(tmp_path: Path) -> None:
    """The record that used to make the coordinator os.remove any file it could reach."""
    from pipeline.its.coordinator import ITSController

    victim = tmp_path / "victim" / "upper-000001.pt"
    victim.parent.mkdir()
    victim.write_bytes(b"precious")
    store = tmp_path / "store"
    _record(store, upper_checkpoint=str(victim))
    config = load_config(REPO / "tests" / "data" / "its_micro.toml", ITSRunConfig)
    with pytest.raises(StorageError, match=r"progress field 'upper_checkpoint' is '/"):
        ITSController(config, str(store), "r")
    assert victim.read_bytes() == b"precious"


# --- dataset manifests -----------------------------------------------------------------


def _table(index: int) -> pa.Table:
    rng = np.random.default_rng(index)
    subs = [
        Subproblem(rng.random(2), rng.random((m, 2)), np.ones(m), 2.0, np.arange(m)) for m in (2, 3)
    ]
    return subsets_to_table(subs, [index] * 2, [0, 1])


def _dataset(root: Path) -> Path:
    w = DatasetWriter(str(root), "lower-e0", SUBSETS, 2, worker_id="w0")
    for i in range(2):
        w.write_shard(i, _table(i), seed=1, instance_range=(i, i + 1), policy_version=0)
    w.finalize()
    return root / "lower-e0" / "manifest.json"


def _tamper(path: Path, shard: dict[str, Any] | None = None, **fields: Any) -> None:
    d = json.loads(path.read_text(encoding="utf-8"))
    d.update(fields)
    if shard is not None:
        d["shards"][1].update(shard)
    path.write_text(json.dumps(d), encoding="utf-8")


def test_a_real_manifest_passes_its_checks(tmp_path: Path) -> None:
    _dataset(tmp_path)
    reader = DatasetReader(str(tmp_path), "lower-e0", SUBSETS)
    assert [r.file for r in reader.shards] == ["shard-00000.parquet", "shard-00001.parquet"]
    assert reader.verify() == []


@pytest.mark.parametrize(
    ("shard", "fields", "says"),
    [
        ({"file": "../../../etc/passwd"}, {}, "field 'file' is '../../../etc/passwd', not shard 1"),
        ({"file": "shard-00000.parquet"}, {}, "not shard 1's 'shard-00001.parquet'"),
        ({"file": "shard-00001.zarr"}, {}, "not shard 1's 'shard-00001.parquet'"),
        ({"file": "shard-00001.parquet/x"}, {}, "field 'file' is 'shard-00001.parquet/x'"),
        ({"index": True}, {}, "field 'index' has the wrong type (bool)"),
        ({"index": -1}, {}, "field 'index' must be >= 0, got -1"),
        ({"rows": -5}, {}, "field 'rows' must be >= 0, got -5"),
        ({"size_bytes": "9"}, {}, "field 'size_bytes' has the wrong type (str)"),
        ({"sha256": "00"}, {}, "field 'sha256' must be 64 lowercase hex digits"),
        ({"seed": 1.5}, {}, "field 'seed' has the wrong type (float)"),
        ({"instance_range": [3, 1]}, {}, "instance_range must be [start, stop]"),
        ({"policy_version": -1}, {}, "field 'policy_version' must be >= 0"),
        ({"worker_id": None}, {}, "field 'worker_id' has the wrong type (NoneType)"),
        ({"written_at": 0}, {}, "field 'written_at' has the wrong type (int)"),
        (None, {"dataset_id": "../x"}, "dataset_id '../x' must be one path component"),
        (None, {"dataset_id": "lower-e1"}, "the manifest is dataset 'lower-e1''s"),
        (None, {"planned_shards": 0}, "field 'planned_shards' must be >= 1, got 0"),
        (None, {"planned_shards": 1}, "below planned_shards = 1; it lists [0, 1]"),
        (None, {"total_rows": 99}, "field 'total_rows' is not the sum of the shards' rows"),
        (None, {"complete": "yes"}, "field 'complete' has the wrong type (str)"),
        (None, {"finalized_at": 1}, "field 'finalized_at' has the wrong type (int)"),
        (None, {"created_at": None}, "field 'created_at' has the wrong type (NoneType)"),
        (None, {"shards": "x"}, "field 'shards' has the wrong type (str)"),
    ],
)
def test_every_manifest_field_is_checked(
    tmp_path: Path, shard: dict[str, Any] | None, fields: dict[str, Any], says: str
) -> None:
    manifest = _dataset(tmp_path)
    _tamper(manifest, shard, **fields)
    with pytest.raises(StorageError) as info:
        DatasetReader(str(tmp_path), "lower-e0", SUBSETS)
    assert says in str(info.value)
    assert str(manifest) in str(info.value)


def test_without_a_format_the_file_is_still_one_plain_name(tmp_path: Path) -> None:
    manifest = _dataset(tmp_path)
    assert load_manifest(str(tmp_path), "lower-e0") is not None
    _tamper(manifest, {"file": "shard-00001.parquet/../../x"})
    with pytest.raises(StorageError, match=r"not shard 1's 'shard-00001\.<ext>'"):
        load_manifest(str(tmp_path), "lower-e0")


def test_a_sidecar_naming_another_file_is_a_missing_shard(tmp_path: Path) -> None:
    w = DatasetWriter(str(tmp_path), "lower-e0", SUBSETS, 2, worker_id="w0")
    w.write_shard(0, _table(0))
    side = tmp_path / "lower-e0" / "shard-00000.parquet.json"
    d = json.loads(side.read_text(encoding="utf-8"))
    side.write_text(json.dumps({**d, "file": "../../victim"}), encoding="utf-8")
    assert w.missing_shards() == [0, 1]
