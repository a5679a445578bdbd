"""The teacher whose solutions the layers imitate, and the label shards it writes.

A :class:`Teacher` is any method of :func:`pipeline.solvers.solve`: PyVRP at a
budget (the default), another classical method, or our own DL-DRL refined by PyVRP
for ``refine_time`` seconds, so that a better model makes a better teacher. Every
solution passes the checker before it becomes a label; one that fails stops the
shard with an error naming the instance (a label is never silently dropped).

The two shard builders are frozen dataclasses, so that Ray pickles them to the
label workers (:mod:`workers.label_worker`), which import nothing of the pipeline
themselves. The same builder and index give the same table on any worker.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
import pyarrow as pa
import torch

from classical.pyvrp_solver import solve_pyvrp
from models.errors import InputError
from models.lower.subproblems import Subproblem
from models.problem.checker import check_solution
from models.problem.generate import uniform_coords
from models.problem.instance import Instance, Solution
from models.training.lower_data import ShardSpec, rollout_subsets
from models.upper.allocation_model import UpperModelConfig
from models.upper.fleet_model import build_upper
from pipeline.solvers import METHODS, MODEL_METHODS, SolveOptions, solve
from storage.label_store import instance_label_table, subset_label_table
from storage.subset_store import shard_table, table_to_subproblems

__all__ = ["InstanceLabelShard", "SubsetLabelShard", "Teacher", "solve_checked"]


@dataclass(frozen=True)
class Teacher:
    """A solver as a teacher: ``method`` with ``time_limit`` seconds per instance
    (None: the method's own default), ``model`` for a learned method, and
    ``refine_time`` > 0 to warm-start PyVRP from the method's solution for that long."""

    method: str = "pyvrp"
    time_limit: float | None = 0.1
    model: str | None = None
    refine_time: float | None = None
    seed: int = 0
    #: PyVRP only: stop after this many iterations instead of at the time limit, so
    #: that the labels depend on the seed alone (every worker writes the same shard).
    iterations: int | None = None

    def __post_init__(self) -> None:
        if self.iterations is not None:
            if type(self.iterations) is not int or self.iterations < 1:
                raise InputError(
                    f"teacher: iterations must be an integer >= 1, got {self.iterations!r}"
                )
            if self.method != "pyvrp" or self.refine_time:
                raise InputError("teacher: iterations apply to method pyvrp without refine")
        if self.method not in METHODS:
            raise InputError(
                f"teacher: unknown method {self.method!r}; known: {', '.join(sorted(METHODS))}"
            )
        if self.method in MODEL_METHODS and not self.model:
            raise InputError(f"teacher: method {self.method} needs a model")
        for name in ("time_limit", "refine_time"):
            value = getattr(self, name)
            if value is not None and not (
                isinstance(value, int | float) and math.isfinite(value) and value > 0
            ):
                raise InputError(f"teacher: {name} must be a number > 0, got {value!r}")
        self.options()  # every other check of the method's options, up front

    def options(self) -> SolveOptions:
        return SolveOptions(
            method=self.method,
            model=self.model,
            time_limit=self.time_limit,
            seed=self.seed,
            refine="pyvrp" if self.refine_time else None,
            refine_time=self.refine_time or 1.0,
        )

    def describe(self) -> str:
        if self.iterations is not None:
            return f"{self.method} {self.iterations} iterations"
        budget = f" {self.time_limit:g} s" if self.time_limit else ""
        refine = f" -> pyvrp {self.refine_time:g} s" if self.refine_time else ""
        return f"{self.method}{budget}{refine}"


def solve_checked(instances: list[Instance], teacher: Teacher) -> list[tuple[Solution, float]]:
    """Each instance's teacher solution and the seconds it took, checked.

    Raises:
        RuntimeError: a solution fails the checker (the message names the instance).
    """
    options = teacher.options()
    out = []
    for inst in instances:
        t0 = time.perf_counter()
        if teacher.iterations is not None:
            # A generous wall limit: the iteration count is what stops the search.
            sol = solve_pyvrp(inst, 3600.0, teacher.seed, teacher.iterations)
        else:
            (sol,) = solve([inst], options)
        seconds = time.perf_counter() - t0
        result = check_solution(inst, sol)
        if not result.feasible:
            raise RuntimeError(
                f"teacher {teacher.describe()}: its solution of {inst.name!r} fails the "
                f"checker: {'; '.join(result.errors)}"
            )
        out.append((sol, seconds))
    return out


@dataclass(frozen=True)
class InstanceLabelShard:
    """Builds shard ``index`` of instance labels: the uniform instances
    ``index * per_shard ..`` of ``seed`` (the training generator), solved by ``teacher``."""

    teacher: Teacher
    seed: int
    instances: int
    per_shard: int
    n_tasks: int
    n_uavs: int
    max_distance: float = 2.0

    @property
    def shards(self) -> int:
        return -(-self.instances // self.per_shard)

    def instance_range(self, index: int) -> tuple[int, int]:
        start = index * self.per_shard
        return start, min(start + self.per_shard, self.instances)

    def __call__(self, index: int) -> pa.Table:
        start, stop = self.instance_range(index)
        coords = uniform_coords(self.seed, start, stop - start, self.n_tasks)
        instances = [
            Instance(c[0], c[1:], self.n_uavs, self.max_distance, name=f"s{self.seed}-{start + k}")
            for k, c in enumerate(coords)
        ]
        solved = solve_checked(instances, self.teacher)
        return instance_label_table(
            list(range(start, stop)),
            coords,
            [self.max_distance] * len(instances),
            [s.routes for s, _ in solved],
            [s.objective for s, _ in solved],
            [t for _, t in solved],
        )


@dataclass(frozen=True)
class SubsetLabelShard:
    """Builds shard ``index`` of subset labels: the upper policy (``upper_config``
    with ``upper_weights``) allocates the instances of ``spec_of(index)`` as it does
    in training (``decode``), and ``teacher`` routes every UAV's subset alone."""

    teacher: Teacher
    upper_config: UpperModelConfig
    upper_weights: dict[str, torch.Tensor] = field(repr=False)
    seed: int
    instances: int
    per_shard: int
    n_tasks: int
    max_distance: float = 2.0
    decode: str = "greedy"

    @property
    def shards(self) -> int:
        return -(-self.instances // self.per_shard)

    def spec(self, index: int) -> ShardSpec:
        start = index * self.per_shard
        count = min(self.per_shard, self.instances - start)
        return ShardSpec(
            index, self.seed, start, count, self.n_tasks, self.max_distance, self.decode
        )

    def __call__(self, index: int) -> pa.Table:
        upper = build_upper(self.upper_config)
        upper.load_state_dict(self.upper_weights)
        spec = self.spec(index)
        subsets = rollout_subsets(upper.eval(), spec, "compact")
        table = shard_table(subsets, spec.start, subsets.size // spec.count)
        subs = table_to_subproblems(table, f"label shard {index}")
        routes = [_subset_route(s, self.teacher, f"s{self.seed}-{k}") for k, s in enumerate(subs)]
        return subset_label_table(table, routes)


def _subset_route(sub: Subproblem, teacher: Teacher, name: str) -> tuple[int, ...]:
    """The teacher's single-UAV route of ``sub``, as task ids of its source instance."""
    if sub.tasks.shape[0] == 0:
        return ()
    inst = Instance(
        np.asarray(sub.depot),
        np.asarray(sub.tasks),
        1,
        float(sub.max_distance),
        prizes=np.asarray(sub.prizes, dtype=np.float64),
        name=name,
    )
    ((sol, _),) = solve_checked([inst], teacher)
    ids = np.asarray(sub.task_ids)
    return tuple(int(ids[t]) for t in sol.routes[0])


def label_dataset_id(kind: str, build: InstanceLabelShard | SubsetLabelShard, tag: str = "") -> str:
    """The store name of a label dataset: what it holds, readable, plus a digest of the
    builder's settings (teacher included), so a changed teacher never reuses old shards.
    ``tag`` tells apart subset labels of different upper policies."""
    import hashlib

    spec = repr(
        {k: v for k, v in vars(build).items() if k not in ("upper_weights", "upper_config")}
    )
    digest = hashlib.sha256((spec + tag).encode()).hexdigest()[:10]
    n = build.n_tasks
    v = build.n_uavs if isinstance(build, InstanceLabelShard) else build.upper_config.n_uavs
    return f"{kind}-n{n}-v{v}-s{build.seed}-k{build.instances}-{digest}"
