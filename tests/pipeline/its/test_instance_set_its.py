"""ITS on a stored instance set (``[problem] instances``): both executors train on its
rows, resume exactly, and refuse a bad or changed set before any training."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from testkit import TINY_MODEL

from models.configs import ConfigError, from_dict
from models.problem.generate import clustered_coords
from models.training.its_schedule import its_schedule
from pipeline.cli.main import main as dldrl
from pipeline.config import ITSRunConfig
from pipeline.its.local import run_its_local
from storage.checkpoints import load_checkpoint
from storage.instance_source import instance_set_record
from storage.instance_store import InstanceSetMeta, write_instances

REPO = Path(__file__).resolve().parents[3]
M, N = 120, 8
#: Clustered maps, each with its own D: what a converted file of real maps holds.
COORDS = clustered_coords(6, 0, M, N, 3, 0.05)
D = np.linspace(1.5, 2.5, M)

MICRO = {
    "threads": 1,
    "problem": {"n_tasks": N, "n_uavs": 2},
    "upper_model": {"n_uavs": 2, **TINY_MODEL},
    "lower_model": {**TINY_MODEL},
    "upper": {"epoch_size": 64, "batch_size": 32, "val_size": 16, "baseline": {"eval_size": 32}},
    "lower": {"epoch_size": 64, "batch_size": 32, "val_size": 16, "baseline": {"eval_size": 32}},
    # U1 G1 L1 R1 U2 G2 L2 R2: no pretraining, one intensive and one alternate epoch.
    "its": {"pretrain_epochs": 0, "epochs": 2, "intensive_epochs": 1, "continuous_epochs": 1},
    "pipeline": {"rollout_workers": 1, "learner_cpus": 0.25, "shard_instances": 16},
}


def write_maps(root: Path, coords: np.ndarray = COORDS) -> str:
    meta = InstanceSetMeta(n_tasks=N, count=M, max_distance=None, source="test maps")
    write_instances(root, "maps.zarr", coords, meta, max_distance=D, overwrite=True)
    return f"file://{root}/maps.zarr"


def micro(uri: str, **problem: object) -> ITSRunConfig:
    d = {**MICRO, "problem": {**MICRO["problem"], "instances": uri, **problem}}
    return from_dict(ITSRunConfig, d, "micro")


def test_a_local_run_trains_on_the_set_and_resumes_exactly(tmp_path: Path) -> None:
    uri = write_maps(tmp_path)
    cfg = micro(uri)
    full = run_its_local(cfg, tmp_path / "full.pt", progress=False)
    assert full.cursor == len(list(its_schedule(cfg.its)))
    # Epoch 2's shards hold stream positions 64..: rows 64..103, then wrapped 0..23.
    rows = np.concatenate([t.column("instance").to_numpy() for t in full.lower_shards])
    positions = np.unique(rows)
    assert positions[0] == 64
    assert np.array_equal(positions, np.arange(64, 64 + len(positions)))
    table = full.lower_shards[0]
    first = table.filter(table.column("instance").to_numpy() == 64)
    assert np.allclose(first.column("max_distance").to_numpy(), D[64])  # the map's own D
    assert load_checkpoint(tmp_path / "full.pt")["instance_set"] == instance_set_record(uri)

    part = tmp_path / "part.pt"
    assert run_its_local(cfg, part, max_steps=2, progress=False).cursor == 2
    resumed = run_its_local(None, part, resume=True, progress=False)
    assert resumed.cursor == full.cursor
    for key in ("upper", "lower"):
        a, b = load_checkpoint(tmp_path / "full.pt")[key], load_checkpoint(part)[key]
        for name in a:
            torch.testing.assert_close(a[name], b[name], rtol=0, atol=0, msg=f"{key}.{name}")
    assert [r["upper/val_greedy_objective"] for r in resumed.history if "upper/loss" in r] == [
        r["upper/val_greedy_objective"] for r in full.history if "upper/loss" in r
    ]


def test_a_resume_refuses_a_changed_set(tmp_path: Path) -> None:
    uri = write_maps(tmp_path)
    part = tmp_path / "part.pt"
    run_its_local(micro(uri), part, max_steps=1, progress=False)
    moved = COORDS.copy()
    moved[3, 2] = [0.5, 0.5]
    write_maps(tmp_path, moved)
    with pytest.raises(ConfigError, match="has changed since the run started"):
        run_its_local(None, part, resume=True, progress=False)
    assert load_checkpoint(part)["cursor"] == 1  # nothing trained on the other maps


@pytest.mark.parametrize(
    ("make", "problem", "message"),
    [
        (False, {}, "no instance set at"),
        (True, {"n_tasks": 9}, "N = 8 tasks, but \\[problem\\] n_tasks = 9"),
    ],
)
def test_a_bad_set_fails_before_any_training(
    tmp_path: Path, make: bool, problem: dict, message: str
) -> None:
    uri = write_maps(tmp_path) if make else f"file://{tmp_path}/none.zarr"
    with pytest.raises(ConfigError, match=message) as info:
        run_its_local(micro(uri, **problem), tmp_path / "r.pt", progress=False)
    assert "problem.instances" in str(info.value)
    assert not (tmp_path / "r.pt").exists()


def test_dldrl_its_instances_flag_sets_the_key(tmp_path: Path, capsys) -> None:
    write_maps(tmp_path)
    config = tmp_path / "micro.toml"
    config.write_text((REPO / "tests" / "data" / "its_micro.toml").read_text())
    out = tmp_path / "r.pt"
    argv = ["its", "--config", str(config), "--instances", str(tmp_path / "maps.zarr"),
            "--out", str(out), "--max-steps", "1", "--quiet"]  # fmt: skip
    assert dldrl(argv) == 0, capsys.readouterr().err
    stored = load_checkpoint(out)["run_config"]["problem"]["instances"]
    assert stored == f"file://{tmp_path}/maps.zarr"
    assert dldrl(["its", "--out", str(out), "--resume", "--instances", "x.zarr"]) == 2
    assert "--instances goes with --config" in capsys.readouterr().err


@pytest.mark.distributed
def test_run_its_rolls_shards_from_the_set_and_refuses_a_changed_one(tmp_path: Path) -> None:
    """pipeline/run_its.py on an embedded local Ray: the rollout worker reads the
    set's rows, the progress record keeps its sha256, and ``--resume`` after the set
    changed stops before Ray starts."""
    uri = write_maps(tmp_path)
    config = tmp_path / "maps.toml"
    text = (REPO / "tests" / "data" / "its_micro.toml").read_text()
    text = text.replace("n_tasks = 8\n", f'n_tasks = 8\ninstances = "{uri}"\n')
    text = text.replace("pretrain_epochs = 1", "pretrain_epochs = 0")
    config.write_text(text)
    store = tmp_path / "store"
    env = {**os.environ, "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0"}
    script = [sys.executable, str(REPO / "pipeline" / "run_its.py"), "--address", "local"]
    common = ["--store", str(store), "--tracking-uri", f"sqlite:///{tmp_path}/mlflow.db"]

    def run(*args: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run(
            [*script, *args, *common], env=env, capture_output=True, text=True, timeout=300
        )

    first = run("--config", str(config), "--run-id", "maps", "--max-steps", "3")
    assert first.returncode == 0, first.stderr[-3000:]
    progress = json.loads((store / "runs" / "maps" / "progress.json").read_text())
    assert progress["cursor"] == 3
    assert progress["instance_set"] == instance_set_record(uri)
    data = store / "runs" / "maps" / "data" / "lower-e00001"
    sidecars = [json.loads(p.read_text()) for p in sorted(data.glob("shard-*.parquet.json"))]
    ranges = [tuple(s["instance_range"]) for s in sidecars]
    assert ranges == [(0, 16), (16, 32), (32, 48), (48, 64)]  # epoch 1: positions 0..63

    moved = COORDS.copy()
    moved[0, 1] = [0.25, 0.75]
    write_maps(tmp_path, moved)
    again = run("--resume", "maps")
    assert again.returncode == 2, again.stderr[-3000:]
    assert "has changed since the run started" in again.stderr
    assert "Traceback" not in again.stderr
    assert "Ray" not in again.stdout  # refused before connecting
