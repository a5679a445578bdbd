"""ITS on missions with the V-agnostic model: both executors, resume, and the config's
refusals."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pyarrow.parquet as pq
import pytest
import torch
from testkit import TINY_MODEL

from models.configs import from_dict
from models.problem.checker import check_all
from models.problem.missions import MissionSpec, mission_instances
from models.training.its_schedule import its_schedule
from models.upper.fleet_model import FleetAllocationPolicy
from pipeline.config import ITSRunConfig
from pipeline.its.local import load_dldrl_models, run_its_local
from pipeline.solvers import SolveOptions, solve
from storage.checkpoints import load_checkpoint

REPO = Path(__file__).resolve().parents[3]
MICRO = {
    "threads": 1,
    "problem": {"n_tasks": 8, "n_uavs": 3, "mission": {"fleet": [2, 3], "ranges": [0.8, 2.0]}},
    "upper_model": {"kind": "fleet", "n_uavs": 3, **TINY_MODEL},
    "lower_model": {"mission": True, **TINY_MODEL},
    "upper": {"epoch_size": 64, "batch_size": 32, "val_size": 16, "baseline": {"eval_size": 32}},
    "lower": {"epoch_size": 64, "batch_size": 32, "val_size": 16,
              "baseline": {"kind": "shared", "samples": 4}},
    "its": {"pretrain_epochs": 1, "epochs": 2, "intensive_epochs": 1, "continuous_epochs": 1},
    "pipeline": {"rollout_workers": 1, "learner_cpus": 0.25, "shard_instances": 16},
}  # fmt: skip


def test_a_local_mission_run_trains_resumes_exactly_and_solves_any_fleet(tmp_path: Path) -> None:
    cfg = from_dict(ITSRunConfig, MICRO, "micro")
    full = run_its_local(cfg, tmp_path / "full.pt", progress=False)
    assert full.cursor == len(list(its_schedule(cfg.its)))
    part = tmp_path / "part.pt"
    run_its_local(cfg, part, max_steps=3, progress=False)
    resumed = run_its_local(None, part, resume=True, progress=False)
    for name in ("upper", "lower"):
        a, b = load_checkpoint(tmp_path / "full.pt")[name], load_checkpoint(part)[name]
        assert all(torch.equal(a[k], b[k]) for k in a), name
    assert resumed.cursor == full.cursor
    upper, _, _ = load_dldrl_models(part)
    assert isinstance(upper, FleetAllocationPolicy)
    for v in (2, 3, 5):
        insts = [i for i in mission_instances(8, 30, v, MissionSpec(fleet=(v, v))) if i.n_uavs == v]
        sols = solve(insts[:4], SolveOptions("dl-drl", model=str(part)))
        assert all(r.feasible for r in check_all(insts[:4], sols))


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (
            {"upper_model": {"n_uavs": 3, **TINY_MODEL}},
            "upper_model.kind = 'fleet' trains on missions",
        ),
        ({"lower_model": TINY_MODEL}, "needs lower_model.mission = true"),
        ({"problem": {"n_tasks": 8, "n_uavs": 4, "mission": {"fleet": [2, 3]}}}, "largest fleet"),
    ],
)
def test_a_mission_config_refuses_what_cannot_train(change: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        from_dict(ITSRunConfig, {**MICRO, **change}, "micro")


def test_run_its_rolls_mission_shards_with_end_depots(tmp_path: Path) -> None:
    config = tmp_path / "mission.toml"
    config.write_text((REPO / "configs" / "its_top_n20_tiny.toml").read_text())
    store = tmp_path / "store"
    env = {**os.environ, "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0"}
    cmd = [sys.executable, str(REPO / "pipeline" / "run_its.py"), "--address", "local",
           "--config", str(config), "--run-id", "top", "--max-steps", "8",
           "--store", str(store), "--tracking-uri", f"sqlite:///{tmp_path}/mlflow.db"]  # fmt: skip
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    progress = json.loads((store / "runs" / "top" / "progress.json").read_text())
    assert progress["cursor"] == 8
    shards = sorted((store / "runs" / "top" / "data").glob("lower-e*/shard-*.parquet"))
    assert shards
    table = pq.read_table(shards[0])
    assert "end" in table.column_names
    ranges = table["max_distance"].to_pylist()
    assert min(ranges) > 0  # no rows for the absent UAVs of a padded fleet
    assert table.num_rows < 4 * len(set(table["instance"].to_pylist()))  # fleets of 2..4
