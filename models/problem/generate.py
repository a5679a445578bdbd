"""Seeded random instances: tasks and depot uniform in [0, 1]^2 (paper Section V-A).

Instance ``i`` of seed ``s`` depends only on ``(s, i)``: instances are drawn in
fixed blocks of :data:`BLOCK` from ``numpy.random.default_rng([s, block])``, so any
split of an index range over batches or workers yields the same instances.
"""

from __future__ import annotations

import numpy as np

from models.problem.instance import FloatArray, Instance

BLOCK = 1024
DEFAULT_MAX_DISTANCE = 2.0


def _block(seed: int, block: int, n_tasks: int) -> FloatArray:
    rng = np.random.default_rng([seed, block])
    # Depot first, then tasks: [BLOCK, n_tasks + 1, 2].
    return rng.random((BLOCK, n_tasks + 1, 2))


def uniform_coords(seed: int, start: int, count: int, n_tasks: int) -> FloatArray:
    """Coordinates of instances ``start .. start+count-1`` of ``seed``.

    Returns:
        [count, n_tasks + 1, 2] float64; node 0 is the depot.
    """
    if seed < 0 or start < 0 or count < 0 or n_tasks < 0:
        raise ValueError("seed, start, count and n_tasks must be >= 0")
    out = np.empty((count, n_tasks + 1, 2))
    pos = 0
    while pos < count:
        idx = start + pos
        b, off = divmod(idx, BLOCK)
        take = min(BLOCK - off, count - pos)
        out[pos : pos + take] = _block(seed, b, n_tasks)[off : off + take]
        pos += take
    return out


def generate_instances(
    n_tasks: int,
    n_uavs: int,
    count: int,
    seed: int,
    max_distance: float = DEFAULT_MAX_DISTANCE,
    start: int = 0,
) -> list[Instance]:
    """``count`` uniform instances with unit prizes, named ``u{V}-n{N}-s{seed}-{i}``."""
    coords = uniform_coords(seed, start, count, n_tasks)
    return [
        Instance(
            depot=coords[k, 0],
            tasks=coords[k, 1:],
            n_uavs=n_uavs,
            max_distance=max_distance,
            name=f"u{n_uavs}-n{n_tasks}-s{seed}-{start + k}",
        )
        for k in range(count)
    ]
