"""Both ITS executors run the same steps (pipeline/its/runner.py): one micro config
through the single-process backend and through the Ray coordinator gives the same
lower-layer data, the same learning curve and the same final weights.

Equal to the bit: both run with one torch thread, and every random draw is seeded
from the config and the step (instances, allocations per shard, shuffles per
trainer), never from process state.
"""

from __future__ import annotations

import pytest
import ray
import torch
from testkit import TINY_MODEL

from models.configs import from_dict
from models.training.its_schedule import its_schedule
from pipeline.config import ITSRunConfig
from pipeline.its.coordinator import ITSController
from pipeline.its.local import run_its_local
from pipeline.its.shard_plan import dataset_id
from storage.checkpoints import load_checkpoint
from storage.datasets import DatasetReader
from storage.subset_store import SUBSETS

pytestmark = pytest.mark.distributed

MICRO = {
    "problem": {"n_tasks": 8, "n_uavs": 2},
    "upper_model": {"n_uavs": 2, **TINY_MODEL},
    "lower_model": {**TINY_MODEL},
    "upper": {"epoch_size": 48, "batch_size": 16, "val_size": 16, "baseline": {"eval_size": 32}},
    "lower": {"epoch_size": 40, "batch_size": 16, "val_size": 16, "baseline": {"eval_size": 32}},
    # Pretraining, two intensive datasets (sliced in 2) and two alternate epochs.
    "its": {"pretrain_epochs": 1, "epochs": 6, "intensive_epochs": 4, "continuous_epochs": 2},
    "threads": 1,
    "pipeline": {"rollout_workers": 1, "learner_cpus": 0.25, "shard_instances": 8},
}

#: Metrics that are functions of the data and weights (times and rates are not).
COMPARED = (
    "upper/objective",
    "upper/loss",
    "upper/val_greedy_objective",
    "lower/objective",
    "lower/loss",
    "baseline/upper_eval_objective",
    "rollout/instances",
)


def _weights(ckpt: dict) -> dict[str, torch.Tensor]:
    return {f"upper.{k}": v for k, v in ckpt["upper"].items()} | {
        f"lower.{k}": v for k, v in ckpt["lower"].items()
    }


@pytest.fixture(scope="module")
def both(tmp_path_factory, local_ray):
    cfg = from_dict(ITSRunConfig, MICRO, "micro")
    root = tmp_path_factory.mktemp("backends")
    local = run_its_local(cfg, root / "local.pt", progress=False)
    ctl = ITSController(cfg, str(root / "store"), "ray")
    ctl.run()
    ctl.export_model(str(root / "ray.pt"))
    ctl.shutdown()
    return cfg, local, ctl, root


def test_the_lower_data_is_the_same_shards(both):
    cfg, local, ctl, _ = both
    last = max(s.epoch for s in its_schedule(cfg.its) if s.kind == "generate_lower_data")
    reader = DatasetReader(ctl.data, dataset_id(last), SUBSETS)
    ray_shards = [table for _, table in reader.iter_shards()]
    assert len(ray_shards) == len(local.lower_shards) > 1
    for mine, theirs in zip(local.lower_shards, ray_shards, strict=True):
        assert mine.equals(theirs.select(mine.column_names))


def test_the_learning_curves_match_step_by_step(both):
    _, local, ctl, _ = both
    assert [r["kind"] for r in local.history] == [r["kind"] for r in ctl.progress.history]
    for a, b in zip(local.history, ctl.progress.history, strict=True):
        assert {k: a.get(k) for k in COMPARED} == {k: b.get(k) for k in COMPARED}, a["step"]


def test_the_final_weights_are_identical(both):
    _, _, _, root = both
    a = _weights(load_checkpoint(root / "local.pt"))
    b = _weights(load_checkpoint(root / "ray.pt"))
    assert a.keys() == b.keys()
    different = [k for k in a if not torch.equal(a[k], b[k])]
    assert not different, different
    assert ray.is_initialized()


def test_a_lower_only_run_is_the_same_on_both_backends(tmp_path, local_ray):
    its = {"pretrain_epochs": 1, "epochs": 2, "variant": "lower-only"}
    cfg = from_dict(ITSRunConfig, {**MICRO, "its": its}, "micro")
    local = run_its_local(cfg, tmp_path / "local.pt", progress=False)
    ctl = ITSController(cfg, str(tmp_path / "store"), "ray")
    try:
        ctl.run()
        ctl.export_model(str(tmp_path / "ray.pt"))
    finally:
        ctl.shutdown()
    kinds = [r["kind"] for r in ctl.progress.history]
    assert kinds == [r["kind"] for r in local.history]
    assert "train_upper" not in kinds
    assert kinds.count("train_lower") == 2
    for a, b in zip(local.history, ctl.progress.history, strict=True):
        assert {k: a.get(k) for k in COMPARED} == {k: b.get(k) for k in COMPARED}, a["step"]
    a = _weights(load_checkpoint(tmp_path / "local.pt"))
    b = _weights(load_checkpoint(tmp_path / "ray.pt"))
    assert [k for k in a if not torch.equal(a[k], b[k])] == []
