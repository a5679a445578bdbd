"""The multi-UAV task scheduling problem (paper Section III) as plain data.

An instance is a depot and N tasks in the plane, V homogeneous UAVs and a maximum
flight distance D. A solution gives every UAV a route: a sequence of task indices,
flown depot -> tasks -> depot, whose Euclidean length must not exceed D. Each task
may be executed at most once. The objective, to be *maximised*, is the total prize
of the executed tasks; with the default unit prizes it is the number of executed
tasks, eq. (1) of the paper.

These classes hold validated numpy data and nothing else; parsing lives in
:mod:`models.problem.io` and feasibility in :mod:`models.problem.checker`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]


class InputError(ValueError):
    """Bad user input. The message names the instance (or file) and the field."""


@dataclass(frozen=True)
class Instance:
    """One problem instance.

    Attributes:
        depot: [2] float64 coordinates of the depot.
        tasks: [n_tasks, 2] float64 task coordinates (any unit; n_tasks may be 0).
        n_uavs: V >= 1, the number of homogeneous UAVs.
        max_distance: D > 0, the longest route a UAV may fly (same unit as coords).
        prizes: [n_tasks] float64 non-negative prizes; all ones by default.
        name: a label used in error messages and solution files.
    """

    depot: FloatArray
    tasks: FloatArray
    n_uavs: int
    max_distance: float
    prizes: FloatArray = field(default_factory=lambda: np.zeros(0))
    name: str = ""

    def __post_init__(self) -> None:
        where = f"instance {self.name!r}" if self.name else "instance"
        depot = np.asarray(self.depot, dtype=np.float64)
        tasks = np.asarray(self.tasks, dtype=np.float64)
        if tasks.size == 0:
            tasks = tasks.reshape(0, 2)
        if depot.shape != (2,):
            raise InputError(f"{where}: field 'depot' must be [x, y], got shape {depot.shape}")
        if tasks.ndim != 2 or tasks.shape[1] != 2:
            raise InputError(
                f"{where}: field 'tasks' must be a list of [x, y], got shape {tasks.shape}"
            )
        if not np.all(np.isfinite(depot)):
            raise InputError(f"{where}: field 'depot' has a NaN or infinite coordinate")
        if not np.all(np.isfinite(tasks)):
            bad = int(np.argwhere(~np.isfinite(tasks))[0, 0])
            raise InputError(f"{where}: field 'tasks' item {bad} has a NaN or infinite coordinate")
        if isinstance(self.n_uavs, bool) or not isinstance(self.n_uavs, int | np.integer):
            raise InputError(f"{where}: field 'n_uavs' must be an integer, got {self.n_uavs!r}")
        if self.n_uavs < 1:
            raise InputError(f"{where}: field 'n_uavs' must be >= 1, got {self.n_uavs}")
        d = float(self.max_distance)
        if not np.isfinite(d) or d <= 0:
            raise InputError(f"{where}: field 'max_distance' must be finite and > 0, got {d}")
        prizes = np.asarray(self.prizes, dtype=np.float64).reshape(-1)
        if prizes.size == 0 and tasks.shape[0] > 0:
            prizes = np.ones(tasks.shape[0])
        if prizes.shape != (tasks.shape[0],):
            raise InputError(
                f"{where}: field 'prizes' has {prizes.shape[0]} values for {tasks.shape[0]} tasks"
            )
        if not np.all(np.isfinite(prizes)) or np.any(prizes < 0):
            raise InputError(f"{where}: field 'prizes' must be finite and >= 0")
        depot.setflags(write=False)
        tasks.setflags(write=False)
        prizes.setflags(write=False)
        object.__setattr__(self, "depot", depot)
        object.__setattr__(self, "tasks", tasks)
        object.__setattr__(self, "prizes", prizes)
        object.__setattr__(self, "n_uavs", int(self.n_uavs))
        object.__setattr__(self, "max_distance", d)

    @property
    def n_tasks(self) -> int:
        return int(self.tasks.shape[0])

    def __reduce__(self) -> tuple[type[Instance], tuple[object, ...]]:
        # Rebuild through __init__: pickle restores numpy arrays writeable, which
        # would make an unpickled instance (in a Ray worker, say) mutable.
        return (
            Instance,
            (self.depot, self.tasks, self.n_uavs, self.max_distance, self.prizes, self.name),
        )

    def with_name(self, name: str) -> Instance:
        return Instance(self.depot, self.tasks, self.n_uavs, self.max_distance, self.prizes, name)


@dataclass(frozen=True)
class Solution:
    """Routes for one instance, in the JSON solution format.

    Attributes:
        routes: one tuple of 0-based task indices per UAV, in visiting order; the
            depot is implicit at both ends and an empty tuple is a UAV that stays home.
        objective: the total prize the method claims to collect.
        route_lengths: the length of each route, as the method computed it.
        time_s: wall-clock seconds spent on this instance.
    """

    name: str
    method: str
    routes: tuple[tuple[int, ...], ...]
    objective: float
    route_lengths: tuple[float, ...]
    time_s: float = 0.0
