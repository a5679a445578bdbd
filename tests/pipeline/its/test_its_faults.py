"""The Ray ITS pipeline under faults, on real multi-node local clusters.

Each test builds a ``ray.cluster_utils.Cluster`` (several raylets on this machine,
all on 127.0.0.1), runs the coordinator's controller from the test process, and
kills real processes or nodes: a rollout worker in the middle of a dataset, the
node that holds the learners, and the whole run in the middle of a phase.
"""

from __future__ import annotations

import dataclasses
import os
import signal
from pathlib import Path

import pytest
import ray
import torch
from ray.cluster_utils import Cluster
from testkit import TINY_MODEL

from models import allocator
from models.configs import from_dict, to_dict
from models.training.its_schedule import its_schedule
from pipeline.config import ITSRunConfig
from pipeline.its.coordinator import ITSController
from pipeline.its.shard_plan import dataset_id, shard_plan
from storage.checkpoints import load_checkpoint
from storage.datasets import DatasetReader
from storage.manifest import load_manifest
from storage.progress import load_progress
from storage.subset_store import SUBSETS

pytestmark = pytest.mark.distributed

MICRO = {
    "problem": {"n_tasks": 8, "n_uavs": 2},
    "upper_model": {"n_uavs": 2, **TINY_MODEL},
    "lower_model": {**TINY_MODEL},
    "upper": {"epoch_size": 64, "batch_size": 32, "val_size": 16, "baseline": {"eval_size": 32}},
    "lower": {"epoch_size": 64, "batch_size": 32, "val_size": 16, "baseline": {"eval_size": 32}},
    "its": {"pretrain_epochs": 1, "epochs": 3, "intensive_epochs": 2, "continuous_epochs": 2},
    "threads": 1,
    "pipeline": {"rollout_workers": 2, "learner_cpus": 0.25, "shard_instances": 8},
}


def micro(**pipeline: object) -> ITSRunConfig:
    d = {**MICRO, "pipeline": {**MICRO["pipeline"], **pipeline}}  # type: ignore[dict-item]
    return from_dict(ITSRunConfig, d, "micro")


def _cluster(*nodes: dict) -> Cluster:
    cluster = Cluster(
        initialize_head=True,
        head_node_args={
            "num_cpus": nodes[0].get("num_cpus", 2),
            "node_ip_address": "127.0.0.1",
            "include_dashboard": False,
            **{k: v for k, v in nodes[0].items() if k != "num_cpus"},
        },
    )
    for extra in nodes[1:]:
        cluster.add_node(node_ip_address="127.0.0.1", **extra)
    ray.init(
        address=cluster.address,
        _node_ip_address="127.0.0.1",
        logging_level="ERROR",
        configure_logging=False,
    )
    cluster.wait_for_nodes()
    return cluster


@pytest.fixture
def cluster_factory():
    made: list[Cluster] = []

    def make(*nodes: dict) -> Cluster:
        c = _cluster(*nodes)
        made.append(c)
        return c

    yield make
    ray.shutdown()
    for c in made:
        c.shutdown()


def _model_state(path: str) -> dict[str, torch.Tensor]:
    ckpt = load_checkpoint(path)
    return {f"upper.{k}": v for k, v in ckpt["upper"].items()} | {
        f"lower.{k}": v for k, v in ckpt["lower"].items()
    }


def test_a_killed_rollout_worker_leaves_exactly_the_planned_shards(cluster_factory, tmp_path):
    cluster_factory({"num_cpus": 3})
    cfg = micro(rollout_workers=2, shard_instances=2)
    store = str(tmp_path / "store")
    ctl = ITSController(cfg, store, "kill-worker")
    for layer in ("upper", "lower"):
        ctl._start_learners(layer)
    ctl.workers = [ctl._start_worker(i) for i in range(2)]
    step = next(s for s in its_schedule(cfg.its) if s.kind == "generate_lower_data")
    ctl.generate_lower_data(step)  # dispatches shards to both workers, returns at once
    victim = ray.get(ctl.workers[0].pid.remote(), timeout=60)
    os.kill(victim, signal.SIGKILL)
    ctl._drain_generation()  # must replace the dead worker and rewrite its shard
    specs = shard_plan(cfg, step)
    assert ctl.data == f"{store}/runs/kill-worker/data"  # datasets live inside their run
    manifest = load_manifest(ctl.data, dataset_id(step.epoch))
    assert manifest is not None
    assert manifest.complete
    assert sorted(r.index for r in manifest.shards) == list(range(len(specs)))
    ranges = sorted(tuple(r.instance_range) for r in manifest.shards)
    assert ranges == [(s.start, s.start + s.count) for s in specs]  # no gaps, no overlaps
    reader = DatasetReader(ctl.data, dataset_id(step.epoch), SUBSETS)
    rows = sum(t.num_rows for _, t in reader.iter_shards())
    assert rows == cfg.upper.epoch_size * cfg.problem.n_uavs
    assert ctl.restarts["rollout"] >= 1
    assert {r.worker_id for r in manifest.shards} >= {"kill-worker-w0-r1"} or any(
        r.worker_id.endswith("-r1") for r in manifest.shards
    )


def test_losing_the_learner_node_restarts_the_learners_from_their_checkpoints(
    cluster_factory, tmp_path
):
    cluster = cluster_factory(
        {"num_cpus": 2},
        {"num_cpus": 1, "resources": {"learner": 1}},
    )
    cfg = micro(rollout_workers=1, learner_resource="learner")
    store = str(tmp_path / "store")
    ctl = ITSController(cfg, store, "kill-node")
    ctl.run(max_steps=3)
    learner_node = cluster.list_all_nodes()[1]
    placed = {p["node_id"] for ps in ctl.placements().values() for p in ps}
    assert placed == {learner_node.node_id}
    # This process has glibc's malloc, so the learners get jemalloc from their
    # runtime_env (models/allocator.py), as on a cluster from `ray start`.
    expected = "jemalloc" if allocator.preload_env_vars() else allocator.active()
    assert {p["allocator"] for ps in ctl.placements().values() for p in ps} == {expected}
    cluster.remove_node(learner_node)
    cluster.add_node(node_ip_address="127.0.0.1", num_cpus=1, resources={"learner": 1})
    progress = ctl.run()
    assert progress.status == "finished"
    assert progress.cursor == len(ctl.steps)
    assert ctl.restarts["upper"] + ctl.restarts["lower"] >= 1
    assert [r["step"] for r in progress.history] == list(range(len(ctl.steps)))


def test_a_run_stopped_mid_phase_resumes_to_the_same_model_without_regenerating(
    cluster_factory, tmp_path
):
    cluster_factory({"num_cpus": 3})
    cfg = micro()
    steps = list(its_schedule(cfg.its))
    # Stop after the first train_lower slice of the intensive phase: its dataset has
    # been generated (and used in part), the next slice is still to come.
    first_slice = next(s for s in steps if s.kind == "train_lower")
    stop_after = first_slice.index + 1

    full = ITSController(cfg, str(tmp_path / "a"), "run")
    full.run()
    full.export_model(str(tmp_path / "full.pt"))
    full.shutdown()

    store = str(tmp_path / "b")
    part = ITSController(cfg, store, "run")
    part.run(max_steps=stop_after)
    ds = dataset_id(first_slice.epoch)
    done = {
        r.index: (r.sha256, r.written_at)
        for r in DatasetReader(part.data, ds, SUBSETS, allow_incomplete=True).shards
    }
    assert done, "the stopped run had written shards"
    part.shutdown()  # the job dies: its actors go with it, mid-dataset

    resumed = ITSController(cfg, store, "run")
    assert resumed.progress.cursor == stop_after
    resumed.run()
    resumed.export_model(str(tmp_path / "resumed.pt"))
    after = {
        r.index: (r.sha256, r.written_at) for r in DatasetReader(resumed.data, ds, SUBSETS).shards
    }
    assert {i: after[i] for i in done} == done  # finished shards were not rewritten
    a, b = _model_state(str(tmp_path / "full.pt")), _model_state(str(tmp_path / "resumed.pt"))
    assert a.keys() == b.keys()
    assert all(torch.equal(a[k], b[k]) for k in a)
    pa, pb = load_progress(str(tmp_path / "a"), "run"), load_progress(store, "run")
    assert pa is not None
    assert pb is not None
    keys = ("upper/objective", "lower/objective")
    assert [[r.get(k) for k in keys] for r in pa.history] == [
        [r.get(k) for k in keys] for r in pb.history
    ]


def test_two_fake_gpus_place_two_data_parallel_lower_replicas(tmp_path):
    """num_gpus=1 per replica on a CPU box: Ray hands each its own GPU id, and the
    replicas train in lockstep through torch.distributed (gloo)."""
    ray.init(
        address="local",  # a new instance, never one found running
        num_cpus=2,
        num_gpus=2,
        include_dashboard=False,
        _node_ip_address="127.0.0.1",
        logging_level="ERROR",
        configure_logging=False,
    )
    try:
        from workers.learner import Learner

        cfg = dataclasses.replace(micro(), device="cpu")
        actors = [
            Learner.options(num_cpus=0.5, num_gpus=1).remote(
                "lower", cfg.training, to_dict(cfg), r, 2
            )
            for r in range(2)
        ]
        master = ray.get(actors[0].address.remote(), timeout=60)
        placed = ray.get([a.setup.remote(master) for a in actors], timeout=120)
        assert sorted(p["cuda_visible_devices"] for p in placed) == ["0", "1"]
        before = ray.get(actors[0].weights.remote(), timeout=60)
        ray.get([a.pretrain_lower.remote(0) for a in actors], timeout=300)
        w0, w1 = ray.get([a.weights.remote() for a in actors], timeout=60)
        # DDP keeps the parameters identical; batch-norm running statistics are each
        # replica's own (rank 0's are the ones checkpointed).
        params = [k for k in w0 if "running_" not in k and "num_batches" not in k]
        assert len(params) > 10
        assert all(torch.equal(w0[k], w1[k]) for k in params)
        assert any(not torch.equal(w0[k], before[k]) for k in w0)  # and they trained
    finally:
        ray.shutdown()


def test_progress_records_and_shard_specs_survive_pickling(tmp_path):
    import pickle

    cfg = micro()
    step = next(s for s in its_schedule(cfg.its) if s.kind == "generate_lower_data")
    specs = shard_plan(cfg, step)
    assert pickle.loads(pickle.dumps(cfg)) == cfg
    assert pickle.loads(pickle.dumps(specs)) == specs
    ctl_progress = ITSController(cfg, str(tmp_path), "p").progress
    assert pickle.loads(pickle.dumps(ctl_progress)) == ctl_progress
    assert Path(tmp_path).exists()


def test_two_runs_in_one_store_never_share_shards(cluster_factory, tmp_path):
    # A U2 and a U3 run with the same seed plan the very same shards (instances
    # and ranges) for their first lower dataset. Each must roll out its own: the
    # U3 run reusing the U2 run's finished shards would train its lower layer on
    # 2-UAV allocations.
    cluster_factory({"num_cpus": 3})
    store = str(tmp_path / "store")
    u3 = dataclasses.replace(
        micro(),
        problem=dataclasses.replace(micro().problem, n_uavs=3),
        upper_model=dataclasses.replace(micro().upper_model, n_uavs=3),
    )
    step = next(s for s in its_schedule(u3.its) if s.kind == "generate_lower_data")
    assert shard_plan(micro(), step) == shard_plan(u3, step)
    rows = {}
    for run, cfg in (("u2", micro()), ("u3", u3)):
        ctl = ITSController(cfg, store, run)
        ctl.run(max_steps=step.index + 1)
        ctl._drain_generation()
        reader = DatasetReader(ctl.data, dataset_id(step.epoch), SUBSETS)
        rows[run] = sum(t.num_rows for _, t in reader.iter_shards())
        ctl.shutdown()
    assert rows == {"u2": 64 * 2, "u3": 64 * 3}  # V subsets per instance, each its own


def test_finished_shards_of_another_plan_are_refused(tmp_path):
    from models.upper.allocation_model import AllocationPolicy
    from pipeline.its.coordinator import PipelineError, _check_kept_shards
    from storage.datasets import DatasetWriter
    from workers.rollout_worker import rollout_shard

    cfg = micro()
    step = next(s for s in its_schedule(cfg.its) if s.kind == "generate_lower_data")
    specs = shard_plan(cfg, step)
    foreign = dataclasses.replace(specs[0], seed=specs[0].seed + 1)
    table = rollout_shard(AllocationPolicy(cfg.upper_model).eval(), foreign, cfg.layout)
    writer = DatasetWriter(str(tmp_path), dataset_id(step.epoch), SUBSETS, len(specs))
    writer.write_shard(
        0, table, seed=foreign.seed, instance_range=(foreign.start, foreign.start + foreign.count)
    )
    with pytest.raises(PipelineError, match=r"shard 0 holds instances .* belongs to another run"):
        _check_kept_shards(writer, specs)
    _check_kept_shards(
        DatasetWriter(str(tmp_path / "other"), dataset_id(step.epoch), SUBSETS, len(specs)),
        specs,
    )  # nothing written yet: nothing to refuse
