"""Run an evaluation grid: instances, the per-cell cache, solving and checking.

Every cell (one column on one (V, N) instance set) solves through the solver
registry (:func:`pipeline.solvers.solve`, as ``dldrl solve`` does) with the column's
:class:`~pipeline.solvers.SolveOptions`; ``milp`` calls
:func:`classical.milp.solve_milp` directly so that its proven bound reaches the
cache. Every solution then goes through :func:`models.problem.checker.check_solution`:
the objective recorded is the checker's, and a cell with any rejected solution is an
error, not a number.

Classical methods (``ortools``, ``pyvrp``, ``kmeans-vnd``, ``milp``) solve one
instance per task, over a process pool of ``workers`` processes when ``workers > 1``;
learned methods solve the whole set in one batched call in this process. Times are
each solution's ``time_s``: the wall-clock seconds of its own solve (for batched
methods, a batch's wall-clock time shared equally by its instances).

A finished cell is written to ``OUT/cells/<key>.json``, where the key hashes the
column's settings, (V, N) and the instance set's content; a rerun loads finished
cells instead of solving them again, so an interrupted grid continues where it stopped.
"""

from __future__ import annotations

import contextlib
import dataclasses
import glob
import hashlib
import json
import logging
import math
import multiprocessing
import time
from collections.abc import Iterator, Sequence
from concurrent.futures import Executor, Future, ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from tqdm import tqdm

from models.errors import InputError
from models.files import atomic_write_text
from models.input_limits import loads_json, read_input_text
from models.problem.checker import check_solution
from models.problem.generate import generate_instances
from models.problem.instance import Instance, Solution
from models.problem.io import load_instances, save_solutions
from models.problem.missions import mission_instances
from pipeline.evaluation.grid import Column, GridConfig

log = logging.getLogger(__name__)

#: Bumped when the cache file layout changes; older files are recomputed.
CACHE_VERSION = 1

#: Problems listed per failed cell (the rest are counted).
_MAX_ERRORS = 5


@dataclass(frozen=True)
class InstanceSet:
    """The test instances of one (V, N) and where they came from."""

    v: int
    n: int
    instances: list[Instance]
    fingerprint: str
    source: str


def fingerprint(instances: Sequence[Instance]) -> str:
    """sha256 of the instances' content (names, V, D, coordinates, prizes)."""
    h = hashlib.sha256()
    for inst in instances:
        h.update(f"{inst.name}|{inst.n_uavs}|{inst.max_distance!r}|".encode())
        for arr in (inst.depot, inst.tasks, inst.prizes):
            h.update(arr.tobytes())
        # Only when present, so the paper's instances keep their fingerprints (and caches).
        if inst.end_depot is not None:
            h.update(b"end" + inst.end_depot.tobytes())
        if inst.uav_ranges is not None:
            h.update(b"ranges" + inst.ranges.tobytes())
    return h.hexdigest()


def instance_set(grid: GridConfig, v: int, n: int) -> InstanceSet:
    """The first ``grid.count_for(N)`` instances of cell (V, N): read from
    ``grid.instances`` (with ``{V}``/``{N}`` filled in) or generated as ``dldrl
    generate`` would."""
    count = grid.count_for(n)
    if grid.instances:
        pattern = grid.instances.replace("{V}", str(v)).replace("{N}", str(n))
        path = Path(pattern)
        if glob.has_magic(pattern):
            files = sorted(glob.glob(pattern))
            if not files:
                raise InputError(f"instances: no file matches {pattern!r} (cell U{v}-N{n})")
            loaded = [inst for f in files for inst in load_instances(f)]
        else:
            loaded = load_instances(path)
        if len(loaded) < count:
            raise InputError(
                f"{path}: holds {len(loaded)} instances, the grid asks for count = {count}"
            )
        insts = loaded[:count]
        for inst in insts:
            if inst.n_uavs != v or inst.n_tasks != n:
                raise InputError(
                    f"{path}: instance {inst.name!r} has V = {inst.n_uavs}, N = {inst.n_tasks}; "
                    f"cell U{v}-N{n} needs V = {v}, N = {n}"
                )
        source = f"{path} (first {count})"
    elif grid.mission is not None:
        spec = dataclasses.replace(grid.mission, fleet=(v, v))
        insts = mission_instances(n, count, grid.seed, spec)
        lo, hi = spec.ranges
        source = (
            f"dldrl generate --tasks {n} --uavs {v} --count {count} --seed {grid.seed} "
            f"--mission --prizes {spec.prizes} --ranges {lo:g} {hi:g} --end {spec.end}"
        )
    else:
        insts = generate_instances(n, v, count, grid.seed, grid.max_distance)
        source = (
            f"dldrl generate --tasks {n} --uavs {v} --count {count} --seed {grid.seed} "
            f"--max-distance {grid.max_distance:g}"
        )
    return InstanceSet(v, n, insts, fingerprint(insts), source)


@dataclass
class CellResult:
    """One column's results on one (V, N), as cached and reported."""

    v: int
    n: int
    column: str
    label: str
    method: str
    status: str  # "ok" or "error"
    objectives: list[float] = field(default_factory=list)
    times: list[float] = field(default_factory=list)
    errors: list[str] = field(default_factory=list)
    bounds: list[float] | None = None
    optimal: list[bool] | None = None
    workers: int = 1
    wall_s: float = 0.0
    trained_at: int = 0
    settings: dict[str, Any] = field(default_factory=dict)
    key: str = ""
    cached: bool = False

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    @property
    def count(self) -> int:
        return len(self.objectives)

    @property
    def mean_objective(self) -> float:
        return math.fsum(self.objectives) / len(self.objectives) if self.objectives else math.nan

    @property
    def mean_time(self) -> float:
        return math.fsum(self.times) / len(self.times) if self.times else math.nan

    @property
    def mean_bound(self) -> float:
        if not self.bounds:
            return math.nan
        return math.fsum(self.bounds) / len(self.bounds)

    def to_json(self) -> dict[str, Any]:
        d = asdict(self)
        d.pop("cached")
        d["version"] = CACHE_VERSION
        d["mean_objective"] = self.mean_objective
        d["mean_time_s"] = self.mean_time
        return d

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> CellResult:
        d = {k: v for k, v in d.items() if k not in ("version", "mean_objective", "mean_time_s")}
        return cls(**d, cached=True)


def cell_key(column: Column, v: int, n: int, device: str, instances: InstanceSet) -> str:
    """Hash of everything a cell's results depend on (not its label or worker count)."""
    settings = column.settings(v, n, device)
    model = settings["model"]
    if model and model.startswith("models:/"):
        from pipeline.tracking.registry import resolve_model

        # Key on what the alias points at now, so a moved alias is a new cell; one
        # that does not resolve fails later, in the preflight, naming its cell.
        with contextlib.suppress(InputError):
            model = str(resolve_model(model))
    if model and Path(model).is_file():  # a retrained checkpoint at the same path is new
        settings["model_sha256"] = hashlib.sha256(Path(model).read_bytes()).hexdigest()
    payload = {
        "version": CACHE_VERSION,
        "v": v,
        "n": n,
        "settings": settings,
        "instances": instances.fingerprint,
        "count": _cell_count(column, instances),
    }
    return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()[:32]


def _cell_count(column: Column, instances: InstanceSet) -> int:
    total = len(instances.instances)
    return min(column.count, total) if column.count else total


def _trained_at(column: Column, v: int, n: int) -> int:
    """The training N of the column's model: from the grid, else a local checkpoint's config."""
    known = column.trained_at(v, n)
    if known or column.method not in ("dl-drl", "dl-drl-i"):
        return known
    path = Path(column.model_for(v, n))
    if not path.is_file():
        return 0
    from storage.checkpoints import load_checkpoint

    try:
        return int(load_checkpoint(path)["run_config"]["problem"]["n_tasks"])
    except (InputError, KeyError, TypeError, ValueError):
        return 0


def solve_one(
    column: Column, v: int, n: int, instance: Instance
) -> tuple[Solution, dict[str, Any]]:
    """Solve one instance with a classical column (runs in a pool worker).

    Returns the solution and, for ``milp``, its proven bound and optimality.
    """
    if column.method == "milp":
        from classical.milp import DEFAULT_TIME_LIMIT, solve_milp

        limit = DEFAULT_TIME_LIMIT if column.time_limit is None else column.time_limit
        r = solve_milp(instance, time_limit=limit, max_tasks=column.milp_max_tasks)
        from pipeline.solvers import post_search

        solution = post_search(instance, r.solution, column.options(v, n, "cpu"))
        return solution, {"bound": r.bound, "optimal": r.optimal}
    from pipeline.solvers import solve

    (sol,) = solve([instance], column.options(v, n, "cpu"))
    return sol, {}


def solve_batch(
    column: Column, v: int, n: int, instances: list[Instance], device: str, search: bool = True
) -> list[Solution]:
    """Solve a whole instance set with a learned column, batched, in this process
    (``search=False``: without the column's polish and refinement)."""
    from pipeline.solvers import solve

    options = column.options(v, n, device)
    if not search:
        options = dataclasses.replace(options, polish=False, refine=None)
    return solve(instances, options)


def _write_json(path: Path, data: dict[str, Any]) -> None:
    atomic_write_text(path, json.dumps(data, indent=1, allow_nan=True) + "\n")


@dataclass
class GridRun:
    """The outcome of :meth:`Runner.run`."""

    cells: list[CellResult]
    sets: dict[tuple[int, int], InstanceSet]
    solved: int  # cells computed in this run
    cached: int  # cells loaded from the cache

    @property
    def failed(self) -> list[CellResult]:
        return [c for c in self.cells if not c.ok]


class Runner:
    """Run every cell of ``grid`` not already finished under ``out``."""

    def __init__(
        self,
        grid: GridConfig,
        out: Path,
        workers: int = 1,
        progress: bool = True,
        fresh: bool = False,
    ) -> None:
        if workers < 1:
            raise ValueError("workers must be >= 1")
        self.grid = grid
        self.out = Path(out)
        self.workers = workers
        self.fresh = fresh
        self._pool: Executor | None = None
        self.progress = progress

    def cache_path(self, key: str) -> Path:
        return self.out / "cells" / f"{key}.json"

    def _cells(self) -> Iterator[tuple[Column, int, int]]:
        for v in self.grid.uavs:
            for n in self.grid.tasks:
                for col in self.grid.columns:
                    if col.applies(v, n):
                        yield col, v, n

    def _load_cached(self, key: str) -> CellResult | None:
        path = self.cache_path(key)
        if self.fresh or not path.is_file():
            return None
        try:
            data = loads_json(read_input_text(path), str(path))  # capped; InputError
            if data.get("version") != CACHE_VERSION or data.get("key") != key:
                return None
            cell = CellResult.from_json(data)
        except (OSError, ValueError, TypeError) as exc:
            log.warning("%s: unreadable cache file (%s); the cell runs again", path, exc)
            return None
        return cell if cell.ok else None

    def run(self) -> GridRun:
        sets: dict[tuple[int, int], InstanceSet] = {}
        plan: list[tuple[Column, int, int, str, CellResult | None]] = []
        for col, v, n in self._cells():
            if (v, n) not in sets:
                sets[v, n] = instance_set(self.grid, v, n)
            key = cell_key(col, v, n, self.grid.device, sets[v, n])
            plan.append((col, v, n, key, self._load_cached(key)))
        todo = [(c, v, n, k) for c, v, n, k, cached in plan if cached is None]
        self._preflight(todo, sets)
        results: dict[str, CellResult] = {k: cached for *_, k, cached in plan if cached}
        try:
            with self._bar(len(todo), "cells", "cell") as bar:
                for col, v, n, key in todo:
                    bar.set_postfix_str(f"U{v} N{n} {col.label}")
                    results[key] = self._run_cell(col, v, n, key, sets[v, n])
                    bar.update(1)
        finally:
            if self._pool is not None:
                self._pool.shutdown(wait=True, cancel_futures=True)
                self._pool = None
        cells = [results[k] for _, _, _, k, _ in plan]
        return GridRun(cells, sets, solved=len(todo), cached=len(plan) - len(todo))

    def _preflight(
        self, todo: list[tuple[Column, int, int, str]], sets: dict[tuple[int, int], InstanceSet]
    ) -> None:
        """Solve one instance with every learned cell still to run, before any real work,
        so that a model that does not resolve or load fails now, naming its cell."""
        seen: set[tuple[str, str]] = set()
        for col, v, n, _ in todo:
            if col.classical or (col.method, col.model_for(v, n)) in seen:
                continue
            seen.add((col.method, col.model_for(v, n)))
            try:
                solve_batch(col, v, n, sets[v, n].instances[:1], self.grid.device, search=False)
            except InputError as exc:
                raise InputError(f"cell U{v} N{n} {col.label!r}: {exc}") from None

    def _bar(self, total: int, desc: str, unit: str) -> tqdm[Any]:
        return tqdm(
            total=total, desc=desc, unit=unit, leave=unit == "cell", disable=not self.progress
        )

    def _pool_executor(self) -> Executor:
        if self._pool is None:
            # spawn, not fork: this process may hold torch's thread pools.
            ctx = multiprocessing.get_context("spawn")
            self._pool = ProcessPoolExecutor(max_workers=self.workers, mp_context=ctx)
        return self._pool

    def _run_cell(self, col: Column, v: int, n: int, key: str, iset: InstanceSet) -> CellResult:
        insts = iset.instances[: _cell_count(col, iset)]
        cell = CellResult(
            v=v,
            n=n,
            column=col.id,
            label=col.label,
            method=col.method,
            status="ok",
            workers=self.workers if col.classical else 1,
            trained_at=_trained_at(col, v, n),
            settings=col.settings(v, n, self.grid.device),
            key=key,
        )
        t0 = time.perf_counter()
        try:
            solutions, extras = self._solve(col, v, n, insts)
        except InputError as exc:
            raise InputError(f"cell U{v} N{n} {col.label!r}: {exc}") from None
        except Exception as exc:  # a solver crash fails its cell, not the grid
            log.exception("cell U%d N%d %r failed", v, n, col.label)
            cell.status = "error"
            cell.errors = [f"{type(exc).__name__}: {exc}"]
            cell.wall_s = time.perf_counter() - t0
            return cell
        cell.wall_s = time.perf_counter() - t0
        self._score(cell, insts, solutions, extras)
        save_solutions(self.out / "solutions" / f"u{v}-n{n}-{col.id}.jsonl", solutions)
        if cell.ok:
            _write_json(self.cache_path(key), cell.to_json())
        return cell

    def _solve(
        self, col: Column, v: int, n: int, insts: list[Instance]
    ) -> tuple[list[Solution], list[dict[str, Any]]]:
        # Polish and refinement run inside the solve (in the pool worker for
        # classical columns), so each solution's time includes them.
        with self._bar(len(insts), f"U{v} N{n} {col.label}", "inst") as bar:
            if not col.classical:
                solutions = solve_batch(col, v, n, insts, self.grid.device)
                bar.update(len(insts))
                return solutions, [{} for _ in insts]
            pairs: list[tuple[Solution, dict[str, Any]]] = []
            if self.workers == 1:
                for inst in insts:
                    pairs.append(solve_one(col, v, n, inst))
                    bar.update(1)
            else:
                pool = self._pool_executor()
                futures: list[Future[tuple[Solution, dict[str, Any]]]] = [
                    pool.submit(solve_one, col, v, n, inst) for inst in insts
                ]
                for _ in as_completed(futures):
                    bar.update(1)
                pairs = [f.result() for f in futures]
        return [p[0] for p in pairs], [p[1] for p in pairs]

    @staticmethod
    def _score(
        cell: CellResult,
        insts: list[Instance],
        solutions: list[Solution],
        extras: list[dict[str, Any]],
    ) -> None:
        """The checker's objective of every solution; any rejection fails the cell."""
        if len(solutions) != len(insts):
            cell.status = "error"
            cell.errors = [f"{len(solutions)} solutions for {len(insts)} instances"]
            return
        problems: list[str] = []
        for inst, sol in zip(insts, solutions, strict=True):
            result = check_solution(inst, sol)
            cell.objectives.append(result.objective)
            cell.times.append(float(sol.time_s))
            if not result.feasible:
                problems.append(f"{inst.name}: {'; '.join(result.errors)}")
        if problems:
            cell.status = "error"
            extra = len(problems) - _MAX_ERRORS
            cell.errors = problems[:_MAX_ERRORS] + ([f"... and {extra} more"] if extra > 0 else [])
        if extras and "bound" in extras[0]:
            cell.bounds = [float(e["bound"]) for e in extras]
            cell.optimal = [bool(e["optimal"]) for e in extras]
