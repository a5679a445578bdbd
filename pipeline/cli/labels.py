"""``dldrl labels``: teacher labels of seeded training instances, into a label store.

Solves ``--count`` uniform instances of ``--seed`` (the training generator's) with
the teacher and writes them as instance-label shards (:mod:`storage.label_store`)
under ``--store``. The shards carry sha256 sidecars and a manifest; run the same
command again after a stop and only the missing shards are solved. With
``--workers K`` the shards are written by K Ray label workers (a running cluster
with ``--ray-address``, else an embedded one); without, in this process. An ITS
run's ``[imitate]`` phase with the same settings reads these labels instead of
solving again.
"""

from __future__ import annotations

import argparse
import sys
import time

from models.errors import InputError
from pipeline.cli.argtypes import int_at_least, positive_float
from pipeline.labels.generate import LabelRun, generate_local, generate_ray
from pipeline.labels.teacher import InstanceLabelShard, Teacher, label_dataset_id
from storage.label_store import INSTANCE_LABELS


def add_parser(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = subparsers.add_parser(
        "labels",
        help="solve training instances with a teacher and store them as labels",
        description="Solve seeded uniform training instances with a teacher (PyVRP by "
        "default) and write instance-label shards, resumable, under --store.",
    )
    p.add_argument("--store", required=True, help="label store directory (or filesystem URI)")
    p.add_argument("--tasks", type=int_at_least(1), required=True, metavar="N")
    p.add_argument("--uavs", type=int_at_least(1), required=True, metavar="V")
    p.add_argument("--count", type=int_at_least(1), required=True, metavar="K")
    p.add_argument("--seed", type=int_at_least(0), default=0)
    p.add_argument("--max-distance", type=positive_float, default=2.0, metavar="D")
    p.add_argument("--shard-instances", type=int_at_least(1), default=100, metavar="M")
    p.add_argument("--teacher", default="pyvrp", metavar="METHOD", help="any solve method")
    p.add_argument("--time-limit", type=positive_float, default=0.1, metavar="S")
    p.add_argument(
        "--iterations",
        type=int_at_least(1),
        metavar="I",
        help="PyVRP teacher: stop after I iterations (reproducible) instead of --time-limit",
    )
    p.add_argument(
        "--teacher-seed",
        type=int_at_least(0),
        default=0,
        help="the teacher's own random seed (PyVRP's)",
    )
    p.add_argument("--teacher-model", metavar="M", help="the model of a learned teacher")
    p.add_argument(
        "--refine-time",
        type=positive_float,
        metavar="S",
        help="warm-start PyVRP from the teacher's solution for S seconds",
    )
    p.add_argument(
        "--workers",
        type=int_at_least(0),
        default=0,
        metavar="K",
        help="Ray label workers (0: solve in this process)",
    )
    p.add_argument("--ray-address", default="auto", metavar="ADDR")


def run(args: argparse.Namespace) -> int:
    teacher = Teacher(
        method=args.teacher,
        time_limit=args.time_limit,
        model=args.teacher_model,
        refine_time=args.refine_time,
        seed=args.teacher_seed,
        iterations=args.iterations,
    )
    build = InstanceLabelShard(
        teacher,
        args.seed,
        args.count,
        args.shard_instances,
        args.tasks,
        args.uavs,
        args.max_distance,
    )
    dataset = label_dataset_id("instance-labels", build)
    run_ = LabelRun(args.store, dataset, INSTANCE_LABELS, build.shards, build, args.seed)
    print(
        f"labels: {args.count} instances (N={args.tasks}, V={args.uavs}, seed {args.seed}) "
        f"by {teacher.describe()} -> {args.store}/{dataset}",
        flush=True,
    )
    t0 = time.perf_counter()
    if args.workers:
        from pipeline.run_its import connect

        try:
            connect(args.ray_address)
        except ValueError as exc:
            raise InputError(f"--ray-address {args.ray_address!r}: {exc}") from None
        manifest = generate_ray(run_, args.workers, progress=sys.stdout)
    else:
        manifest = generate_local(run_, progress=sys.stdout)
    print(
        f"labels: {manifest.total_rows} instances in {len(manifest.shards)} shards complete "
        f"({time.perf_counter() - t0:.1f} s this run)",
        flush=True,
    )
    return 0
