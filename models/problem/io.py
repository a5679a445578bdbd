"""JSON interchange formats for instances and solutions.

Instance object::

    {"name": str (optional), "depot": [x, y], "tasks": [[x, y], ...],
     "n_uavs": int, "max_distance": float or [float x n_uavs],
     "prizes": [float, ...] (optional, default all 1),
     "end_depot": [x, y] (optional, default the depot),
     "task_ids": [id, ...] (optional)}

``max_distance`` is one range for every UAV, or a list of one range per UAV
(``routes[k]`` is always UAV k's route). ``end_depot`` is where every route ends.

Solution object::

    {"name": str, "method": str, "routes": [[task index, ...] x n_uavs],
     "objective": number, "route_lengths": [float x n_uavs], "time_s": float (optional),
     "route_task_ids": [[id, ...] x n_uavs] (optional)}

Route indices are 0-based into ``tasks`` in visiting order; the depot is implicit at
both ends and an empty list is a UAV that stays home.

**Task ids.** ``task_ids`` gives each task the user's own id: one per task, all
strings or all integers, unique. ``routes`` stay 0-based indices whatever the
instance says (every tool and the checker read them); ``dldrl solve`` adds
``route_task_ids``, the same routes spelled in the instance's ids, when the instance
has ``task_ids``. The checker rejects a ``route_task_ids`` that disagrees with
``routes``. Files without these fields read and write exactly as before.

A file holds one object, a JSON list of objects, or, for a ``.jsonl`` path, JSON
Lines (one object per line, blank lines ignored). Writing uses JSON Lines for
``.jsonl`` paths and a JSON list otherwise.

**Chao's team orienteering files** (``.txt``: lines ``n N``, ``m V``, ``tmax D``,
then N lines ``x y score``; the first node is the start, the last the end) read
as instances too (:func:`load_chao`): task k is file node k + 1, prizes are the
scores and the name is the file's stem.

Files over a byte cap, or nested past a depth cap, are refused before parsing
(:mod:`models.input_limits`). Parsing is strict because these files are user input:
every problem raises :class:`~models.errors.InputError` whose message names the
file, the instance (index, name when it has one, and line for JSON Lines) and the field.
Python's :mod:`json` accepts the non-standard ``NaN``/``Infinity`` literals (and
turns ``1e999`` into ``inf``); those values reach the field checks below and are
rejected there as non-finite, so the message can name the field. Whether routes
are *feasible* (index range, duplicates, route count, length) is the checker's
job, not the parser's.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from models.errors import InputError
from models.files import atomic_write_text
from models.input_limits import check_json_depth, read_input_text
from models.problem.chao import is_chao_path, load_chao
from models.problem.instance import Instance, Solution, check_task_ids

PathLike = str | os.PathLike[str]

INSTANCE_KEYS = (
    "name",
    "depot",
    "end_depot",
    "tasks",
    "n_uavs",
    "max_distance",
    "prizes",
    "task_ids",
)
INSTANCE_REQUIRED = ("depot", "tasks", "n_uavs", "max_distance")
SOLUTION_KEYS = (
    "name",
    "method",
    "routes",
    "objective",
    "route_lengths",
    "time_s",
    "route_task_ids",
)
SOLUTION_REQUIRED = ("name", "method", "routes", "objective", "route_lengths")

_SHOW_LIMIT = 60


# ---------------------------------------------------------------------------
# Field checks. Each returns the clean Python value or raises InputError with
# "<where>: field '<field>' ...".
# ---------------------------------------------------------------------------


def _show(value: Any) -> str:
    """A short JSON-like rendering of a bad value for error messages."""
    try:
        text = json.dumps(value)
    except (TypeError, ValueError):
        text = repr(value)
    return text if len(text) <= _SHOW_LIMIT else text[: _SHOW_LIMIT - 3] + "..."


def _is_number(value: Any) -> bool:
    # bool is a subclass of int, but `true` is never a meaningful coordinate or count.
    return isinstance(value, int | float) and not isinstance(value, bool)


def _finite_number(value: Any, where: str, field: str) -> float:
    if not _is_number(value):
        raise InputError(f"{where}: field '{field}' must be a number, got {_show(value)}")
    number = float(value)
    if not math.isfinite(number):
        raise InputError(f"{where}: field '{field}' must be finite, got {_show(value)}")
    return number


def _point(value: Any, where: str, field: str) -> list[float]:
    if not isinstance(value, list) or len(value) != 2:
        raise InputError(f"{where}: field '{field}' must be [x, y], got {_show(value)}")
    for v in value:
        if not _is_number(v):
            raise InputError(
                f"{where}: field '{field}' must be [x, y] of numbers, got {_show(value)}"
            )
        if not math.isfinite(float(v)):
            raise InputError(
                f"{where}: field '{field}' has a non-finite coordinate (NaN or infinity): "
                f"{_show(value)}"
            )
    return [float(value[0]), float(value[1])]


def _number_list(value: Any, where: str, field: str) -> list[float]:
    if not isinstance(value, list):
        raise InputError(f"{where}: field '{field}' must be a list of numbers, got {_show(value)}")
    return [_finite_number(v, where, f"{field}[{i}]") for i, v in enumerate(value)]


def _string(value: Any, where: str, field: str) -> str:
    if not isinstance(value, str):
        raise InputError(f"{where}: field '{field}' must be a string, got {_show(value)}")
    return value


def _task_id(value: Any, where: str, field: str) -> str | int:
    # bool is an int subclass; `true` as an id is almost surely a column mix-up.
    if isinstance(value, str) or (isinstance(value, int) and not isinstance(value, bool)):
        return value
    raise InputError(f"{where}: field '{field}' must be a string or an integer, got {_show(value)}")


def _check_keys(
    d: Mapping[str, Any], where: str, allowed: Sequence[str], required: Sequence[str]
) -> None:
    unknown = [k for k in d if k not in allowed]
    if unknown:
        raise InputError(
            f"{where}: unknown field(s) {', '.join(repr(k) for k in unknown)}; "
            f"allowed fields are {', '.join(allowed)}"
        )
    missing = [k for k in required if k not in d]
    if missing:
        raise InputError(
            f"{where}: missing required field(s) {', '.join(repr(k) for k in missing)}"
        )


# ---------------------------------------------------------------------------
# Dict <-> dataclass
# ---------------------------------------------------------------------------


def instance_to_dict(instance: Instance) -> dict[str, Any]:
    """The JSON object of ``instance`` (floats are written exactly by ``json``).

    ``task_ids`` and ``end_depot`` are written only when the instance has them, and
    ``max_distance`` as a list only when the UAVs' ranges differ.
    """
    d: dict[str, Any] = {
        "name": instance.name,
        "depot": [float(v) for v in instance.depot],
        "tasks": [[float(x), float(y)] for x, y in instance.tasks],
        "n_uavs": int(instance.n_uavs),
        "max_distance": (
            float(instance.max_distance)
            if instance.uav_ranges is None
            else [float(r) for r in instance.uav_ranges]
        ),
        "prizes": [float(p) for p in instance.prizes],
    }
    if instance.end_depot is not None:
        d["end_depot"] = [float(v) for v in instance.end_depot]
    if instance.task_ids is not None:
        d["task_ids"] = list(instance.task_ids)
    return d


def instance_from_dict(d: Any, where: str, default_name: str = "") -> Instance:
    """Validate a parsed JSON object and build an :class:`Instance`.

    Args:
        d: the parsed object (anything; non-objects are rejected).
        where: context for error messages, e.g. ``"tasks.json, instance 3 ('foo')"``.
        default_name: the name to give an instance whose object has none.
    """
    if not isinstance(d, dict):
        raise InputError(f"{where}: expected an instance object, got {_show(d)}")
    _check_keys(d, where, INSTANCE_KEYS, INSTANCE_REQUIRED)
    name = _string(d["name"], where, "name") if "name" in d else ""
    depot = _point(d["depot"], where, "depot")
    raw_tasks = d["tasks"]
    if not isinstance(raw_tasks, list):
        raise InputError(f"{where}: field 'tasks' must be a list of [x, y], got {_show(raw_tasks)}")
    tasks = [_point(t, where, f"tasks[{i}]") for i, t in enumerate(raw_tasks)]
    n_uavs = d["n_uavs"]
    # 2.0 is rejected too: a float count usually means a unit or column mix-up upstream.
    if not isinstance(n_uavs, int) or isinstance(n_uavs, bool):
        raise InputError(f"{where}: field 'n_uavs' must be an integer, got {_show(n_uavs)}")
    if n_uavs < 1:
        raise InputError(f"{where}: field 'n_uavs' must be >= 1, got {n_uavs}")
    max_distance, uav_ranges = _ranges(d["max_distance"], n_uavs, where)
    end_depot = _point(d["end_depot"], where, "end_depot") if "end_depot" in d else None
    if "prizes" in d:
        prizes = _number_list(d["prizes"], where, "prizes")
        if len(prizes) != len(tasks):
            raise InputError(
                f"{where}: field 'prizes' has {len(prizes)} values for {len(tasks)} tasks"
            )
        negative = [i for i, p in enumerate(prizes) if p < 0]
        if negative:
            raise InputError(
                f"{where}: field 'prizes[{negative[0]}]' must be >= 0, got {prizes[negative[0]]}"
            )
    else:
        prizes = [1.0] * len(tasks)
    task_ids = None
    if "task_ids" in d:
        raw_ids = d["task_ids"]
        if not isinstance(raw_ids, list):
            raise InputError(
                f"{where}: field 'task_ids' must be a list of strings or integers, "
                f"got {_show(raw_ids)}"
            )
        ids = [_task_id(v, where, f"task_ids[{i}]") for i, v in enumerate(raw_ids)]
        task_ids = check_task_ids(ids, len(tasks), where)  # count, one kind, unique
    try:
        return Instance(
            depot=np.asarray(depot, dtype=np.float64),
            tasks=np.asarray(tasks, dtype=np.float64).reshape(-1, 2),
            n_uavs=n_uavs,
            max_distance=max_distance,
            prizes=np.asarray(prizes, dtype=np.float64),
            name=name or default_name,
            task_ids=task_ids,
            end_depot=None if end_depot is None else np.asarray(end_depot, dtype=np.float64),
            uav_ranges=uav_ranges,
        )
    except InputError as exc:  # a check Instance makes that this parser missed
        raise InputError(f"{where}: {exc}") from exc


def _ranges(value: Any, n_uavs: int, where: str) -> tuple[float, tuple[float, ...] | None]:
    """``(max_distance, uav_ranges)`` from a ``max_distance`` field: a number or a list."""
    if isinstance(value, list):
        ranges = _number_list(value, where, "max_distance")
        if len(ranges) != n_uavs:
            raise InputError(
                f"{where}: field 'max_distance' has {len(ranges)} ranges for {n_uavs} UAVs "
                "(give one number, or one range per UAV)"
            )
        for k, r in enumerate(ranges):
            if r <= 0:
                raise InputError(f"{where}: field 'max_distance[{k}]' must be > 0, got {_show(r)}")
        return max(ranges), tuple(ranges)
    max_distance = _finite_number(value, where, "max_distance")
    if max_distance <= 0:
        raise InputError(f"{where}: field 'max_distance' must be > 0, got {_show(max_distance)}")
    return max_distance, None


def solution_to_dict(solution: Solution) -> dict[str, Any]:
    """The JSON object of ``solution``; numpy scalars become plain ints and floats.

    ``route_task_ids`` is written only when the solution has them.
    """
    d: dict[str, Any] = {
        "name": solution.name,
        "method": solution.method,
        "routes": [[int(t) for t in route] for route in solution.routes],
        "objective": float(solution.objective),
        "route_lengths": [float(x) for x in solution.route_lengths],
        "time_s": float(solution.time_s),
    }
    if solution.route_task_ids is not None:
        d["route_task_ids"] = [list(route) for route in solution.route_task_ids]
    return d


def solution_from_dict(d: Any, where: str) -> Solution:
    """Validate a parsed JSON object and build a :class:`Solution`.

    Only types are checked here; whether the routes are feasible for their
    instance is :func:`models.problem.checker.check_solution`'s job.
    """
    if not isinstance(d, dict):
        raise InputError(f"{where}: expected a solution object, got {_show(d)}")
    _check_keys(d, where, SOLUTION_KEYS, SOLUTION_REQUIRED)
    name = _string(d["name"], where, "name")
    method = _string(d["method"], where, "method")
    raw_routes = d["routes"]
    if not isinstance(raw_routes, list):
        raise InputError(
            f"{where}: field 'routes' must be a list of lists of task indices, "
            f"got {_show(raw_routes)}"
        )
    routes: list[tuple[int, ...]] = []
    for r, route in enumerate(raw_routes):
        if not isinstance(route, list):
            raise InputError(
                f"{where}: field 'routes[{r}]' must be a list of task indices, got {_show(route)}"
            )
        for p, t in enumerate(route):
            if not isinstance(t, int) or isinstance(t, bool):
                raise InputError(
                    f"{where}: field 'routes[{r}][{p}]' must be an integer task index, "
                    f"got {_show(t)}"
                )
        routes.append(tuple(route))
    objective = _finite_number(d["objective"], where, "objective")
    lengths = _number_list(d["route_lengths"], where, "route_lengths")
    time_s = _finite_number(d["time_s"], where, "time_s") if "time_s" in d else 0.0
    if time_s < 0:
        raise InputError(f"{where}: field 'time_s' must be >= 0, got {time_s}")
    route_task_ids = None
    if "route_task_ids" in d:
        raw = d["route_task_ids"]
        if not isinstance(raw, list) or not all(isinstance(r, list) for r in raw):
            raise InputError(
                f"{where}: field 'route_task_ids' must be a list of lists of task ids, "
                f"got {_show(raw)}"
            )
        route_task_ids = tuple(
            tuple(_task_id(t, where, f"route_task_ids[{r}][{p}]") for p, t in enumerate(route))
            for r, route in enumerate(raw)
        )
    return Solution(
        name=name,
        method=method,
        routes=tuple(routes),
        objective=objective,
        route_lengths=tuple(lengths),
        time_s=time_s,
        route_task_ids=route_task_ids,
    )


# ---------------------------------------------------------------------------
# Files
# ---------------------------------------------------------------------------


class _DuplicateKeyError(ValueError):
    pass


def _no_duplicates(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    # json keeps the last of repeated keys silently; a repeated field is a mistake.
    out: dict[str, Any] = {}
    for k, v in pairs:
        if k in out:
            raise _DuplicateKeyError(k)
        out[k] = v
    return out


def _decode(text: str, where: str) -> Any:
    check_json_depth(text, where)  # before json recurses (models/input_limits.py)
    try:
        return json.loads(text, object_pairs_hook=_no_duplicates)
    except json.JSONDecodeError as exc:
        raise InputError(
            f"{where}: invalid JSON at line {exc.lineno}, column {exc.colno}: {exc.msg}"
        ) from exc
    except _DuplicateKeyError as exc:
        raise InputError(f"{where}: field {exc.args[0]!r} appears more than once") from exc


def _is_jsonl(path: PathLike) -> bool:
    return Path(path).suffix.lower() == ".jsonl"


def _read_records(path: PathLike, what: str) -> list[tuple[Any, int | None]]:
    """The objects of a file as ``(object, line number or None)``, in order."""
    p = Path(path)
    text = read_input_text(p)  # within the byte cap, UTF-8
    if _is_jsonl(p):
        records: list[tuple[Any, int | None]] = []
        for lineno, line in enumerate(text.splitlines(), start=1):
            if not line.strip():
                continue
            value = _decode(line, f"{p}, line {lineno}")
            if not isinstance(value, dict):
                raise InputError(
                    f"{p}, line {lineno}: each line must be one JSON object, got {_show(value)}"
                )
            records.append((value, lineno))
        if not records:
            raise InputError(f"{p}: file is empty (no {what} objects)")
        return records
    if not text.strip():
        raise InputError(f"{p}: file is empty (no {what} objects)")
    value = _decode(text, str(p))
    if isinstance(value, dict):
        return [(value, None)]
    if isinstance(value, list):
        if not value:
            raise InputError(f"{p}: the list holds no {what} objects")
        for i, item in enumerate(value):
            if not isinstance(item, dict):
                raise InputError(
                    f"{p}, {what} {i}: list items must be JSON objects, got {_show(item)}"
                )
        return [(item, None) for item in value]
    raise InputError(
        f"{p}: the top-level value must be a {what} object or a list of them, got {_show(value)}"
    )


def _where(path: PathLike, what: str, index: int, d: Mapping[str, Any], line: int | None) -> str:
    where = f"{Path(path)}, "
    if line is not None:
        where += f"line {line}, "
    where += f"{what} {index}"
    name = d.get("name")
    if isinstance(name, str) and name:
        where += f" ({name!r})"
    return where


def _write_records(path: PathLike, records: Iterable[dict[str, Any]]) -> None:
    p = Path(path)
    # allow_nan=False: NaN/Infinity are not JSON; other tools would reject the file.
    lines = [json.dumps(r, allow_nan=False) for r in records]
    text = "".join(line + "\n" for line in lines) if _is_jsonl(p) else _json_list(lines)
    atomic_write_text(p, text)  # an interrupted run never leaves a truncated file


def _json_list(lines: list[str]) -> str:
    # One object per line inside the list: valid JSON that still diffs and greps well.
    if not lines:
        return "[]\n"
    return "[\n" + ",\n".join(lines) + "\n]\n"


def load_instances(path: PathLike) -> list[Instance]:
    """Read and validate the instances of a ``.json`` or ``.jsonl`` file, or the one
    instance of a Chao TOP ``.txt`` file (:mod:`models.problem.chao`).

    An instance without a name is named ``"<file stem>#<index>"`` (0-based index).

    Raises:
        InputError: for any malformed content, naming file, instance and field.
        FileNotFoundError, IsADirectoryError, PermissionError: from opening ``path``.
    """
    if is_chao_path(path):
        return [load_chao(path)]
    stem = Path(path).stem
    return [
        instance_from_dict(d, _where(path, "instance", i, d, line), default_name=f"{stem}#{i}")
        for i, (d, line) in enumerate(_read_records(path, "instance"))
    ]


def save_instances(path: PathLike, instances: Iterable[Instance]) -> None:
    """Write instances as JSON Lines for ``.jsonl`` paths, a JSON list otherwise.

    Writing no instances is allowed, but :func:`load_instances` rejects the
    resulting empty file: an empty input is almost always a mistake upstream.
    """
    _write_records(path, (instance_to_dict(inst) for inst in instances))


def load_solutions(path: PathLike) -> list[Solution]:
    """Read and validate the solutions of a ``.json`` or ``.jsonl`` file (types only)."""
    return [
        solution_from_dict(d, _where(path, "solution", i, d, line))
        for i, (d, line) in enumerate(_read_records(path, "solution"))
    ]


def save_solutions(path: PathLike, solutions: Iterable[Solution]) -> None:
    """Write solutions as JSON Lines for ``.jsonl`` paths, a JSON list otherwise."""
    _write_records(path, (solution_to_dict(s) for s in solutions))
