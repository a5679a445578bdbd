"""``pyvrp``: PyVRP 0.14's prize-collecting VRP as a near-optimal reference.

Every task is an optional client (``required=False``) whose prize is proportional
to the task's prize and larger than any total length, so PyVRP's cost (distance
plus uncollected prizes) is minimised by collecting the most prize first and flying
the least second. One vehicle type with ``num_available = V`` and
``max_distance = D`` (scaled to integers, legs rounded *up*, see
:mod:`baselines.common`) starts and ends at the depot.

The problem data is built directly from the integer distance matrix (no
``Model.add_edge`` per pair, which is slow in Python for large N). The search runs
until a :class:`~pyvrp.stop.MaxRuntime` limit, seeded, so results depend on the
machine's speed. Instances without a visitable task skip the solver.
"""

from __future__ import annotations

import time

import numpy as np

from baselines.common import (
    DIST_SCALE,
    candidate_tasks,
    float_feasible,
    integer_prizes,
    make_solution,
    scaled_distances,
)
from models.problem.instance import Instance, Solution

METHOD = "pyvrp"

#: Default search time per instance, seconds.
DEFAULT_TIME_LIMIT = 1.0


def solve_pyvrp(
    instance: Instance, time_limit: float = DEFAULT_TIME_LIMIT, seed: int = 0
) -> Solution:
    """Solve one instance with PyVRP's iterated local search.

    Args:
        time_limit: wall-clock seconds of search (``MaxRuntime``), > 0.
        seed: PyVRP's random seed.
    """
    import pyvrp
    from pyvrp.stop import MaxRuntime

    if not time_limit > 0:
        raise ValueError(f"time_limit must be > 0, got {time_limit}")
    t0 = time.perf_counter()
    cand = candidate_tasks(instance)
    if cand.size == 0:
        return make_solution(instance, [], METHOD, time.perf_counter() - t0)
    dist = scaled_distances(instance, cand)  # [m + 1, m + 1]
    prizes = integer_prizes(instance, cand)
    points = np.vstack([instance.depot[None, :], instance.tasks[cand]])
    data = pyvrp.ProblemData(
        locations=[pyvrp.Location(float(x), float(y)) for x, y in points],
        clients=[
            pyvrp.Client(location=j + 1, prize=int(p), required=False)
            for j, p in enumerate(prizes.tolist())
        ],
        depots=[pyvrp.Depot(location=0)],
        vehicle_types=[pyvrp.VehicleType(num_available=instance.n_uavs, max_distance=DIST_SCALE)],
        # The stubs type the matrices as ``ndarray[int]``; an int64 2-D array is right.
        distance_matrices=[dist],  # type: ignore[list-item]
        duration_matrices=[np.zeros_like(dist)],  # type: ignore[list-item]
    )
    result = pyvrp.solve(
        data, MaxRuntime(time_limit), seed=seed, collect_stats=False, display=False
    )
    best = result.best
    if best.is_feasible():
        # Client activity idx j is client j, which is task cand[j].
        routes = [[int(cand[a.idx]) for a in r if a.is_client()] for r in best.routes()]
    else:  # cannot happen with all-optional clients, but never report infeasible routes
        routes = []
    routes = float_feasible(instance, routes, METHOD)
    return make_solution(instance, routes, METHOD, time.perf_counter() - t0)
