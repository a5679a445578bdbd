"""K-means: a partition of the tasks, deterministic per seed, sensible on blobs."""

from __future__ import annotations

import numpy as np
import pytest

from classical.kmeans import cluster_tasks, clusters, kmeans
from models.problem.instance import Instance


@pytest.mark.parametrize("seed", range(20))
def test_every_task_in_exactly_one_cluster_and_deterministic(seed):
    rng = np.random.default_rng(seed)
    n, k = int(rng.integers(0, 60)), int(rng.integers(1, 8))
    points = rng.random((n, 2))
    labels = kmeans(points, k, seed=seed)
    assert labels.shape == (n,)
    assert labels.dtype == np.int64
    assert np.all((labels >= 0) & (labels < k))
    parts = clusters(labels, k)
    assert len(parts) == k
    assert sorted(np.concatenate(parts).tolist()) == list(range(n))
    assert np.array_equal(kmeans(points, k, seed=seed), labels)
    if n >= k:
        # k-means++ never picks a point twice while distinct points remain.
        assert len(np.unique(labels)) == k


def test_fewer_points_than_clusters_leaves_clusters_empty():
    labels = kmeans(np.array([[0.0, 0.0], [1.0, 1.0]]), 4, seed=3)
    assert labels.tolist() == [0, 1]
    assert [p.size for p in clusters(labels, 4)] == [1, 1, 0, 0]
    assert kmeans(np.zeros((0, 2)), 3).shape == (0,)


@pytest.mark.parametrize("seed", range(10))
def test_separated_blobs_are_found_for_any_seed(seed):
    rng = np.random.default_rng(100 + seed)
    centres = np.array([[0.0, 0.0], [10.0, 0.0], [0.0, 10.0]])
    points = np.vstack([c + rng.normal(scale=0.3, size=(15, 2)) for c in centres])
    labels = kmeans(points, 3, seed=seed)
    # Each blob maps to one label, and the three labels differ.
    per_blob = [set(labels[15 * b : 15 * (b + 1)].tolist()) for b in range(3)]
    assert all(len(s) == 1 for s in per_blob)
    assert len(set().union(*per_blob)) == 3


def test_coincident_points_are_still_a_valid_partition():
    points = np.vstack([np.zeros((6, 2)), np.ones((2, 2))])
    labels = kmeans(points, 4, seed=0)
    assert sorted(np.concatenate(clusters(labels, 4)).tolist()) == list(range(8))
    # Identical points never split across clusters: there is nothing to split on.
    assert len(set(labels[:6].tolist())) == 1


def test_cluster_tasks_uses_one_cluster_per_uav():
    rng = np.random.default_rng(0)
    inst = Instance(rng.random(2), rng.random((30, 2)), 5, 2.0)
    labels = cluster_tasks(inst, seed=1)
    assert set(labels.tolist()) == set(range(5))
    assert np.array_equal(labels, cluster_tasks(inst, seed=1))


def test_bad_arguments_raise():
    with pytest.raises(ValueError, match="k must be"):
        kmeans(np.zeros((3, 2)), 0)
    with pytest.raises(ValueError, match="n_init"):
        kmeans(np.zeros((3, 2)), 2, n_init=0)
