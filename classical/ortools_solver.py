"""``ortools``: OR-Tools vehicle routing with optional tasks.

Model: V vehicles start at the depot (node 0) and end at the end depot (node
``m + 1``) when the instance has one, else at the depot (per-vehicle start and end
nodes of ``RoutingIndexManager``). Every task is optional through ``AddDisjunction``
with a penalty proportional to its prize and larger than any total length, so the
solver maximises the collected prize first and the total length second. A
``distance`` dimension with vehicle k's capacity UAV k's range (scaled to
integers, legs rounded *up*, see :mod:`classical.common`) enforces the flight
limits, so every integer-feasible route is feasible in floats. Vehicle k is UAV k.
The arc straight from the depot to a separate end depot costs 0: that is a vehicle
left unused, which the checker counts as staying at the start (length 0), and a
real length there could make an unused short-range UAV infeasible.

Default search: ``PATH_CHEAPEST_ARC`` for the first solution, then OR-Tools'
default local-search operators in plain descent (``GREEDY_DESCENT``), no
metaheuristic and no time limit. It stops at the first local optimum. This is the
configuration that reproduces the paper's OR-Tools column.

Guided local search (``gls=True``) needs a time limit and keeps searching until the
limit. With a short limit it does *worse* than plain descent (63.1 at 1 s against
65.4 at U4 N=80), because GLS spends its first second escaping local optima that
descent simply stops at.

In OR-Tools 9.15 the local-search operator switches are ``BOOL_TRUE`` /
``BOOL_FALSE`` enums; setting one to ``1`` makes the solve return ``None``. This
module leaves them at their defaults.
"""

from __future__ import annotations

import time
from typing import Any

from classical.common import (
    candidate_tasks,
    end_node,
    float_feasible,
    integer_limits,
    integer_prizes,
    make_solution,
    scaled_distances,
)
from models.problem.instance import Instance, Solution

METHOD = "ortools"


def solve_ortools(
    instance: Instance, gls: bool = False, time_limit: float | None = None
) -> Solution:
    """Solve one instance with OR-Tools routing.

    Args:
        gls: use guided local search instead of plain descent; needs ``time_limit``.
        time_limit: wall-clock seconds for the search; ``None`` means none (plain
            descent ends at its local optimum).

    Raises:
        ValueError: for ``gls`` without a time limit (it would never stop).
        RuntimeError: if OR-Tools finds no solution (it always should: the
            all-home solution is feasible).
    """
    from ortools.constraint_solver import pywrapcp

    if gls and time_limit is None:
        raise ValueError("guided local search needs a time limit")
    t0 = time.perf_counter()
    method = f"{METHOD}-gls" if gls else METHOD
    cand = candidate_tasks(instance)
    if cand.size == 0:
        return make_solution(instance, [], method, time.perf_counter() - t0)
    dist = scaled_distances(instance, cand)  # [n, n]
    end = end_node(instance, int(cand.size))
    dist[0, end] = 0  # an unused vehicle (see the module notes)
    penalties = integer_prizes(instance, cand)
    v = instance.n_uavs
    manager = pywrapcp.RoutingIndexManager(int(dist.shape[0]), v, [0] * v, [end] * v)
    routing = pywrapcp.RoutingModel(manager)
    transit = routing.RegisterTransitMatrix(dist.tolist())
    routing.SetArcCostEvaluatorOfAllVehicles(transit)
    # slack 0, vehicle k's capacity UAV k's range, every cumul starts at zero.
    limits = [int(c) for c in integer_limits(instance)]
    routing.AddDimensionWithVehicleCapacity(transit, 0, limits, True, "distance")
    for j, penalty in enumerate(penalties.tolist()):
        routing.AddDisjunction([manager.NodeToIndex(j + 1)], int(penalty))

    assignment = _search(routing, gls, time_limit, t0)
    if assignment is None:
        raise RuntimeError(
            f"{method}: instance {instance.name!r}: OR-Tools found no solution "
            f"(status {routing.status()})"
        )
    routes: list[list[int]] = []
    for k in range(v):
        route: list[int] = []
        index = assignment.Value(routing.NextVar(routing.Start(k)))
        while not routing.IsEnd(index):
            route.append(int(cand[manager.IndexToNode(index) - 1]))
            index = assignment.Value(routing.NextVar(index))
        routes.append(route)
    routes = float_feasible(instance, routes, method)
    return make_solution(instance, routes, method, time.perf_counter() - t0)


def _parameters(gls: bool, time_limit: float | None = None, first_only: bool = False) -> Any:
    """Search parameters: guided local search or plain descent."""
    from ortools.constraint_solver import pywrapcp, routing_enums_pb2

    params = pywrapcp.DefaultRoutingSearchParameters()
    params.first_solution_strategy = routing_enums_pb2.FirstSolutionStrategy.PATH_CHEAPEST_ARC
    params.local_search_metaheuristic = (
        routing_enums_pb2.LocalSearchMetaheuristic.GUIDED_LOCAL_SEARCH
        if gls
        else routing_enums_pb2.LocalSearchMetaheuristic.GREEDY_DESCENT
    )
    if first_only:
        params.solution_limit = 1
    if time_limit is not None:
        params.time_limit.FromMilliseconds(max(1, round(time_limit * 1000)))
    return params


def _search(routing: Any, gls: bool, time_limit: float | None, t0: float) -> Any:
    """Run the search; ``None`` only if OR-Tools found no solution at all.

    Without a time limit this is one plain solve. With one, the first solution is
    built first, with no limit, and the search then improves it for what is left of
    the limit. A single time-limited solve on a loaded machine could hit the limit
    inside the first-solution heuristic and return nothing, or the all-home
    solution; a user asking for "GLS for 0.1 s" expects at least the heuristic's
    routes. So the time limit bounds the improvement, and a first solution that
    takes longer than the limit is returned as it is.
    """
    if time_limit is None:
        return routing.SolveWithParameters(_parameters(gls))
    first = routing.SolveWithParameters(_parameters(gls, first_only=True))
    if first is None:
        return None
    left = time_limit - (time.perf_counter() - t0)
    if left <= 0:
        return first
    improved = routing.SolveFromAssignmentWithParameters(first, _parameters(gls, left))
    return first if improved is None else improved
