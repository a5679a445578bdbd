"""Seeded K-means (Lloyd's algorithm with k-means++ seeding) in plain numpy.

Used by ``kmeans-vnd`` and ``kmeans-am`` to split the tasks of an instance into one
cluster per UAV. Everything is deterministic given the seed: the k-means++ draws
come from ``numpy.random.default_rng(seed)`` and ties in the assignment go to the
lowest centre index.

With fewer points than clusters every point gets its own cluster and the rest stay
empty. A cluster that empties during Lloyd's iterations is re-seeded at the point
farthest from its centre, as scikit-learn does; with many coincident points a
cluster can still end empty, which the callers allow (that UAV stays home).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from models.problem.instance import Instance

IntArray = npt.NDArray[np.int64]
FloatArray = npt.NDArray[np.float64]


def _sq_dist(points: FloatArray, centres: FloatArray) -> FloatArray:
    """[n, k] squared Euclidean distances."""
    diff = points[:, None, :] - centres[None, :, :]
    out: FloatArray = np.einsum("nkd,nkd->nk", diff, diff)
    return out


def _kmeans_pp(points: FloatArray, k: int, rng: np.random.Generator) -> FloatArray:
    """k-means++ seeding: each new centre drawn with probability ∝ squared distance."""
    n = points.shape[0]
    centres = np.empty((k, points.shape[1]))
    centres[0] = points[rng.integers(n)]
    closest = _sq_dist(points, centres[:1])[:, 0]  # [n]
    for c in range(1, k):
        total = float(closest.sum())
        # All points already on a centre (duplicates): any point will do.
        pick = int(rng.integers(n)) if total <= 0 else int(rng.choice(n, p=closest / total))
        centres[c] = points[pick]
        closest = np.minimum(closest, _sq_dist(points, centres[c : c + 1])[:, 0])
    return centres


def _lloyd(points: FloatArray, centres: FloatArray, max_iter: int) -> tuple[IntArray, float]:
    """Lloyd's iterations from ``centres``; returns (labels [n], inertia)."""
    k = centres.shape[0]
    labels = np.full(points.shape[0], -1, dtype=np.int64)
    for _ in range(max_iter):
        new = np.argmin(_sq_dist(points, centres), axis=1).astype(np.int64)
        if np.array_equal(new, labels):
            break
        labels = new
        counts = np.bincount(labels, minlength=k)
        for c in range(k):
            if counts[c] > 0:
                centres[c] = points[labels == c].mean(axis=0)
        empty = np.flatnonzero(counts == 0)
        if empty.size:
            # Re-seed each empty cluster at the point worst served by its centre.
            far = np.sum((points - centres[labels]) ** 2, axis=1)
            for c in empty.tolist():
                worst = int(np.argmax(far))
                if far[worst] <= 0:
                    break  # every point sits on its centre: nothing to split off
                centres[c] = points[worst]
                far[worst] = 0.0
                labels[worst] = -1  # force another assignment pass
    d = _sq_dist(points, centres)
    labels = np.argmin(d, axis=1).astype(np.int64)
    return labels, float(d[np.arange(points.shape[0]), labels].sum())


def kmeans(
    points: npt.ArrayLike, k: int, seed: int = 0, n_init: int = 1, max_iter: int = 300
) -> IntArray:
    """Cluster labels of ``points``.

    Args:
        points: [n, 2] (any dimension works) coordinates; n may be 0.
        k: number of clusters, >= 1.
        seed: seed of the k-means++ draws.
        n_init: independent k-means++ starts; the lowest inertia wins.
        max_iter: cap on Lloyd's iterations per start.

    Returns:
        [n] int64 labels in ``0 .. k - 1``.
    """
    if k < 1:
        raise ValueError(f"k must be >= 1, got {k}")
    if n_init < 1:
        raise ValueError(f"n_init must be >= 1, got {n_init}")
    x = np.asarray(points, dtype=np.float64)
    n = x.shape[0]
    if n <= k:
        return np.arange(n, dtype=np.int64)
    rng = np.random.default_rng(seed)
    best_labels, best_inertia = _lloyd(x, _kmeans_pp(x, k, rng), max_iter)
    for _ in range(n_init - 1):
        labels, inertia = _lloyd(x, _kmeans_pp(x, k, rng), max_iter)
        if inertia < best_inertia:
            best_labels, best_inertia = labels, inertia
    return best_labels


def cluster_tasks(instance: Instance, seed: int = 0, n_init: int = 1) -> IntArray:
    """[n_tasks] int64 UAV of each task: K-means of the task coordinates, k = n_uavs."""
    return kmeans(instance.tasks, instance.n_uavs, seed=seed, n_init=n_init)


def clusters(labels: npt.ArrayLike, k: int) -> list[IntArray]:
    """Task ids of each cluster ``0 .. k - 1``, in increasing id order (some may be empty)."""
    lab = np.asarray(labels, dtype=np.int64)
    return [np.flatnonzero(lab == c).astype(np.int64) for c in range(k)]
