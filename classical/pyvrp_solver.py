"""``pyvrp``: PyVRP 0.14's prize-collecting VRP, cold or warm-started from any solution.

Every task is an optional client (``required=False``) whose prize is proportional
to the task's prize and larger than any total length, so PyVRP's cost (distance
plus uncollected prizes) is minimised by collecting the most prize first and flying
the least second. Lengths are scaled to integers with legs rounded *up* (see
:mod:`classical.common`). Routes start at depot 0 and end at depot 1 when the
instance has an end depot (its own location, the last one), else at depot 0.
There is one vehicle type per distinct UAV range, longest first, with
``max_distance`` that range's integer limit and ``num_available`` the number of
UAVs that have it; a PyVRP route of type t goes back to one of those UAVs (lowest
index first), so ``routes[k]`` of the result is UAV k's route and fits its range.
A longer range costs slightly more to use (a fixed cost of 1 per range shorter
than it, prizes raised to stay above every total cost): PyVRP's local search takes
only strictly improving moves, so without it a task that a short range could fly
but that sits on a longer range is a local optimum that blocks a task only the
longer range reaches (ranges 1 and 3, tasks at -0.4 and 1.4: PyVRP kept -0.4 on
the range-3 UAV, and 1.4 out, in every seed).

Three entry points share one problem build and one search:

* :func:`solve_pyvrp`: PyVRP's iterated local search from its own random start
  (what ``pyvrp.solve`` does);
* :func:`refine_pyvrp` (``--refine pyvrp``): the same search warm-started from a
  given solution: one exhaustive descent from it (the cold start descends from a
  random solution), then the iterated local search; this is how a learned method
  becomes the front end of a strong search;
* :func:`pyvrp_local_search`: one exhaustive pass of PyVRP's local search
  (node and route operators, no perturbation) from a given solution.

**Time limits are wall time per instance, everything included**: building the
matrices and ``ProblemData``, PyVRP's granular neighbourhoods and, for the cold
start, its initial descent all count, and the iterated local search gets what is
left (``pyvrp.solve``'s ``MaxRuntime`` counts only the last part, which at
N = 1000 is 0.15 s short of the wall time). The search never starts before its
set-up is done, so a limit shorter than the set-up is overshot by the set-up.

A warm-started result never has less prize than its start: when PyVRP returns a
worse or an infeasible solution, the start is kept (its time still counts).
Instances without a visitable task skip the solver.
"""

from __future__ import annotations

import dataclasses
import time
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from classical.common import (
    candidate_tasks,
    float_feasible,
    integer_limits,
    integer_prizes,
    make_solution,
    node_points,
    scaled_distances,
)
from models.problem.instance import Instance, Solution

if TYPE_CHECKING:
    import pyvrp

METHOD = "pyvrp"

#: Default search time per instance, seconds.
DEFAULT_TIME_LIMIT = 1.0

IntArray = npt.NDArray[np.int64]


@dataclass(frozen=True)
class PyvrpProblem:
    """PyVRP's problem of one instance and how to read its solutions back.

    Attributes:
        data: the PyVRP problem.
        cand: [m] task id of each client: client ``j`` is task ``cand[j]``
            (:func:`classical.common.candidate_tasks`, may be empty).
        fleet: ``fleet[t]`` the UAVs (indices, increasing) of vehicle type ``t``.
    """

    data: pyvrp.ProblemData
    cand: IntArray
    fleet: tuple[tuple[int, ...], ...]


def problem_data(instance: Instance) -> PyvrpProblem:
    """PyVRP's problem of ``instance``: clients, depots and one vehicle type per range."""
    import pyvrp

    cand = candidate_tasks(instance)
    m = int(cand.size)
    dist = scaled_distances(instance, cand)  # [n, n], numpy only
    points = node_points(instance, cand).tolist()
    depots = [pyvrp.Depot(location=0)]
    if instance.end_depot is not None:
        depots.append(pyvrp.Depot(location=m + 1))
    end = len(depots) - 1
    limits = integer_limits(instance)
    # Longest range first; UAVs of one range share a type (same limit, same depots).
    ranges = sorted(set(instance.ranges.tolist()), reverse=True)
    fleet = tuple(
        tuple(k for k in range(instance.n_uavs) if instance.range_of(k) == r) for r in ranges
    )
    fixed = [len(fleet) - 1 - t for t in range(len(fleet))]  # see the module notes
    extra = sum(f * len(uavs) for f, uavs in zip(fixed, fleet, strict=True))
    prizes = integer_prizes(instance, cand, extra)
    data = pyvrp.ProblemData(
        locations=[pyvrp.Location(x, y) for x, y in points],
        clients=[
            pyvrp.Client(location=j + 1, prize=p, required=False)
            for j, p in enumerate(prizes.tolist())
        ],
        depots=depots,
        vehicle_types=[
            pyvrp.VehicleType(
                num_available=len(uavs),
                start_depot=0,
                end_depot=end,
                max_distance=int(limits[uavs[0]]),
                fixed_cost=f,
            )
            for f, uavs in zip(fixed, fleet, strict=True)
        ],
        # The stubs type the matrices as ``ndarray[int]``; an int64 2-D array is right.
        distance_matrices=[dist],  # type: ignore[list-item]
        duration_matrices=[np.zeros_like(dist)],  # type: ignore[list-item]
    )
    return PyvrpProblem(data, cand, fleet)


def _client_routes(problem: PyvrpProblem, routes: Sequence[Sequence[int]]) -> pyvrp.Solution:
    """Our routes (``routes[k]`` UAV k's) as a PyVRP solution, each on its UAV's
    vehicle type; tasks that are not clients are left out (they have no prize, or
    cannot be reached at all in scaled integers)."""
    import pyvrp

    type_of = {uav: t for t, uavs in enumerate(problem.fleet) for uav in uavs}
    if len(routes) > len(type_of):
        raise ValueError(f"{len(routes)} routes for {len(type_of)} UAVs")
    client_of = {int(t): j for j, t in enumerate(problem.cand.tolist())}
    placed = []
    for uav, route in enumerate(routes):
        visits = [client_of[t] for t in route if t in client_of]
        if visits:
            placed.append(pyvrp.Route(problem.data, visits, type_of[uav]))
    return pyvrp.Solution(problem.data, placed)


def _task_routes(best: pyvrp.Solution, problem: PyvrpProblem, n_uavs: int) -> list[list[int]]:
    """``best``'s routes as task routes indexed by UAV: a route of vehicle type t
    goes to the lowest-indexed UAV of that type not yet given one."""
    routes: list[list[int]] = [[] for _ in range(n_uavs)]
    free = [list(uavs) for uavs in problem.fleet]
    for route in best.routes():
        uav = free[route.vehicle_type()].pop(0)
        # Client activity idx j is client j, which is task cand[j].
        routes[uav] = [int(problem.cand[a.idx]) for a in route if a.is_client()]
    return routes


class _Search:
    """PyVRP's solver parts as ``pyvrp.solve`` wires them (same parameters)."""

    def __init__(self, data: pyvrp.ProblemData, seed: int) -> None:
        from pyvrp import PenaltyManager, RandomNumberGenerator
        from pyvrp.search import LocalSearch, PerturbationManager, compute_neighbours
        from pyvrp.solve import SolveParams

        self.data = data
        self.params = SolveParams()
        self.rng = RandomNumberGenerator(seed=seed)
        neighbours = compute_neighbours(data, self.params.neighbourhood)
        perturbation = PerturbationManager(self.params.perturbation)
        self.ls = LocalSearch(data, self.rng, neighbours, perturbation)
        for op in self.params.operators:
            if op.supports(data):
                self.ls.add_operator(op(data))
        penalties = self.params.penalty.midpoint_penalties(data)
        self.pm = PenaltyManager(penalties, self.params.penalty)

    def cold_start(self) -> pyvrp.Solution:
        import pyvrp

        random = pyvrp.Solution.make_random(self.data, self.rng)
        return self.ls(random, self.pm.max_cost_evaluator(), exhaustive=True)

    def iterate(
        self, init: pyvrp.Solution, deadline: float, iterations: int | None = None
    ) -> pyvrp.Solution:
        """The iterated local search from ``init`` until ``time.perf_counter() >= deadline``,
        or for exactly ``iterations`` iterations when given (then the result depends on
        the seed alone, not on the machine's speed)."""
        from pyvrp import IteratedLocalSearch
        from pyvrp.exceptions import PenaltyBoundWarning
        from pyvrp.stop import MaxIterations, MaxRuntime

        algo = IteratedLocalSearch(self.data, self.pm, self.ls, init, self.params.ils)
        remaining = max(0.0, deadline - time.perf_counter())
        # A penalty at its bound only means the search wandered through infeasible
        # space (tight ranges): the best solution is checked for feasibility after,
        # and a page of PyVRP's advice per instance would bury the user's output.
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", PenaltyBoundWarning)
            stop = MaxRuntime(remaining) if iterations is None else MaxIterations(iterations)
            return algo.run(stop, collect_stats=False, display=False).best

    def descend(self, init: pyvrp.Solution) -> pyvrp.Solution:
        """One exhaustive local search (no perturbation) to a local optimum."""
        return self.ls(init, self.pm.cost_evaluator(), exhaustive=True)


def _check_limit(time_limit: float) -> None:
    if not time_limit > 0:
        raise ValueError(f"time_limit must be > 0, got {time_limit}")


def solve_pyvrp(
    instance: Instance,
    time_limit: float = DEFAULT_TIME_LIMIT,
    seed: int = 0,
    iterations: int | None = None,
) -> Solution:
    """Solve one instance with PyVRP's iterated local search from its own start.

    Args:
        time_limit: wall-clock seconds for the whole solve (see the module notes), > 0.
        seed: PyVRP's random seed.
        iterations: stop after this many iterations instead of at ``time_limit``: a
            reproducible budget (teacher labels that every machine writes alike).
    """
    _check_limit(time_limit)
    if iterations is not None and (type(iterations) is not int or iterations < 1):
        raise ValueError(f"iterations must be an integer >= 1, got {iterations!r}")
    t0 = time.perf_counter()
    problem = problem_data(instance)
    routes: list[list[int]] = []
    if problem.cand.size:
        search = _Search(problem.data, seed)
        best = search.iterate(search.cold_start(), t0 + time_limit, iterations)
        if best.is_feasible():  # all clients are optional, so it always is
            routes = _task_routes(best, problem, instance.n_uavs)
    routes = float_feasible(instance, routes, METHOD)
    return make_solution(instance, routes, METHOD, time.perf_counter() - t0)


def _improve(
    instance: Instance,
    start: Solution,
    time_limit: float | None,
    seed: int,
    suffix: str,
) -> Solution:
    """``start`` after PyVRP's ILS (``time_limit`` seconds) or, for None, one descent."""
    t0 = time.perf_counter()
    problem = problem_data(instance)
    routes = [list(r) for r in start.routes]
    if problem.cand.size:
        search = _Search(problem.data, seed)
        init = _client_routes(problem, start.routes)
        # Descend first, as the cold start does from its random solution: the ILS
        # iterations only search around perturbed clients, so a start that is not
        # yet a local optimum wastes the short budgets (at N = 1000 a 0.1 s warm
        # ILS returned its start unchanged).
        best = search.descend(init)
        if time_limit is not None:
            best = search.iterate(best, t0 + time_limit)
        if best.is_feasible():
            found_routes = _task_routes(best, problem, instance.n_uavs)
            routes = float_feasible(instance, found_routes, suffix)
    took = time.perf_counter() - t0
    found = make_solution(instance, routes, start.method + suffix, start.time_s + took)
    if found.objective < start.objective:  # never lose prize to the search
        return dataclasses.replace(
            start, method=start.method + suffix, time_s=start.time_s + took, route_task_ids=None
        )
    return found


def refine_suffix(time_limit: float) -> str:
    """What ``--refine pyvrp --refine-time S`` appends to a method's label."""
    return f" → PyVRP {time_limit:g} s"


def refine_pyvrp(
    instance: Instance, start: Solution, time_limit: float = DEFAULT_TIME_LIMIT, seed: int = 0
) -> Solution:
    """PyVRP's iterated local search warm-started from ``start`` (``--refine pyvrp``).

    Args:
        start: a solution of ``instance`` the checker accepts (any method's).
        time_limit: wall-clock seconds for the refinement (set-up included), > 0.

    Returns:
        The better of PyVRP's best solution and ``start`` (never less prize),
        labelled ``start.method`` + :func:`refine_suffix`, with ``time_s`` the start's
        time plus the refinement's.
    """
    _check_limit(time_limit)
    return _improve(instance, start, time_limit, seed, refine_suffix(time_limit))


#: Label suffix of :func:`pyvrp_local_search`.
LOCAL_SEARCH_SUFFIX = " + PyVRP LS"


def pyvrp_local_search(instance: Instance, start: Solution, seed: int = 0) -> Solution:
    """One exhaustive pass of PyVRP's local search from ``start``, no perturbation.

    Never returns less prize than ``start``; ``time_s`` adds the pass's wall time.
    """
    return _improve(instance, start, None, seed, LOCAL_SEARCH_SUFFIX)
