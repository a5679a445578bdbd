"""``pyvrp``: PyVRP 0.14's prize-collecting VRP, cold or warm-started from any solution.

Every task is an optional client (``required=False``) whose prize is proportional
to the task's prize and larger than any total length, so PyVRP's cost (distance
plus uncollected prizes) is minimised by collecting the most prize first and flying
the least second. One vehicle type with ``num_available = V`` and
``max_distance = D`` (scaled to integers, legs rounded *up*, see
:mod:`classical.common`) starts and ends at the depot.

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
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from classical.common import (
    DIST_SCALE,
    candidate_tasks,
    float_feasible,
    integer_prizes,
    make_solution,
    scaled_distances,
)
from models.problem.instance import Instance, Solution

if TYPE_CHECKING:
    import pyvrp

METHOD = "pyvrp"

#: Default search time per instance, seconds.
DEFAULT_TIME_LIMIT = 1.0

IntArray = npt.NDArray[np.int64]


def problem_data(instance: Instance) -> tuple[pyvrp.ProblemData, IntArray]:
    """PyVRP's problem of ``instance`` and the task id of each client.

    Returns:
        (data, cand): client ``j`` of ``data`` is task ``cand[j]``; ``cand`` is
        :func:`classical.common.candidate_tasks` (may be empty).
    """
    import pyvrp

    cand = candidate_tasks(instance)
    dist = scaled_distances(instance, cand)  # [m + 1, m + 1], numpy only
    prizes = integer_prizes(instance, cand)
    points = np.vstack([instance.depot[None, :], instance.tasks[cand]]).tolist()
    data = pyvrp.ProblemData(
        locations=[pyvrp.Location(x, y) for x, y in points],
        clients=[
            pyvrp.Client(location=j + 1, prize=p, required=False)
            for j, p in enumerate(prizes.tolist())
        ],
        depots=[pyvrp.Depot(location=0)],
        vehicle_types=[pyvrp.VehicleType(num_available=instance.n_uavs, max_distance=DIST_SCALE)],
        # The stubs type the matrices as ``ndarray[int]``; an int64 2-D array is right.
        distance_matrices=[dist],  # type: ignore[list-item]
        duration_matrices=[np.zeros_like(dist)],  # type: ignore[list-item]
    )
    return data, cand


def _client_routes(
    data: pyvrp.ProblemData, cand: IntArray, routes: Sequence[Sequence[int]]
) -> pyvrp.Solution:
    """Our task routes as a PyVRP solution; tasks that are not clients are left out
    (they have no prize, or cannot be reached at all in scaled integers)."""
    import pyvrp

    client_of = {int(t): j for j, t in enumerate(cand.tolist())}
    return pyvrp.Solution(
        data, [[client_of[t] for t in r if t in client_of] for r in routes if len(r)]
    )


def _task_routes(best: pyvrp.Solution, cand: IntArray) -> list[list[int]]:
    # Client activity idx j is client j, which is task cand[j].
    return [[int(cand[a.idx]) for a in r if a.is_client()] for r in best.routes()]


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

    def iterate(self, init: pyvrp.Solution, deadline: float) -> pyvrp.Solution:
        """The iterated local search from ``init`` until ``time.perf_counter() >= deadline``."""
        from pyvrp import IteratedLocalSearch
        from pyvrp.stop import MaxRuntime

        algo = IteratedLocalSearch(self.data, self.pm, self.ls, init, self.params.ils)
        remaining = max(0.0, deadline - time.perf_counter())
        return algo.run(MaxRuntime(remaining), collect_stats=False, display=False).best

    def descend(self, init: pyvrp.Solution) -> pyvrp.Solution:
        """One exhaustive local search (no perturbation) to a local optimum."""
        return self.ls(init, self.pm.cost_evaluator(), exhaustive=True)


def _check_limit(time_limit: float) -> None:
    if not time_limit > 0:
        raise ValueError(f"time_limit must be > 0, got {time_limit}")


def solve_pyvrp(
    instance: Instance, time_limit: float = DEFAULT_TIME_LIMIT, seed: int = 0
) -> Solution:
    """Solve one instance with PyVRP's iterated local search from its own start.

    Args:
        time_limit: wall-clock seconds for the whole solve (see the module notes), > 0.
        seed: PyVRP's random seed.
    """
    _check_limit(time_limit)
    t0 = time.perf_counter()
    data, cand = problem_data(instance)
    routes: list[list[int]] = []
    if cand.size:
        search = _Search(data, seed)
        best = search.iterate(search.cold_start(), t0 + time_limit)
        if best.is_feasible():  # all clients are optional, so it always is
            routes = _task_routes(best, cand)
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
    data, cand = problem_data(instance)
    routes = [list(r) for r in start.routes]
    if cand.size:
        search = _Search(data, seed)
        init = _client_routes(data, cand, start.routes)
        # Descend first, as the cold start does from its random solution: the ILS
        # iterations only search around perturbed clients, so a start that is not
        # yet a local optimum wastes the short budgets (at N = 1000 a 0.1 s warm
        # ILS returned its start unchanged).
        best = search.descend(init)
        if time_limit is not None:
            best = search.iterate(best, t0 + time_limit)
        if best.is_feasible():
            routes = float_feasible(instance, _task_routes(best, cand), suffix)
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
