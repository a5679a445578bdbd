"""The evaluation grid: which methods run on which (V, N) instance sets.

A grid file is TOML::

    name = "paper-u4"            # run name (default: the file's stem)
    title = "Table II: U4"       # heading of the Markdown table
    uavs = [4]                   # V values
    tasks = [80, 100, 150]       # N values
    count = 500                  # instances per (V, N) cell (paper: 500)
    count_by_n = { 1000 = 10 }   # optional: another count at some N
    seed = 1234                  # generator seed (paper: 1234)
    max_distance = 2.0           # D of generated instances
    instances = ""               # or a file per cell, e.g. "data/u{V}-n{N}.jsonl",
                                 # or a glob of files, e.g. "chao/p4.{V}.*.txt"
    mission = { prizes = "mixed", ranges = [0.5, 3.5], end = "mixed" }
                                 # optional: generate missions of V UAVs instead
                                 # (dldrl generate --mission; models/problem/missions.py)
    reference = ""               # optional: best-known values, a CSV with columns
                                 # instance, best_known, source (reference.md)
    device = "cpu"               # for the learned methods
    frontier = false             # true: also the time-quality frontier (frontier.md, plots)

    [[methods]]                  # one entry per method; lists expand into columns
    method = "dl-drl"            # a name of ``dldrl solve --method``
    label = "DL-DRL"             # column label (default: the paper's name)
    model = "models:/dldrl-u{V}-n{N}@champion"   # a path or a model URI; {V}, {N} filled
    decode = ["greedy", "sampling"]              # one column each
    train_n = 0                  # N the model was trained at (0: from {N} or the checkpoint)

Other method keys: ``samples`` (0: the paper's default), ``time_limit`` (seconds, a
number or a list), ``seed``, ``ortools_gls``, ``milp_max_tasks``, ``batch_size``,
``uavs`` / ``tasks`` (run this method only on those V / N), ``count`` (run it on the
first ``count`` instances only, as the paper ran Gurobi on 30 of 500), ``polish``
(true: ``dldrl solve --polish``, one pass of PyVRP's local search on every solution,
label "+ PyVRP LS", the time includes it), ``augment`` (K: ``dldrl solve --augment
K``), ``lower_augment`` and ``lower_samples`` (``dldrl solve --lower-augment K
--lower-samples S``: the best of K x (1 + S) routes, greedy and sampled, for every
UAV's subset, label "laug K", "lsamp S"), ``lower_top`` (M: ``--lower-top M``, only
the M best upper candidates by greedy routes get those routes, label "ltop M"),
``refine = "pyvrp"`` with ``refine_time`` (seconds, a number or a list: ``dldrl
solve --refine pyvrp --refine-time S``, label "→ PyVRP S s", the time includes the method's).

A *column* is one method with one setting of every option; a *cell* is one column on
one (V, N) instance set. Unknown keys, unknown methods, bad V or N and a MILP column
on instances too large for it are errors that name the file and the entry.
"""

from __future__ import annotations

import itertools
import math
import re
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from classical.pyvrp_solver import LOCAL_SEARCH_SUFFIX, refine_suffix
from models.augment import N_SYMMETRIES
from models.configs import ConfigError, from_dict
from models.input_limits import read_input_text
from models.problem.missions import MissionSpec
from models.training.config import DEVICE_PATTERN
from pipeline.solvers import (
    AUGMENT_METHODS,
    LOWER_DECODE_METHODS,
    METHODS,
    MODEL_METHODS,
    SolveOptions,
)

#: Methods that run one instance at a time and may spread over a process pool.
CLASSICAL = frozenset({"ortools", "pyvrp", "kmeans-vnd", "milp"})


#: The paper's names of the methods, for default column labels.
DISPLAY = {
    "am": "AM",
    "dl-drl": "DL-DRL",
    "dl-drl-i": "DL-DRL-I",
    "kmeans-am": "K-means+AM",
    "kmeans-vnd": "K-means+VND",
    "milp": "HiGHS",
    "ortools": "OR-Tools",
    "pyvrp": "PyVRP",
}

DECODES = ("greedy", "sampling")


def _method_names() -> list[str]:
    return sorted(METHODS)


def _int_list(value: Any, what: str, low: int) -> tuple[int, ...]:
    items = value if isinstance(value, list | tuple) else [value]
    if not items:
        raise ValueError(f"{what} must list at least one value")
    out = []
    for item in items:
        if isinstance(item, bool) or not isinstance(item, int):
            raise ValueError(f"{what} must be integers, got {item!r}")
        if item < low:
            raise ValueError(f"{what} must be >= {low}, got {item}")
        out.append(item)
    if len(set(out)) != len(out):
        raise ValueError(f"{what} has repeated values: {out}")
    return tuple(out)


def _slug(text: str) -> str:
    """A metric-name-safe id: lower case, ``[a-z0-9.]`` runs joined by ``-``."""
    return "-".join(re.findall(r"[a-z0-9.]+", text.lower()))


@dataclass(frozen=True)
class MethodEntry:
    """One ``[[methods]]`` table; list-valued ``decode``/``time_limit`` expand."""

    method: str = ""
    label: str = ""
    model: str = ""
    decode: Any = "greedy"
    samples: int = 0
    time_limit: Any = None
    seed: int = 0
    ortools_gls: bool = False
    milp_max_tasks: int = 30
    batch_size: int = 256
    uavs: Any = None
    tasks: Any = None
    count: int = 0
    train_n: int = 0
    polish: bool = False
    augment: int = 1
    lower_augment: int = 1
    lower_samples: int = 0
    lower_top: int = 0
    refine: str = ""
    refine_time: Any = 1.0

    def __post_init__(self) -> None:
        names = _method_names()
        if not self.method:
            raise ValueError(f"key 'method' is required (one of {', '.join(names)})")
        if self.method not in names:
            raise ValueError(f"unknown method {self.method!r}; known: {', '.join(names)}")
        decodes = self.decode if isinstance(self.decode, list | tuple) else [self.decode]
        if not decodes or any(d not in DECODES for d in decodes):
            raise ValueError(
                f"decode must be 'greedy', 'sampling' or a list of them, got {self.decode!r}"
            )
        object.__setattr__(self, "decode", tuple(decodes))
        limits = self.time_limit if isinstance(self.time_limit, list | tuple) else [self.time_limit]
        for t in limits:
            ok = t is None or (
                isinstance(t, int | float)
                and not isinstance(t, bool)
                and math.isfinite(t)
                and t > 0
            )
            if not ok or (t is None and len(limits) > 1):
                raise ValueError(f"time_limit must be a number > 0 or a list of them, got {t!r}")
        object.__setattr__(
            self, "time_limit", tuple(None if t is None else float(t) for t in limits)
        )
        if self.refine not in ("", "pyvrp"):
            raise ValueError(f"refine must be 'pyvrp' (or left out), got {self.refine!r}")
        refine_times = (
            self.refine_time if isinstance(self.refine_time, list | tuple) else [self.refine_time]
        )
        for t in refine_times:
            ok = isinstance(t, int | float) and not isinstance(t, bool) and math.isfinite(t)
            if not (ok and t > 0):
                raise ValueError(f"refine_time must be a number > 0 or a list of them, got {t!r}")
        if len(refine_times) > 1 and not self.refine:
            raise ValueError("refine_time lists need refine = 'pyvrp'")
        object.__setattr__(self, "refine_time", tuple(float(t) for t in refine_times))
        if isinstance(self.augment, bool) or not isinstance(self.augment, int) or self.augment < 1:
            raise ValueError(f"augment must be an integer >= 1, got {self.augment!r}")
        if self.augment > 1 and self.method not in AUGMENT_METHODS:
            raise ValueError(f"augment applies to {', '.join(sorted(AUGMENT_METHODS))} only")
        for name, low in (("lower_augment", 1), ("lower_samples", 0), ("lower_top", 0)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                raise ValueError(f"{name} must be an integer >= {low}, got {value!r}")
            if value > low and self.method not in LOWER_DECODE_METHODS:
                raise ValueError(
                    f"{name} applies to {', '.join(sorted(LOWER_DECODE_METHODS))} only"
                )
        if self.lower_augment > N_SYMMETRIES:
            raise ValueError(
                f"lower_augment must be at most {N_SYMMETRIES} (the symmetries of the square), "
                f"got {self.lower_augment}"
            )
        if self.lower_top and self.lower_augment == 1 and not self.lower_samples:
            raise ValueError("lower_top needs lower_augment > 1 or lower_samples > 0")
        if self.method in MODEL_METHODS and not self.model:
            raise ValueError(
                f"method {self.method!r} needs model = a checkpoint path or a model URI "
                "(e.g. 'models:/dldrl-u4-n80@champion')"
            )
        if self.ortools_gls and self.method != "ortools":
            raise ValueError("ortools_gls applies to method 'ortools' only")
        if self.ortools_gls and None in self.time_limit:
            raise ValueError("ortools_gls needs a time_limit (guided local search never stops)")
        for name, low in (
            ("samples", 0),
            ("seed", 0),
            ("milp_max_tasks", 1),
            ("batch_size", 1),
            ("count", 0),
            ("train_n", 0),
        ):
            if getattr(self, name) < low:
                raise ValueError(f"{name} must be >= {low}, got {getattr(self, name)}")
        if self.uavs is not None:
            object.__setattr__(self, "uavs", _int_list(self.uavs, "uavs", 1))
        if self.tasks is not None:
            object.__setattr__(self, "tasks", _int_list(self.tasks, "tasks", 1))

    def columns(self) -> list[Column]:
        explicit = bool(self.label)
        base = self.label or DISPLAY.get(self.method, self.method)
        refine_times: tuple[float | None, ...] = self.refine_time if self.refine else (None,)
        out = []
        for decode, limit, refine_time in itertools.product(
            self.decode, self.time_limit, refine_times
        ):
            parts = []
            if len(self.decode) > 1 or (not explicit and self.method in MODEL_METHODS):
                parts.append(decode.capitalize())
            if len(self.time_limit) > 1 or (not explicit and limit is not None):
                parts.append(f"{limit:g}s")
            if self.augment > 1 and not explicit:
                parts.append(f"aug {self.augment}")
            if self.lower_augment > 1 and not explicit:
                parts.append(f"laug {self.lower_augment}")
            if self.lower_samples and not explicit:
                parts.append(f"lsamp {self.lower_samples}")
            if self.lower_top and not explicit:
                parts.append(f"ltop {self.lower_top}")
            label = f"{base} ({', '.join(parts)})" if parts else base
            if self.polish:
                label += LOCAL_SEARCH_SUFFIX
            # The frontier draws one line per entry and setting, across budgets.
            series = label if len(self.time_limit) == 1 else base
            if refine_time is not None:
                label += refine_suffix(refine_time)
                series += " → PyVRP"
            out.append(
                Column(
                    id=_slug(label),
                    label=label,
                    method=self.method,
                    model=self.model,
                    decode=decode,
                    samples=self.samples,
                    time_limit=limit,
                    seed=self.seed,
                    ortools_gls=self.ortools_gls,
                    milp_max_tasks=self.milp_max_tasks,
                    batch_size=self.batch_size,
                    uavs=self.uavs,
                    tasks=self.tasks,
                    count=self.count,
                    train_n=self.train_n,
                    polish=self.polish,
                    augment=self.augment,
                    lower_augment=self.lower_augment,
                    lower_samples=self.lower_samples,
                    lower_top=self.lower_top,
                    refine_time=refine_time,
                    series=series,
                )
            )
        return out


@dataclass(frozen=True)
class Column:
    """One method with one value of every option (a column of the table)."""

    id: str
    label: str
    method: str
    model: str
    decode: str
    samples: int
    time_limit: float | None
    seed: int
    ortools_gls: bool
    milp_max_tasks: int
    batch_size: int
    uavs: tuple[int, ...] | None
    tasks: tuple[int, ...] | None
    count: int
    train_n: int
    polish: bool = False
    augment: int = 1
    lower_augment: int = 1
    lower_samples: int = 0
    lower_top: int = 0
    refine_time: float | None = None  # None: no refinement
    series: str = ""  # the frontier's line: this entry across its budgets

    @property
    def classical(self) -> bool:
        return self.method in CLASSICAL

    def applies(self, v: int, n: int) -> bool:
        return (self.uavs is None or v in self.uavs) and (self.tasks is None or n in self.tasks)

    def model_for(self, v: int, n: int) -> str:
        """``model`` with ``{V}`` and ``{N}`` filled in ("" for methods without one)."""
        return self.model.replace("{V}", str(v)).replace("{N}", str(n))

    def trained_at(self, v: int, n: int) -> int:
        """The N the model was trained at, when the grid says (0: unknown)."""
        if self.train_n:
            return self.train_n
        return n if "{N}" in self.model else 0

    def settings(self, v: int, n: int, device: str) -> dict[str, Any]:
        """Everything that can change this column's results on cell (V, N)."""
        # The newer keys only when set, so the cache keys of plain cells stay as they were.
        extra: dict[str, Any] = {}
        if self.polish:
            # Not True: that key meant the earlier insertion polish, whose cells differ.
            extra["polish"] = "pyvrp-ls"
        if self.augment > 1:
            extra["augment"] = self.augment
        if self.lower_augment > 1:
            extra["lower_augment"] = self.lower_augment
        if self.lower_samples:
            extra["lower_samples"] = self.lower_samples
        if self.lower_top:
            extra["lower_top"] = self.lower_top
        if self.refine_time is not None:
            extra["refine"] = {"search": "pyvrp", "time": self.refine_time}
        return extra | {
            "method": self.method,
            "model": self.model_for(v, n),
            "decode": self.decode,
            "samples": self.samples,
            "time_limit": self.time_limit,
            "seed": self.seed,
            "ortools_gls": self.ortools_gls,
            "batch_size": self.batch_size,
            "device": device if self.method in MODEL_METHODS else "cpu",
        }

    def options(self, v: int, n: int, device: str) -> SolveOptions:
        """The solve options of this column on cell (V, N).

        A ``models:/`` model resolves in the default registry ($MLFLOW_TRACKING_URI or
        ~/.dldrl) when it is solved, as with ``dldrl solve``.
        """
        return SolveOptions(
            method=self.method,
            model=self.model_for(v, n) or None,
            decode=self.decode,
            samples=self.samples,
            batch_size=self.batch_size,
            seed=self.seed,
            time_limit=self.time_limit,
            ortools_gls=self.ortools_gls,
            milp_max_tasks=self.milp_max_tasks,
            device=device,
            augment=self.augment,
            lower_augment=self.lower_augment,
            lower_samples=self.lower_samples,
            lower_top=self.lower_top,
            polish=self.polish,
            refine="pyvrp" if self.refine_time is not None else None,
            refine_time=self.refine_time or 1.0,
        )


@dataclass(frozen=True)
class GridConfig:
    """The whole grid; see the module docstring for the file format."""

    name: str = ""
    title: str = ""
    uavs: Any = (4,)
    tasks: Any = (80,)
    count: int = 500
    count_by_n: Any = None
    seed: int = 1234
    max_distance: float = 2.0
    instances: str = ""
    mission: Any = None
    reference: str = ""
    device: str = "cpu"
    frontier: bool = False
    methods: Any = ()

    def __post_init__(self) -> None:
        object.__setattr__(self, "uavs", _int_list(self.uavs, "uavs", 1))
        object.__setattr__(self, "tasks", _int_list(self.tasks, "tasks", 1))
        if self.count < 1:
            raise ValueError(f"count must be >= 1, got {self.count}")
        by_n: dict[int, int] = {}
        if self.count_by_n is not None:
            if not isinstance(self.count_by_n, dict):
                raise ValueError("count_by_n must be a table {N = count, ...}")
            for key, value in self.count_by_n.items():
                if not str(key).isdigit() or int(key) not in self.tasks:
                    raise ValueError(f"count_by_n: {key!r} is not an N of tasks = {self.tasks}")
                if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                    raise ValueError(f"count_by_n.{key} must be an integer >= 1, got {value!r}")
                by_n[int(key)] = value
        object.__setattr__(self, "count_by_n", by_n)
        if self.seed < 0:
            raise ValueError(f"seed must be >= 0, got {self.seed}")
        if not (math.isfinite(self.max_distance) and self.max_distance > 0):
            raise ValueError(f"max_distance must be > 0, got {self.max_distance}")
        if self.mission is not None:
            if not isinstance(self.mission, dict) or not set(self.mission) <= {
                "prizes",
                "ranges",
                "end",
            }:
                raise ValueError("mission must be a table with keys prizes, ranges, end")
            if self.instances:
                raise ValueError("mission and instances cannot both be given")
            spec = MissionSpec(
                str(self.mission.get("prizes", "mixed")),
                (1, 1),
                tuple(self.mission.get("ranges", (1.5, 2.5))),
                str(self.mission.get("end", "mixed")),
            )
            object.__setattr__(self, "mission", spec)
        if self.reference and not Path(self.reference).is_file():
            raise ValueError(f"reference: file {self.reference!r} does not exist")
        if not DEVICE_PATTERN.fullmatch(self.device):
            raise ValueError(f"device must be 'cpu' or 'cuda[:k]', got {self.device!r}")
        if not self.methods or not all(isinstance(m, MethodEntry) for m in self.methods):
            raise ValueError("the grid needs at least one [[methods]] table")
        seen: dict[str, str] = {}
        for col in self.columns:
            if col.id in seen:
                raise ValueError(
                    f"two columns are both labelled {col.label!r} (id {col.id!r}); give the "
                    "[[methods]] entries distinct labels"
                )
            seen[col.id] = col.label
            if not any(col.applies(v, n) for v in self.uavs for n in self.tasks):
                raise ValueError(f"column {col.label!r} applies to no (V, N) of the grid")
            if col.method == "milp":
                big = [n for n in self.tasks if any(col.applies(v, n) for v in self.uavs)]
                too_big = [n for n in big if n > col.milp_max_tasks]
                if too_big:
                    raise ValueError(
                        f"column {col.label!r}: the MILP will not finish for N = "
                        f"{too_big[0]} > milp_max_tasks = {col.milp_max_tasks}; restrict it "
                        "with tasks = [...] (or raise milp_max_tasks and set a time_limit)"
                    )

    @property
    def columns(self) -> list[Column]:
        return [c for m in self.methods for c in m.columns()]

    def count_for(self, n: int) -> int:
        """Instances per cell at N: ``count_by_n``'s, else ``count``."""
        counts: dict[int, int] = self.count_by_n
        return counts.get(n, self.count)


def load_grid(path: str | Path, count: int | None = None) -> GridConfig:
    """Parse and validate a grid file; ``count`` (if given) overrides its ``count``.

    Raises:
        ConfigError: naming the file, the entry and the key.
    """
    p = Path(path)
    try:
        data = tomllib.loads(read_input_text(p))  # within the byte cap, UTF-8
    except FileNotFoundError:
        raise ConfigError(f"grid file {str(p)!r} does not exist") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"grid file {str(p)!r} is not valid TOML: {exc}") from None
    except (OSError, ValueError) as exc:  # ValueError: read_input_text's InputError
        raise ConfigError(f"grid file {str(p)!r} cannot be read: {exc}") from None
    except RecursionError:  # tomllib recurses once per level of nested arrays
        raise ConfigError(f"grid file {str(p)!r} nests arrays too deeply to parse") from None
    raw = data.pop("methods", [])
    if not isinstance(raw, list) or not all(isinstance(m, dict) for m in raw):
        raise ConfigError(f"{p.name}: 'methods' must be an array of tables ([[methods]])")
    entries = tuple(
        from_dict(MethodEntry, m, f"{p.name}, methods[{i}] ({m.get('method', '?')})")
        for i, m in enumerate(raw)
    )
    data.setdefault("name", p.stem)
    if count is not None:  # one count for every N
        data["count"] = count
        data.pop("count_by_n", None)
    return from_dict(GridConfig, {**data, "methods": entries}, where=p.name)
