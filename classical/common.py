"""Helpers shared by the classical baselines: integer scaling and solution building.

Integer solvers (OR-Tools, PyVRP) need integer distances and prizes.

* **Distances** are scaled so that ``D`` becomes :data:`DIST_SCALE` units and every
  leg is rounded *up*. An integer route within ``DIST_SCALE`` then satisfies
  ``sum(ceil(d * s)) <= D * s``, hence ``sum(d) <= D`` in floats (up to round-off,
  which the checker's tolerance covers). The price is that a route whose float
  length is within about ``legs * D / DIST_SCALE`` of ``D`` may be missed.
* **Prizes** become penalties proportional to the prize, with the smallest positive
  prize worth more than the longest possible total length ``V * DIST_SCALE``. Then
  collecting an extra task (of the smallest prize or more) always beats any saving
  in length, so the solvers maximise prize first and break ties by length. Prize
  differences much smaller than the smallest prize may trade against length.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from models.errors import InputError
from models.problem.checker import evaluate_routes, length_limit, route_length
from models.problem.instance import Instance, Solution

log = logging.getLogger(__name__)

IntArray = npt.NDArray[np.int64]

#: Integer length units per maximum flight distance D.
DIST_SCALE = 1_000_000

#: Integer costs must stay well inside int64 (solvers add them up).
_COST_CAP = 2**62


def scaled_distances(instance: Instance, task_ids: npt.ArrayLike) -> IntArray:
    """Integer distance matrix of the depot and ``task_ids``, rounded up.

    Returns:
        [m + 1, m + 1] int64 with node 0 the depot and node ``j + 1`` task
        ``task_ids[j]``; ``D`` is :data:`DIST_SCALE` units.
    """
    ids = np.asarray(task_ids, dtype=np.int64).reshape(-1)
    points = np.vstack([instance.depot[None, :], instance.tasks[ids]])  # [m + 1, 2]
    # In place on two [m + 1, m + 1] buffers: at N = 1000 the temporaries of the
    # plain expression cost more than the arithmetic.
    dist = np.subtract.outer(points[:, 0], points[:, 0])
    dy = np.subtract.outer(points[:, 1], points[:, 1])
    np.hypot(dist, dy, out=dist)
    dist *= DIST_SCALE / instance.max_distance
    np.ceil(dist, out=dist)
    np.fill_diagonal(dist, 0.0)
    return dist.astype(np.int64)


def candidate_tasks(instance: Instance) -> IntArray:
    """Task ids worth offering to an integer solver, in index order.

    A task is left out when its prize is zero (visiting it gains nothing) or when
    even the round trip depot -> task -> depot exceeds ``D`` in scaled integers
    (no route can contain it).
    """
    if instance.n_tasks == 0:
        return np.zeros(0, dtype=np.int64)
    offset = instance.tasks - instance.depot  # [n_tasks, 2]
    legs = np.hypot(offset[:, 0], offset[:, 1])
    out_and_back = 2 * np.ceil(legs * (DIST_SCALE / instance.max_distance))
    keep = (instance.prizes > 0) & (out_and_back <= DIST_SCALE)
    return np.flatnonzero(keep).astype(np.int64)


def integer_prizes(instance: Instance, task_ids: npt.ArrayLike) -> IntArray:
    """Integer prizes proportional to the tasks' prizes, each above any total length.

    The smallest positive prize maps to ``V * DIST_SCALE + 1``.

    Raises:
        InputError: when the prizes span so wide a range that the scaled values
            would overflow int64 arithmetic in the solvers.
    """
    ids = np.asarray(task_ids, dtype=np.int64).reshape(-1)
    prizes = instance.prizes[ids]
    if ids.size == 0:
        return np.zeros(0, dtype=np.int64)
    if np.any(prizes <= 0):
        raise ValueError("integer_prizes expects positive prizes; filter with candidate_tasks")
    unit = (instance.n_uavs * DIST_SCALE + 1) / float(prizes.min())
    scaled = np.ceil(prizes * unit)
    total = float(scaled.sum()) + instance.n_uavs * DIST_SCALE
    if not math.isfinite(total) or total >= _COST_CAP:
        where = f"instance {instance.name!r}" if instance.name else "instance"
        raise InputError(
            f"{where}: field 'prizes' spans too wide a range (max/min positive = "
            f"{float(prizes.max() / prizes.min()):.3g}) for integer solvers"
        )
    return scaled.astype(np.int64)


def float_feasible(
    instance: Instance, routes: Sequence[Sequence[int]], method: str
) -> list[list[int]]:
    """``routes`` with any route longer than the checker accepts replaced by an empty one.

    Rounding up makes this impossible for integer-feasible routes; it guards against
    a solver returning an infeasible best solution, and says so in the log.
    """
    limit = length_limit(instance.max_distance)
    out: list[list[int]] = []
    for v, route in enumerate(routes):
        length = route_length(instance.depot, instance.tasks, route)
        if length > limit:
            log.warning(
                "%s: instance %r route of UAV %d has length %.9g > D = %.9g; dropped",
                method,
                instance.name,
                v,
                length,
                instance.max_distance,
            )
            out.append([])
        else:
            out.append([int(k) for k in route])
    return out


def make_solution(
    instance: Instance, routes: Sequence[Sequence[int]], method: str, time_s: float
) -> Solution:
    """A :class:`Solution` with exactly ``n_uavs`` routes, scored by the checker.

    Missing routes are padded with empty ones (UAVs that stay home).
    """
    if len(routes) > instance.n_uavs:
        raise ValueError(f"{method}: {len(routes)} routes for {instance.n_uavs} UAVs")
    full = [tuple(int(k) for k in r) for r in routes]
    full += [()] * (instance.n_uavs - len(full))
    objective, lengths = evaluate_routes(instance, full)
    return Solution(
        name=instance.name,
        method=method,
        routes=tuple(full),
        objective=objective,
        route_lengths=lengths,
        time_s=time_s,
    )
