"""Teacher label generation (pipeline/labels): the checker, resume by shard, both
executors, and the ``dldrl labels`` command."""

from __future__ import annotations

import pyarrow as pa
import pytest

from models.errors import InputError
from models.problem.checker import check_solution
from models.problem.instance import Instance
from models.upper.allocation_model import AllocationPolicy, UpperModelConfig
from pipeline.cli.main import main
from pipeline.labels.generate import LabelRun, generate_local, generate_ray
from pipeline.labels.teacher import (
    InstanceLabelShard,
    SubsetLabelShard,
    Teacher,
    label_dataset_id,
)
from storage.datasets import DatasetReader
from storage.label_store import (
    INSTANCE_LABELS,
    SUBSET_LABELS,
    table_to_instance_labels,
    table_to_subset_labels,
)
from storage.manifest import MANIFEST_FILE, SIDECAR_SUFFIX

#: Reproducible: PyVRP stops after 30 iterations, not at a time limit.
TEACHER = Teacher("pyvrp", iterations=30)
UPPER = UpperModelConfig(n_uavs=2, embed_dim=16, n_heads=2, n_layers=1, ff_hidden=32)


def _instance_run(root, count=24) -> LabelRun:
    build = InstanceLabelShard(TEACHER, seed=4, instances=count, per_shard=8, n_tasks=10, n_uavs=2)
    return LabelRun(
        str(root),
        label_dataset_id("instance-labels", build),
        INSTANCE_LABELS,
        build.shards,
        build,
        4,
    )


def _subset_run(root) -> LabelRun:
    import torch

    torch.manual_seed(0)
    weights = AllocationPolicy(UPPER).state_dict()
    build = SubsetLabelShard(TEACHER, UPPER, weights, seed=6, instances=12, per_shard=4, n_tasks=10)
    return LabelRun(
        str(root),
        label_dataset_id("subset-labels", build, "t"),
        SUBSET_LABELS,
        build.shards,
        build,
        6,
    )


def _tables(run: LabelRun) -> list[pa.Table]:
    return [t for _, t in DatasetReader(run.root, run.dataset_id, run.fmt).iter_shards()]


def test_every_label_is_a_solution_the_checker_accepts(tmp_path):
    run = _instance_run(tmp_path)
    manifest = generate_local(run, progress=None)
    assert manifest.total_rows == 24
    assert len(manifest.shards) == 3
    for table in _tables(run):
        rows = table_to_instance_labels(table)
        for k in range(len(rows.instance)):
            c = rows.coords[k]
            inst = Instance(c[0], c[1:], 2, 2.0)
            from models.problem.instance import Solution

            sol = Solution("", "pyvrp", rows.routes[k], float(rows.objective[k]), ())
            result = check_solution(inst, sol)
            assert not [e for e in result.errors if "length" not in e], result.errors
            assert result.objective == rows.objective[k]
            assert (rows.uav[k] >= 0).sum() == rows.objective[k]  # unit prizes


def test_a_stopped_generation_writes_only_its_missing_shards(tmp_path, capsys):
    import io

    run = _instance_run(tmp_path)
    generate_local(run, progress=None)
    before = _tables(run)
    # Lose shard 1 and the manifest, as a kill between shards would leave it.
    (tmp_path / run.dataset_id / MANIFEST_FILE).unlink()
    (tmp_path / run.dataset_id / f"shard-00001.parquet{SIDECAR_SUFFIX}").unlink()
    out = io.StringIO()
    generate_local(run, progress=out)
    assert out.getvalue().count("written") == 1
    assert "shard 1 written" in out.getvalue()
    after = _tables(run)
    for a, b in zip(before, after, strict=True):
        assert a.drop_columns(["teacher_s"]).equals(b.drop_columns(["teacher_s"]))


def test_subset_labels_route_each_uav_of_the_policys_allocation(tmp_path):
    run = _subset_run(tmp_path)
    generate_local(run, progress=None)
    subs = routes = 0
    for table in _tables(run):
        s, r = table_to_subset_labels(table)
        subs += len(s)
        routes += sum(1 for x in r if x)
        assert sorted(table.column("instance").to_pylist()) == table.column("instance").to_pylist()
    assert subs == 12 * 2
    assert routes > 0


@pytest.mark.distributed
def test_ray_label_workers_write_the_same_shards(tmp_path, local_ray):
    local_i, ray_i = _instance_run(tmp_path / "a"), _instance_run(tmp_path / "b")
    generate_local(local_i, progress=None)
    generate_ray(ray_i, 2, progress=None)
    for a, b in zip(_tables(local_i), _tables(ray_i), strict=True):
        # teacher_s is each machine's measured time; everything else is the seed's.
        assert a.drop_columns(["teacher_s"]).equals(b.drop_columns(["teacher_s"]))
    local_s, ray_s = _subset_run(tmp_path / "a"), _subset_run(tmp_path / "b")
    generate_local(local_s, progress=None)
    generate_ray(ray_s, 2, progress=None)
    assert [t.to_pylist() for t in _tables(local_s)] == [t.to_pylist() for t in _tables(ray_s)]


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"method": "nope"}, "unknown method"),
        ({"method": "dl-drl"}, "needs a model"),
        ({"time_limit": 0.0}, "time_limit"),
        ({"method": "ortools", "iterations": 5}, "iterations apply to method pyvrp"),
        ({"iterations": 0}, "iterations must be"),
    ],
)
def test_a_bad_teacher_is_refused_with_its_reason(kwargs, message):
    with pytest.raises(InputError, match=message):
        Teacher(**kwargs)


def test_the_labels_command_writes_then_resumes_a_store(tmp_path, capsys):
    args = [
        "labels",
        "--store",
        str(tmp_path),
        "--tasks",
        "8",
        "--uavs",
        "2",
        "--count",
        "6",
        "--shard-instances",
        "3",
        "--iterations",
        "20",
    ]
    assert main(args) == 0
    out = capsys.readouterr().out
    assert "6 instances in 2 shards complete" in out
    assert main(args) == 0  # a second run finds the dataset complete
    again = capsys.readouterr().out
    assert "written" not in again
    assert "6 instances in 2 shards complete" in again
    assert main([*args[:-2], "--teacher", "nope"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1
    assert "unknown method 'nope'" in err[0]


def test_our_own_model_refined_by_pyvrp_can_teach(tmp_path):
    """The teacher that lets the project improve itself: DL-DRL, then PyVRP warm-started
    from its solution; every label still passes the checker (checked in the builder)."""
    teacher = Teacher(
        "dl-drl", time_limit=None, model="checkpoints/dldrl-cont2-u4-n80.pt", refine_time=0.05
    )
    assert teacher.describe() == "dl-drl -> pyvrp 0.05 s"
    build = InstanceLabelShard(teacher, seed=2, instances=2, per_shard=2, n_tasks=12, n_uavs=4)
    rows = table_to_instance_labels(build(0))
    assert len(rows.routes) == 2
    assert all(len(r) == 4 for r in rows.routes)
    assert (rows.objective == (rows.uav >= 0).sum(1)).all()
