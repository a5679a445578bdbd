"""Figures of the Ray pipeline (docs/BENCHMARKS.md, issue 4).

    python -m benchmarks.pipeline_bench rollout   # shards/s with 1 and 2 rollout workers
    python -m benchmarks.pipeline_bench ratio     # lower data generation vs lower training
    python -m benchmarks.pipeline_bench tiny      # the tiny ITS job: wall time, peak memory

``rollout`` and ``ratio`` use U4-N80 with the CPU config's models
(``configs/its_u4_n80_cpu.toml``); every Ray process binds to 127.0.0.1.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")

ROOT = Path(__file__).resolve().parent.parent
CPU_CONFIG = ROOT / "configs" / "its_u4_n80_cpu.toml"


def _ray(num_cpus: int) -> None:
    import ray

    ray.init(
        address="local",
        num_cpus=num_cpus,
        include_dashboard=False,
        _node_ip_address="127.0.0.1",
        logging_level=logging.ERROR,
    )


def _generate(n_workers: int, n_instances: int, per_shard: int, store: str) -> float:
    """Seconds for ``n_workers`` RolloutWorkers to write ``n_instances`` (U4-N80)."""
    import ray
    import torch

    from models.configs import load_config
    from models.training.lower_data import plan_shards
    from models.upper.allocation_model import AllocationPolicy
    from pipeline.config import ITSRunConfig
    from workers.rollout_worker import RolloutWorker

    cfg = load_config(CPU_CONFIG, ITSRunConfig)
    torch.manual_seed(0)
    weights = ray.put(AllocationPolicy(cfg.upper_model).state_dict())
    workers = [
        RolloutWorker.remote(f"w{i}", cfg.upper_model, store)  # type: ignore[attr-defined]
        for i in range(n_workers)
    ]
    ray.get([w.set_weights.remote(1, weights) for w in workers], timeout=300)
    specs = plan_shards(7, n_instances, per_shard, cfg.problem.n_tasks)
    ds = f"bench-{n_workers}w-{time.time_ns()}"
    t0 = time.perf_counter()
    refs = [
        workers[i % n_workers].write_shard.remote(ds, len(specs), s) for i, s in enumerate(specs)
    ]
    ray.get(refs, timeout=3600)
    dt = time.perf_counter() - t0
    for w in workers:
        ray.kill(w)
    return dt


def rollout(n_instances: int = 2048, per_shard: int = 128) -> None:
    _ray(2)
    with tempfile.TemporaryDirectory() as tmp:
        _generate(1, per_shard, per_shard, tmp)  # warm-up: imports, first forward
        one = _generate(1, n_instances, per_shard, tmp)
        two = _generate(2, n_instances, per_shard, tmp)
    print(f"U4-N80, {n_instances} instances in shards of {per_shard} (1 thread per worker)")
    print(f"1 worker : {one:.1f} s, {n_instances / one:.0f} instances/s")
    print(f"2 workers: {two:.1f} s, {n_instances / two:.0f} instances/s")
    print(f"scaling 2 vs 1: {one / two:.2f}x")


def ratio() -> None:
    """One alternate-phase lower epoch of the CPU config: generate, then train on it."""
    import ray
    import torch

    from models.configs import load_config, to_dict
    from models.training.its_schedule import its_schedule
    from pipeline.config import ITSRunConfig
    from pipeline.its.shard_plan import shard_plan
    from workers.learner import Learner

    cfg = load_config(CPU_CONFIG, ITSRunConfig)
    cfg = dataclasses.replace(cfg, lower_init=str(ROOT / cfg.lower_init))
    step = next(s for s in its_schedule(cfg.its) if s.phase == "alternate")
    specs = shard_plan(cfg, step)
    count = sum(s.count for s in specs)
    _ray(2)
    with tempfile.TemporaryDirectory() as tmp:
        gen_s = _generate(1, count, cfg.pipeline.shard_instances, tmp)
        ds = next(p.name for p in Path(tmp).iterdir())
        torch.set_num_threads(2)
        learner = Learner.options(num_cpus=1).remote("lower", cfg.training, to_dict(cfg))  # type: ignore[attr-defined]
        ray.get(learner.setup.remote(), timeout=600)
        t0 = time.perf_counter()
        metrics = ray.get(
            learner.train_lower_shards.remote(tmp, ds, list(range(len(specs)))), timeout=3600
        )
        train_s = time.perf_counter() - t0
    print(
        f"alternate lower epoch of {CPU_CONFIG.name}: {count} instances -> "
        f"{int(metrics['lower/subsets'])} subsets in {len(specs)} shards"
    )
    print(f"generation (1 rollout worker, 1 thread): {gen_s:.1f} s")
    print(f"lower training (1 learner, {cfg.pipeline.learner_threads} threads): {train_s:.1f} s")
    print(f"generation / training: {gen_s / train_s:.2f}x")


def _tree_rss(root: int) -> int:
    """Resident bytes of ``root`` and all its descendants, from /proc."""
    parent: dict[int, int] = {}
    rss: dict[int, int] = {}
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            fields = (d / "stat").read_text().rsplit(")", 1)[1].split()
            parent[int(d.name)] = int(fields[1])
            rss[int(d.name)] = int(fields[21]) * os.sysconf("SC_PAGE_SIZE")
        except (OSError, IndexError, ValueError):
            continue
    tree, frontier = {root}, [root]
    while frontier:
        p = frontier.pop()
        kids = [c for c, pp in parent.items() if pp == p and c not in tree]
        tree.update(kids)
        frontier.extend(kids)
    return sum(rss.get(p, 0) for p in tree)


def tiny() -> None:
    """The tiny ITS job through run_its.py on an embedded Ray: wall time and the peak
    resident memory summed over the driver and every Ray process it started."""
    with tempfile.TemporaryDirectory() as tmp:
        env = {**os.environ, "DLDRL_HOME": tmp}
        cmd = [
            sys.executable,
            str(ROOT / "pipeline" / "run_its.py"),
            "--config",
            str(ROOT / "configs" / "its_u4_n20_tiny.toml"),
            "--store",
            f"{tmp}/store",
            "--tracking-uri",
            f"sqlite:///{tmp}/mlflow.db",
            "--address",
            "local",
        ]
        t0 = time.perf_counter()
        proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
        peak = 0
        while proc.poll() is None:
            peak = max(peak, _tree_rss(proc.pid))
            time.sleep(0.25)
        wall = time.perf_counter() - t0
        out = proc.stdout.read().decode() if proc.stdout else ""
    last = [line for line in out.splitlines() if "finished at step" in line]
    print(last[-1] if last else out[-2000:])
    print(
        f"wall time {wall:.1f} s (incl. Ray start and MLflow migration), "
        f"peak RSS of the process tree {peak / 2**20:.0f} MiB"
    )


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("what", choices=["rollout", "ratio", "tiny"])
    args = p.parse_args()
    {"rollout": rollout, "ratio": ratio, "tiny": tiny}[args.what]()


if __name__ == "__main__":
    main()
