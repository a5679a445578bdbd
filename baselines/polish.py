"""Polish: post-process any method's solution by local search ("+polish", beyond the paper).

The paper reports DL-DRL's solutions as the networks decode them. Polishing takes a
feasible solution and, without ever losing a task, rounds it off:

1. **shorten** every route by 2-opt and or-opt (the moves of
   :mod:`baselines.vnd`) until neither shortens it by more than a small tolerance;
2. **insert** unvisited tasks (positive prize only) into the length this freed,
   one at a time: among every unvisited task and every edge of every route (an empty
   route is the edge depot -> depot, so a UAV that stayed home can take tasks),
   the insertion of least extra length per unit prize that keeps the route within
   ``D``;
3. repeat 1-2 while step 2 inserted something and the time cap allows.

Invariants: the set of visited tasks only grows, so the objective never
decreases; a route is changed only by a move that shortens it (1) or that keeps
it no longer than ``D`` as the checker measures it (2). A route the input brought
in slightly over ``D`` (inside the checker's tolerance) therefore never grows.

Distances are float64 ``hypot`` of the user's coordinates (no normalisation is
needed: every move compares lengths of one instance). The time cap is checked
between moves, so a run may overshoot it by one move; with a cap the result can
depend on machine speed, without one (``time_limit=None``) it is deterministic.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np
import numpy.typing as npt

from baselines.common import make_solution
from baselines.vnd import _Descent
from models.problem.checker import check_solution, route_length
from models.problem.instance import Instance, Solution

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

#: Seconds per instance that ``dldrl solve --polish`` allows by default.
DEFAULT_TIME_LIMIT = 1.0

SUFFIX = "+polish"


def _node_distances(instance: Instance) -> FloatArray:
    """[n_tasks + 1, n_tasks + 1] float64 distances; node 0 the depot, task k node k + 1."""
    points = np.vstack([instance.depot[None, :], instance.tasks])
    diff = points[:, None, :] - points[None, :, :]
    d: FloatArray = np.hypot(diff[..., 0], diff[..., 1])
    return d


def shorten_route(d: FloatArray, route: list[int], deadline: float = np.inf) -> list[int]:
    """``route`` (task indices) after 2-opt and or-opt descent on the node matrix ``d``.

    Args:
        d: [n_tasks + 1, n_tasks + 1] node distances (node 0 the depot).
        route: task indices in visiting order.
        deadline: ``time.perf_counter()`` value after which no further move is tried.

    Returns:
        The same tasks in an order no longer than ``route`` (shorter unless it was
        already 2-opt and or-opt optimal).
    """
    if len(route) < 3:  # no 2-opt or or-opt move exists on fewer than 3 tasks
        return list(route)
    nodes = np.asarray([0, *(k + 1 for k in route)], dtype=np.int64)
    local = d[np.ix_(nodes, nodes)]
    # The descent only ever shortens the tour here, so its limit plays no part.
    state = _Descent(local, np.zeros(nodes.size), np.inf)
    state.tol = 1e-9 * max(1.0, float(d.max()))
    state._set(np.concatenate([np.arange(nodes.size), [0]]).astype(np.int64))
    moves = (state.two_opt, state.or_opt)
    k = 0
    while k < len(moves) and time.perf_counter() < deadline:
        k = 0 if moves[k]() else k + 1
    return [int(nodes[j]) - 1 for j in state.tour[1:-1]]


def _best_insertion(
    instance: Instance,
    d: FloatArray,
    routes: list[list[int]],
    lengths: list[float],
    candidates: IntArray,
    banned: set[tuple[int, int, int]],
) -> tuple[int, int, int] | None:
    """(task, route, position) of the cheapest feasible insertion per unit prize, or None.

    ``banned`` holds (task, route, edge) moves whose predicted length fitted ``D`` but
    whose length summed as the checker sums it did not (last-ulp differences).
    """
    limit = instance.max_distance
    a_parts, b_parts, r_parts, e_parts = [], [], [], []
    for r, route in enumerate(routes):
        tour = np.asarray([0, *(k + 1 for k in route), 0], dtype=np.int64)
        a_parts.append(tour[:-1])
        b_parts.append(tour[1:])
        r_parts.append(np.full(tour.size - 1, r, dtype=np.int64))
        e_parts.append(np.arange(tour.size - 1, dtype=np.int64))
    a, b = np.concatenate(a_parts), np.concatenate(b_parts)  # [E] all edges of all routes
    edge_route, edge_pos = np.concatenate(r_parts), np.concatenate(e_parts)
    nodes = candidates + 1
    extra = d[nodes][:, a] + d[nodes][:, b] - d[a, b][None, :]  # [U, E]
    fits = np.asarray(lengths)[edge_route][None, :] + extra <= limit
    for task, r, e in banned:
        u = np.flatnonzero(candidates == task)
        fits[u, (edge_route == r) & (edge_pos == e)] = False
    if not fits.any():
        return None
    ratio = np.where(fits, extra / instance.prizes[candidates][:, None], np.inf)
    u, j = divmod(int(np.argmin(ratio)), ratio.shape[1])  # ties: lowest task, then edge
    return int(candidates[u]), int(edge_route[j]), int(edge_pos[j])


def _insert_all(
    instance: Instance,
    d: FloatArray,
    routes: list[list[int]],
    visited: np.ndarray,
    deadline: float,
) -> int:
    """Insert unvisited tasks while any fits; returns how many were inserted."""
    lengths = [route_length(instance.depot, instance.tasks, r) for r in routes]
    banned: set[tuple[int, int, int]] = set()
    inserted = 0
    while time.perf_counter() < deadline:
        candidates = np.flatnonzero(~visited & (instance.prizes > 0)).astype(np.int64)
        if candidates.size == 0:
            break
        move = _best_insertion(instance, d, routes, lengths, candidates, banned)
        if move is None:
            break
        task, r, e = move
        trial = [*routes[r][:e], task, *routes[r][e:]]
        length = route_length(instance.depot, instance.tasks, trial)
        if length > instance.max_distance:  # strict: D itself, not the checker's slack
            banned.add(move)
            continue
        routes[r], lengths[r] = trial, length
        visited[task] = True
        banned.clear()  # edges of route r changed; old bans name other moves now
        inserted += 1
    return inserted


def polish(
    instance: Instance,
    solution: Solution,
    time_limit: float | None = DEFAULT_TIME_LIMIT,
) -> Solution:
    """``solution`` improved by route shortening and insertion of unvisited tasks.

    Args:
        instance: the instance ``solution`` solves.
        solution: a solution the checker accepts.
        time_limit: seconds to spend at most (checked between moves); None for no cap.

    Returns:
        A solution with ``n_uavs`` routes, an objective at least ``solution``'s,
        ``method`` suffixed ``+polish``, ``time_s`` increased by the time polishing
        took and ``route_task_ids`` dropped (relabel with
        :func:`models.problem.instance.label_routes`).

    Raises:
        ValueError: if the checker rejects ``solution``.
    """
    t0 = time.perf_counter()
    deadline = np.inf if time_limit is None else t0 + time_limit
    checked = check_solution(instance, dataclasses.replace(solution, route_task_ids=None))
    if not checked.feasible:
        raise ValueError(
            f"polish: solution {solution.name!r} fails the check: " + "; ".join(checked.errors)
        )
    routes = [list(r) for r in solution.routes]
    routes += [[] for _ in range(instance.n_uavs - len(routes))]
    visited = np.zeros(instance.n_tasks, dtype=bool)
    for r in routes:
        visited[r] = True
    d = _node_distances(instance)
    while True:
        routes = [shorten_route(d, r, deadline) for r in routes]
        if _insert_all(instance, d, routes, visited, deadline) == 0:
            break
        if time.perf_counter() >= deadline:
            break
    method = solution.method if solution.method.endswith(SUFFIX) else solution.method + SUFFIX
    return make_solution(instance, routes, method, solution.time_s + time.perf_counter() - t0)
