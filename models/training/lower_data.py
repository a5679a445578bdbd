"""Lower-layer training data from upper-layer rollouts, one shard at a time.

A shard is the V UAV subsets of every instance in ``[start, start + count)`` of a
seed: the instances are drawn with :func:`models.problem.generate.uniform_coords`
(so any split into shards gives the same instances), the upper policy allocates
them, and :func:`models.adapter.subproblems_from_allocation` cuts the subsets.
Pure: the rollout worker (:mod:`workers.rollout_worker`) turns them into a Parquet
shard.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from models.adapter import subproblems_from_allocation
from models.dldrl import uniform_instance_batch
from models.lower.subproblems import Layout, SubproblemBatch
from models.problem.generate import uniform_coords
from models.seeding import derive_seed
from models.upper.allocation_model import AllocationPolicy

#: Stream key of the allocation sampler of a shard (apart from instance seeds).
ALLOCATION_STREAM = 21


@dataclass(frozen=True)
class ShardSpec:
    """Which instances a shard holds and how they are allocated."""

    index: int
    seed: int
    start: int
    count: int
    n_tasks: int
    max_distance: float = 2.0
    decode: str = "sample"

    def __post_init__(self) -> None:
        if self.index < 0 or self.seed < 0 or self.start < 0 or self.count < 1:
            raise ValueError(f"shard spec: bad index/seed/start/count in {self}")
        if self.decode not in ("sample", "greedy"):
            raise ValueError("shard spec: decode must be 'sample' or 'greedy'")


def plan_shards(
    seed: int,
    n_instances: int,
    per_shard: int,
    n_tasks: int,
    max_distance: float = 2.0,
    decode: str = "sample",
) -> list[ShardSpec]:
    """Split ``n_instances`` of ``seed`` into consecutive shards of ``per_shard``."""
    if per_shard < 1 or n_instances < 1:
        raise ValueError("plan_shards: n_instances and per_shard must be >= 1")
    return [
        ShardSpec(
            k, seed, start, min(per_shard, n_instances - start), n_tasks, max_distance, decode
        )
        for k, start in enumerate(range(0, n_instances, per_shard))
    ]


def rollout_subsets(
    upper: AllocationPolicy, spec: ShardSpec, layout: Layout = "compact"
) -> SubproblemBatch:
    """The V*count subsets of one shard, instance-major; the same spec and weights
    give the same subsets on any worker (the sampler is seeded from the spec, never
    from worker state)."""
    coords = uniform_coords(spec.seed, spec.start, spec.count, spec.n_tasks)
    device = next(upper.parameters()).device
    batch = uniform_instance_batch(coords, spec.max_distance).to(device)
    gen = torch.Generator(device=device)
    gen.manual_seed(derive_seed(spec.seed, ALLOCATION_STREAM, spec.index))
    was_training = upper.training
    upper.eval()
    with torch.no_grad():
        alloc = upper(batch.coords, spec.decode, 1, gen)
    upper.train(was_training)
    return subproblems_from_allocation(
        batch.coords, batch.prizes, batch.max_length, alloc.uav[:, 0], upper.n_uavs, layout
    )
