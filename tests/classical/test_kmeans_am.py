"""K-means + attention model: clusters routed by the lower model, mapped back to ids."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from classical.kmeans import cluster_tasks, clusters
from classical.kmeans_am import solve_kmeans_am
from models.lower.attention_model import AttentionModel, LowerModelConfig
from models.problem.checker import check_all
from models.problem.instance import Instance


@pytest.fixture(scope="module")
def model():
    torch.manual_seed(1)
    return AttentionModel(LowerModelConfig(embed_dim=16, n_heads=2, n_layers=1, ff_hidden=32))


def _instances() -> list[Instance]:
    rng = np.random.default_rng(5)
    return [
        Instance(rng.random(2), rng.random((n, 2)), v, float(d), name=f"r{i}")
        for i, (n, v, d) in enumerate([(20, 3, 1.5), (20, 3, 0.8), (12, 2, 2.0), (20, 4, 1.0)])
    ] + [Instance(np.zeros(2), np.zeros((0, 2)), 2, 1.0, name="empty")]


@pytest.mark.parametrize("decode", ["greedy", "sampling"])
def test_each_uav_routes_only_its_cluster(model, decode):
    insts = _instances()
    gen = torch.Generator().manual_seed(0)
    sols = solve_kmeans_am(model, insts, decode, samples=4, batch_size=5, generator=gen, seed=3)
    results = check_all(insts, sols)
    assert all(r.feasible for r in results), [r.errors for r in results if not r.feasible]
    for inst, sol in zip(insts, sols, strict=True):
        assert len(sol.routes) == inst.n_uavs
        parts = clusters(cluster_tasks(inst, seed=3), inst.n_uavs)
        for route, part in zip(sol.routes, parts, strict=True):
            assert set(route) <= set(part.tolist())
    assert sols[0].method == ("kmeans-am" if decode == "greedy" else "kmeans-am-sampling4")
    assert sols[-1].objective == 0.0


def test_batching_does_not_change_greedy_routes(model):
    insts = _instances()
    together = solve_kmeans_am(model, insts, batch_size=256)
    alone = [solve_kmeans_am(model, [inst], batch_size=1)[0] for inst in insts]
    assert [s.routes for s in together] == [s.routes for s in alone]
