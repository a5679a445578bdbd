"""Expert labels for imitation: what a teacher's solution says each layer should do.

A teacher (PyVRP, any classical method, or DL-DRL refined by PyVRP) returns one
route per UAV. From those routes this module derives

- the **allocation label** of an instance: the UAV of every task, -1 where no route
  visits it (:func:`allocation_from_routes`), optionally with each unvisited task
  given the UAV of its nearest visited task (:func:`fill_unvisited`);
- the **UAV alignment** of a label to a reference allocation. The fleet is
  homogeneous, so which UAV the teacher calls 0 is arbitrary; a fixed canonical
  naming (first appearance along the task order) makes the target jump between
  similar instances and collapsed the policy in the issue's probe. Instead the
  teacher's UAVs are renamed to best match the policy's own greedy allocation
  (:func:`align_to_reference`, a Hungarian assignment on task overlap), or every
  renaming is scored and the cheapest taken (:func:`relabelings`, in the loss);
- the **route actions** of a lower-layer subset: a route's task ids as the 1-based
  slots of that subset (:func:`route_slots`).

Pure numpy/scipy: no torch state, no I/O.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt
from scipy.optimize import linear_sum_assignment

__all__ = [
    "MAX_PERMUTATION_UAVS",
    "align_to_reference",
    "allocation_from_routes",
    "fill_unvisited",
    "relabelings",
    "route_slots",
]

IntArray = npt.NDArray[np.int64]

#: The permutation alignment scores all V! renamings; beyond 6 UAVs (720) that is
#: more forward passes than a training step is worth, so it is refused.
MAX_PERMUTATION_UAVS = 6


def allocation_from_routes(n_tasks: int, routes: Sequence[Sequence[int]]) -> IntArray:
    """[N] int64: the index of the route that visits each task, -1 for unvisited ones.

    Raises:
        ValueError: a task id outside 0..N-1, or a task in two routes (or twice in one).
    """
    uav = np.full(n_tasks, -1, dtype=np.int64)
    for v, route in enumerate(routes):
        for t in route:
            t = int(t)
            if not 0 <= t < n_tasks:
                raise ValueError(f"route {v}: task {t} is outside 0..{n_tasks - 1}")
            if uav[t] == v:
                raise ValueError(f"task {t} is visited twice in route {v}")
            if uav[t] >= 0:
                raise ValueError(f"task {t} is visited twice: in two routes ({uav[t]} and {v})")
            uav[t] = v
    return uav


def fill_unvisited(tasks: npt.ArrayLike, uav: npt.ArrayLike) -> IntArray:
    """``uav`` [N] with every -1 replaced by the UAV of the nearest visited task.

    ``tasks``: [N, 2] coordinates. Ties go to the lowest task index. With no visited
    task at all every task goes to UAV 0 (there is nothing to be near).
    """
    xy = np.asarray(tasks, dtype=np.float64)
    out = np.array(uav, dtype=np.int64, copy=True)
    visited = np.flatnonzero(out >= 0)
    missing = np.flatnonzero(out < 0)
    if missing.size == 0:
        return out
    if visited.size == 0:
        out[:] = 0
        return out
    d = np.linalg.norm(xy[missing, None, :] - xy[None, visited, :], axis=-1)
    out[missing] = out[visited[d.argmin(axis=1)]]
    return out


def align_to_reference(label: npt.ArrayLike, reference: npt.ArrayLike, n_uavs: int) -> IntArray:
    """Rename the label's UAVs to agree with ``reference`` on as many tasks as possible.

    label, reference: [B, N] UAV indices in 0..V-1 (label -1 = unvisited, kept as -1).
    Returns the renamed labels [B, N]. The renaming of each instance is a permutation
    of the V UAVs (a linear assignment maximising the tasks both put on the same
    UAV), so the routes stay whole: only their names change.
    """
    lab = np.asarray(label, dtype=np.int64)
    ref = np.asarray(reference, dtype=np.int64)
    if lab.shape != ref.shape or lab.ndim != 2:
        raise ValueError(f"label {lab.shape} and reference {ref.shape} must both be [B, N]")
    v = n_uavs
    out = np.full_like(lab, -1)
    for b in range(lab.shape[0]):
        seen = lab[b] >= 0
        overlap = np.zeros((v, v), dtype=np.int64)  # [label uav, reference uav]
        np.add.at(overlap, (lab[b, seen], ref[b, seen]), 1)
        rows, cols = linear_sum_assignment(overlap, maximize=True)
        rename = np.empty(v, dtype=np.int64)
        rename[rows] = cols
        out[b, seen] = rename[lab[b, seen]]
    return out


def relabelings(n_uavs: int) -> IntArray:
    """[V!, V] every renaming of V UAVs (row p maps UAV u to ``out[p, u]``)."""
    if not 1 <= n_uavs <= MAX_PERMUTATION_UAVS:
        raise ValueError(
            f"the permutation alignment scores all V! renamings; it is for "
            f"V <= {MAX_PERMUTATION_UAVS}, got V = {n_uavs} (use the policy alignment)"
        )
    return np.array(list(itertools.permutations(range(n_uavs))), dtype=np.int64)


def route_slots(task_ids: npt.ArrayLike, route: Sequence[int], steps: int) -> IntArray:
    """[steps] int64: ``route`` (task ids in visiting order) as the 1-based slots of a
    subset whose slot k holds task ``task_ids[k]`` (-1 = padding), then zeros.

    Raises:
        ValueError: a route task that is not in the subset, or a route longer than
            ``steps``.
    """
    ids = np.asarray(task_ids, dtype=np.int64)
    slot_of = {int(t): k + 1 for k, t in enumerate(ids) if t >= 0}
    if len(route) > steps:
        raise ValueError(f"a route of {len(route)} tasks does not fit {steps} steps")
    out = np.zeros(steps, dtype=np.int64)
    for i, t in enumerate(route):
        slot = slot_of.get(int(t))
        if slot is None:
            raise ValueError(f"route task {int(t)} is not in this subset")
        out[i] = slot
    return out
