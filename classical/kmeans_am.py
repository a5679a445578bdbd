"""``kmeans-am``: K-means clusters, each routed by the lower attention model alone.

The ablation of DL-DRL's upper layer: the allocation of tasks to UAVs comes from
K-means (:func:`classical.kmeans.cluster_tasks`) instead of the upper policy, and
the lower model routes each UAV's cluster exactly as in DL-DRL. The instance is
normalised as a whole (:func:`models.problem.normalise.normalise`, prizes divided
by the largest), the B*V cluster subproblems of a chunk of equal-size instances are
built by the layer adapter (:func:`models.adapter.subproblems_from_allocation`) and
decoded in one batched forward pass, greedily or best-of-K by sampling per cluster.
Routes map back to the instance's task ids; objective and lengths are the checker's.

Gradients: none; everything runs under ``torch.no_grad()``.

The time of an instance is its own K-means time plus an equal share of its
chunk's decoding time.
"""

from __future__ import annotations

import time
from collections.abc import Sequence

import numpy as np
import torch

from classical.common import make_solution
from classical.kmeans import cluster_tasks
from models.adapter import subproblems_from_allocation
from models.lower.attention_model import AttentionModel, routes_from_actions
from models.problem.batching import decode_plan, same_size_chunks
from models.problem.instance import Instance, Solution
from models.problem.normalise import normalise

METHOD = "kmeans-am"


def solve_kmeans_am(
    model: AttentionModel,
    instances: Sequence[Instance],
    decode: str = "greedy",
    samples: int = 1,
    batch_size: int = 256,
    generator: torch.Generator | None = None,
    seed: int = 0,
) -> list[Solution]:
    """Route the K-means clusters of every instance with the lower ``model``.

    Args:
        decode: ``greedy`` or ``sampling`` (best of ``samples`` routes per cluster).
        batch_size: cluster subproblems per forward pass (divided by ``samples``
            when sampling); a chunk holds ``batch_size // n_uavs`` instances.
        generator: torch generator for sampling.
        seed: K-means seed.
    """
    k, per_batch = decode_plan(decode, samples, batch_size)
    name = METHOD if k == 1 else f"{METHOD}-sampling{k}"
    model.eval()
    device = next(model.parameters()).device
    out: list[Solution | None] = [None] * len(instances)
    # Chunks of equal task count *and* UAV count, so one adapter call builds them.
    by_v: dict[int, list[int]] = {}
    for i, inst in enumerate(instances):
        by_v.setdefault(inst.n_uavs, []).append(i)
    for v, members in by_v.items():
        group = [instances[i] for i in members]
        for chunk in same_size_chunks(group, max(1, per_batch // v)):
            idx = [members[j] for j in chunk]
            labels, cluster_s = [], []
            for i in idx:
                t0 = time.perf_counter()
                labels.append(cluster_tasks(instances[i], seed))
                cluster_s.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            coords, prizes, lengths = [], [], []
            for i in idx:
                norm, _ = normalise(instances[i])
                coords.append(np.vstack([norm.depot[None], norm.tasks]))
                top = float(norm.prizes.max()) if norm.n_tasks else 1.0
                prizes.append(norm.prizes / (top if top > 0 else 1.0))
                lengths.append(norm.max_distance)
            subs = subproblems_from_allocation(
                torch.as_tensor(np.stack(coords)),
                torch.as_tensor(np.stack(prizes), dtype=torch.float32),
                torch.as_tensor(lengths, dtype=torch.float64),
                torch.as_tensor(np.stack(labels), dtype=torch.long),
                v,
            ).to(device)
            with torch.no_grad():
                roll = model(subs, "sample" if k > 1 else "greedy", k, generator).best()
            routes = routes_from_actions(roll.actions[:, 0], subs.task_ids)
            share = (time.perf_counter() - t0) / len(idx)
            for j, i in enumerate(idx):
                out[i] = make_solution(
                    instances[i], routes[j * v : (j + 1) * v], name, cluster_s[j] + share
                )
    return [s for s in out if s is not None]
