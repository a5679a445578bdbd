"""``dldrl generate --out maps.zarr`` and ``dldrl convert``: the sets they write read
back exactly, and input they cannot store is refused naming the instance and field."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from testkit import run_ok

from models.problem.generate import clustered_coords, uniform_coords
from models.problem.io import load_instances
from models.problem.normalise import normalise
from pipeline.cli.main import main
from storage.instance_store import InstanceSetMeta, InstanceSetReader


def refused(argv: list[str], capsys: pytest.CaptureFixture[str], *needles: str) -> str:
    code = main(argv)
    err = capsys.readouterr().err
    assert code == 2, err
    assert "Traceback" not in err
    for needle in needles:
        assert needle in err, err
    return err


def test_generate_writes_a_clustered_zarr_set(tmp_path: Path, capsys) -> None:
    out = tmp_path / "maps.zarr"
    argv = ["generate", "--tasks", "9", "--count", "70", "--seed", "4", "--start", "5",
            "--distribution", "clustered", "--clusters", "3", "--spread", "0.02",
            "--max-distance", "1.5", "--out", str(out)]  # fmt: skip
    assert "70 clustered(clusters=3, spread=0.02) instances" in run_ok(argv, capsys)
    reader = InstanceSetReader.open(out)
    assert reader.meta == InstanceSetMeta(
        n_tasks=9,
        count=70,
        max_distance=1.5,
        seed=4,
        start=5,
        source="clustered(clusters=3, spread=0.02)",
    )
    coords, d = reader.rows(0, 70)
    assert np.array_equal(coords, clustered_coords(4, 5, 70, 9, 3, 0.02))
    assert np.array_equal(d, np.full(70, 1.5))
    # Uniform is the default, and the same instances as the JSON output.
    run_ok(["generate", "--tasks", "9", "--count", "4", "--seed", "4", "--out",
            str(tmp_path / "u.zarr")], capsys)  # fmt: skip
    assert np.array_equal(InstanceSetReader.open(tmp_path / "u.zarr").rows(0, 4)[0],
                          uniform_coords(4, 0, 4, 9))  # fmt: skip
    refused(argv, capsys, "already exists; pass --overwrite")
    run_ok([*argv, "--overwrite"], capsys)


def test_generate_refuses_flags_that_do_not_fit(tmp_path: Path, capsys) -> None:
    base = ["generate", "--tasks", "9", "--count", "3", "--seed", "4"]
    zarr = ["--out", str(tmp_path / "m.zarr")]
    refused([*base, "--uavs", "2", *zarr], capsys, "a Zarr instance set holds no V")
    refused([*base, "--out", str(tmp_path / "m.json")], capsys, "--uavs is needed")
    refused([*base, "--clusters", "4", *zarr], capsys, "go with --distribution clustered")
    refused([*base, "--spread", "0.1", *zarr], capsys, "go with --distribution clustered")
    clustered = [*base, "--distribution", "clustered"]
    refused([*clustered, "--clusters", "0", *zarr], capsys, "--clusters: must be >= 1")
    refused([*clustered, "--spread", "0", *zarr], capsys, "--spread: must be finite and > 0")
    refused([*clustered, "--spread", "nan", *zarr], capsys, "--spread: must be finite and > 0")
    refused([*base, "--distribution", "ring", *zarr], capsys, "invalid choice: 'ring'")
    assert list(tmp_path.iterdir()) == []
    # Clustered JSON: the same instances, named for their distribution.
    path = tmp_path / "c.jsonl"
    run_ok([*clustered, "--uavs", "2", "--out", str(path)], capsys)
    insts = load_instances(path)
    assert [i.name for i in insts] == ["u2-n9-c5-s4-0", "u2-n9-c5-s4-1", "u2-n9-c5-s4-2"]
    assert np.array_equal(insts[2].tasks, clustered_coords(4, 0, 3, 9, 5, 0.05)[2, 1:])


def _real_maps(path: Path) -> list[dict]:
    """Three maps in metres, of different extents and offsets."""
    rng = np.random.default_rng(0)
    maps = []
    for k, extent in enumerate((800.0, 5000.0, 12000.0)):
        pts = rng.random((6, 2)) * extent + 1000.0 * k
        maps.append({"name": f"field-{k}", "depot": pts[0].tolist(), "n_uavs": 3,
                     "tasks": pts[1:].tolist(), "max_distance": 4000.0})  # fmt: skip
    path.write_text("".join(json.dumps(m) + "\n" for m in maps))
    return maps


def test_convert_jsonl_to_zarr_gives_the_normalised_coordinates(tmp_path: Path, capsys) -> None:
    src = tmp_path / "fields.jsonl"
    _real_maps(src)
    out = tmp_path / "fields.zarr"
    said = run_ok(["convert", str(src), "--out", str(out)], capsys)
    assert "wrote 3 instances of N = 5" in said
    assert "n_uavs is not stored" in said
    reader = InstanceSetReader.open(out)
    assert reader.meta.per_instance_d  # the maps' extents differ, so do their D
    assert reader.meta.source == "fields.jsonl, normalised per instance"
    coords, d = reader.rows(0, 3)
    for k, inst in enumerate(load_instances(src)):
        norm, scale = normalise(inst)
        assert np.array_equal(coords[k, 0], norm.depot)
        assert np.array_equal(coords[k, 1:], norm.tasks)
        assert d[k] == pytest.approx(4000.0 * scale)
    assert coords.min() >= 0.0
    assert coords.max() <= 1.0
    # Maps of one extent keep one D: a format 1 set.
    same = tmp_path / "same.json"
    insts = [{"depot": [0, 0], "tasks": [[10, 0], [0, 10]], "n_uavs": 2, "max_distance": 30}] * 2
    same.write_text(json.dumps(insts))
    run_ok(["convert", str(same), "--out", str(tmp_path / "same.zarr")], capsys)
    assert InstanceSetReader.open(tmp_path / "same.zarr").meta.max_distance == pytest.approx(3.0)


@pytest.mark.parametrize(
    ("change", "needles"),
    [
        ({"tasks": [[1, 2], [3, 4]]}, ["instance 1 ('field-1')", "field 'tasks' has 2 tasks"]),
        ({"max_distance": 10.0}, ["instance 1 ('field-1')", "field 'max_distance' is 10"]),
        ({"prizes": [1, 1, 2, 1, 1]}, ["instance 1 ('field-1')", "field 'prizes'"]),
        ({"end_depot": [0, 0]}, ["instance 1 ('field-1')", "field 'end_depot'"]),
        ({"max_distance": [4000.0, 4000.0, 3000.0]}, ["instance 1", "per-UAV ranges"]),
    ],
)
def test_convert_refuses_instances_a_dense_set_cannot_hold(
    tmp_path: Path, capsys, change: dict, needles: list[str]
) -> None:
    src = tmp_path / "fields.jsonl"
    maps = _real_maps(src)
    maps[1].update(change)
    src.write_text("".join(json.dumps(m) + "\n" for m in maps))
    refused(["convert", str(src), "--out", str(tmp_path / "f.zarr")], capsys, str(src), *needles)
    assert not (tmp_path / "f.zarr").exists()


def test_convert_wants_a_zarr_out_and_an_input_file(tmp_path: Path, capsys) -> None:
    src = tmp_path / "fields.jsonl"
    _real_maps(src)
    refused(["convert", str(src), "--out", str(tmp_path / "f.json")], capsys, "must name a .zarr")
    refused(["convert", str(tmp_path / "none.jsonl"), "--out", str(tmp_path / "f.zarr")], capsys,
            "none.jsonl")  # fmt: skip
    run_ok(["convert", str(src), "--out", str(tmp_path / "f.zarr")], capsys)
    refused(["convert", str(src), "--out", str(tmp_path / "f.zarr")], capsys, "--overwrite")
