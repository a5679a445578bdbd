"""Map real-unit instances to the unit square the models were trained on.

The models see instances in about [0, 1]^2 (paper Section V-A). A real instance is
translated so the bounding box of the depots and tasks starts at the origin and then every
coordinate *and* every range are multiplied by one factor
``s = 1 / extent``, ``extent`` being the longer side of that box. A single factor
scales every route length by exactly ``s``, so feasibility is unchanged (up to
float round-off, which the checker's tolerance covers). When the box is a point
(no tasks, or all tasks on the depot) ``s = 2 / D`` so that ``D`` becomes 2, the
training distance.

:func:`normalise_to_range` shows an instance to a model as that model was trained:
``s = D_train / D``, so the scaled range is the training range, whenever the tasks
then fit in [0, 1]^2. Scaling by the extent instead shows a UAV's subset that spans
half the square with D = 4 to a model trained at D = 2, and the model, which has
never seen so much range for so small a spread, stops early. The box keeps its place
where it already lies inside the square (a subset cut from a unit-square instance is
then shown exactly where DL-DRL's lower layer saw it) and otherwise moves the least
distance into it. When the scaled box is longer than 1 it falls back to
:func:`normalise`; at a box of exactly 1 both scale alike, so the scale
``min(D_train / D, 1 / extent)`` is continuous.

Route indices are unchanged by normalisation, so a solution found on the
normalised instance is a solution of the original one; :func:`restore_solution`
recomputes its objective and lengths in the original units.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from models.errors import InputError
from models.problem.checker import evaluate_routes
from models.problem.instance import Instance, Solution


def normalise(instance: Instance) -> tuple[Instance, float]:
    """The normalised copy of ``instance`` and the scale factor ``s`` applied.

    Returns:
        (normalised, s): ``normalised`` has depot [2] and tasks [n_tasks, 2] in
        [0, 1]^2 with ``max_distance * s`` (each UAV range * s, the end depot
        moved with the rest); prizes, ``n_uavs``, name and task ids are unchanged.

    Raises:
        InputError: if the extent is so small that ``s`` overflows.
    """
    points = np.vstack([instance.depot[None, :], instance.end[None, :], instance.tasks])
    lo = points.min(axis=0)
    extent = float((points.max(axis=0) - lo).max())
    s = 1.0 / extent if extent > 0 else 2.0 / instance.max_distance
    max_distance = instance.max_distance * s
    if not (np.isfinite(s) and np.isfinite(max_distance) and max_distance > 0):
        where = f"instance {instance.name!r}" if instance.name else "instance"
        raise InputError(
            f"{where}: cannot normalise: extent {extent:g} and max_distance "
            f"{instance.max_distance:g} give scale factor {s:g}"
        )
    normalised = Instance(
        depot=(instance.depot - lo) * s,
        tasks=(instance.tasks - lo) * s,
        n_uavs=instance.n_uavs,
        max_distance=max_distance,
        prizes=instance.prizes,
        name=instance.name,
        task_ids=instance.task_ids,
        end_depot=None if instance.end_depot is None else (instance.end_depot - lo) * s,
        uav_ranges=None if instance.uav_ranges is None else tuple(instance.ranges * s),
    )
    return normalised, s


#: The range of every shipped model's training instances (paper Section V-A).
DEFAULT_TRAIN_DISTANCE = 2.0


def normalise_to_range(
    instance: Instance, train_distance: float = DEFAULT_TRAIN_DISTANCE
) -> tuple[Instance, float]:
    """``instance`` scaled so that its range is ``train_distance``, where it then fits.

    Returns:
        (normalised, s) as from :func:`normalise`: with ``s = train_distance /
        max_distance`` when the scaled bounding box of depot, end depot and tasks
        is at most 1 on each side, the box translated into [0, 1]^2 (kept in
        place where it already lies inside); otherwise :func:`normalise`'s.

    Raises:
        InputError: if ``train_distance`` is not a finite number > 0, or ``s``
            overflows.
    """
    where = f"instance {instance.name!r}" if instance.name else "instance"
    if not (np.isfinite(train_distance) and train_distance > 0):
        raise InputError(f"{where}: train_distance must be finite and > 0, got {train_distance}")
    s = train_distance / instance.max_distance
    if not np.isfinite(s):
        raise InputError(
            f"{where}: cannot normalise: max_distance {instance.max_distance:g} and "
            f"train_distance {train_distance:g} give scale factor {s:g}"
        )
    points = np.vstack([instance.depot[None, :], instance.end[None, :], instance.tasks])
    lo = points.min(axis=0)
    width = (points.max(axis=0) - lo) * s
    if float(width.max()) > 1.0:
        return normalise(instance)
    # Subtract lo before scaling, as normalise does, so far-off real coordinates
    # (UTM metres) keep their precision; the corner is where the box's min corner goes.
    corner = np.clip(lo * s, 0.0, 1.0 - width)
    normalised = Instance(
        depot=(instance.depot - lo) * s + corner,
        tasks=(instance.tasks - lo) * s + corner,
        n_uavs=instance.n_uavs,
        max_distance=instance.max_distance * s,
        prizes=instance.prizes,
        name=instance.name,
        task_ids=instance.task_ids,
        end_depot=None if instance.end_depot is None else (instance.end_depot - lo) * s + corner,
        uav_ranges=None if instance.uav_ranges is None else tuple(instance.ranges * s),
    )
    return normalised, s


def restore_solution(original: Instance, solution: Solution) -> Solution:
    """``solution`` (found on the normalised instance) with its objective and route
    lengths recomputed on ``original``, in the original units."""
    objective, lengths = evaluate_routes(original, solution.routes)
    return dataclasses.replace(solution, objective=objective, route_lengths=lengths)
