"""The solver registry: every method by name, typed options, and the post-search steps.

:data:`METHODS` maps a method name to ``(instances, options) -> solutions``; both
``dldrl solve`` and ``dldrl evaluate`` call :func:`solve`, which runs the method
and then, when asked, polishes (``polish``) and refines (``refine = "pyvrp"``)
every solution. The options are one frozen, validated :class:`SolveOptions`; a
``models:/<name>@<alias>`` model is resolved in the registry once, by :func:`solve`.

Every solution's ``time_s`` is the whole wall time spent on its instance: the
method's (a batch's time shared by its instances for the learned methods), plus
the polish, plus the refinement.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections.abc import Callable
from dataclasses import dataclass

import torch

from classical.milp import DEFAULT_MAX_TASKS as MILP_MAX_TASKS
from classical.milp import DEFAULT_TIME_LIMIT as MILP_TIME_LIMIT
from models.adapter import LowerDecode
from models.augment import N_SYMMETRIES
from models.errors import InputError
from models.lower.attention_model import AttentionModel
from models.precision import PRECISIONS
from models.problem.instance import MISSION_FEATURES, Instance, Solution
from pipeline.method_limits import check_limits

logger = logging.getLogger(__name__)

#: Samples per instance with decode "sampling" when ``samples`` is 0 (the paper's).
DEFAULT_SAMPLES = {"dl-drl": 128, "dl-drl-i": 128, "am": 1280, "kmeans-am": 1280}

#: Methods that need a model (a checkpoint path or a ``models:/`` URI).
MODEL_METHODS = frozenset({"am", "dl-drl", "dl-drl-i", "kmeans-am"})

#: Methods whose input the symmetries of the square can augment.
AUGMENT_METHODS = frozenset({"am", "dl-drl", "dl-drl-i"})

#: Methods whose lower layer can decode several routes per UAV subset
#: (``lower_augment``, ``lower_samples``; :class:`models.adapter.LowerDecode`).
LOWER_DECODE_METHODS = frozenset({"dl-drl", "dl-drl-i"})

#: Searches that ``refine`` may name.
REFINERS = ("pyvrp",)

_ALL_FEATURES = frozenset(MISSION_FEATURES)

#: The mission features (:data:`~models.problem.instance.MISSION_FEATURES`) each
#: method plans for; an instance that uses any other is refused by name before any
#: work. Prizes: every method collects them and every objective counts them; the
#: learned models do not see them yet, so they plan as if tasks were equal.
SUPPORTS: dict[str, frozenset[str]] = {
    "am": frozenset({"prizes"}),
    "dl-drl": frozenset({"prizes"}),
    "dl-drl-i": frozenset({"prizes"}),
    "kmeans-am": frozenset({"prizes"}),
    "milp": _ALL_FEATURES,
    "ortools": _ALL_FEATURES,
    "pyvrp": _ALL_FEATURES,
    "kmeans-vnd": _ALL_FEATURES,
}

#: The features the post-search steps (polish, refine) handle.
POST_SEARCH_SUPPORTS = _ALL_FEATURES

#: What DL-DRL plans for, by the upper model kind of its checkpoint: the V-agnostic
#: model (with its mission lower model) sees prizes, ranges and the end depot.
DLDRL_SUPPORTS = {"paper": SUPPORTS["dl-drl"], "fleet": _ALL_FEATURES}


def _upper_kind(path: str) -> str:
    """The upper model kind of DL-DRL checkpoint ``path`` ("paper" for older ones, and
    for a file that does not load: loading it to solve then says what is wrong)."""
    from storage.checkpoints import load_checkpoint

    try:
        config = load_checkpoint(path).get("upper_config") or {}
    except (OSError, ValueError):  # CheckpointError is a ValueError
        return "paper"
    return str(config.get("kind", "paper")) if isinstance(config, dict) else "paper"


@dataclass(frozen=True)
class SolveOptions:
    """How to solve: the method and every option any method reads.

    ``samples = 0`` means the method's default (:data:`DEFAULT_SAMPLES`);
    ``time_limit = None`` the method's own (PyVRP 1 s, MILP 60 s, OR-Tools descent
    none). ``precision`` is the learned methods' inference precision ("auto": bf16
    where the hardware has fast bf16 matmuls, see :mod:`models.precision`).
    ``augment = K`` decodes K symmetric copies of every instance and keeps the
    best. ``lower_augment = K`` and ``lower_samples = S`` give every UAV's subset the
    best of K symmetric copies, each with its greedy route and S sampled ones (1 and
    0: one greedy route, the paper's); ``lower_top = M`` gives those routes only to the
    M best upper candidates by their greedy routes (0: all). ``polish`` runs one
    exhaustive pass of PyVRP's local search on every solution; ``refine = "pyvrp"``
    then warm-starts PyVRP from it for ``refine_time`` seconds.
    """

    method: str
    model: str | None = None
    model_uri: str | None = None  # what the user named, when ``model`` was resolved from it
    tracking_uri: str | None = None
    decode: str = "greedy"
    samples: int = 0
    batch_size: int = 256
    seed: int = 0
    time_limit: float | None = None
    ortools_gls: bool = False
    milp_max_tasks: int = MILP_MAX_TASKS
    device: str = "cpu"
    precision: str = "auto"
    augment: int = 1
    lower_augment: int = 1
    lower_samples: int = 0
    lower_top: int = 0
    polish: bool = False
    refine: str | None = None
    refine_time: float = 1.0

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise InputError(f"unknown method {self.method!r}; known: {', '.join(sorted(METHODS))}")
        if self.method in MODEL_METHODS and not self.model:
            raise InputError(f"method {self.method} needs a model (a checkpoint or models:/ URI)")
        if self.precision not in PRECISIONS:
            raise InputError(
                f"precision must be one of {', '.join(PRECISIONS)}, got {self.precision!r}"
            )
        if self.decode not in ("greedy", "sampling"):
            raise InputError(f"decode must be 'greedy' or 'sampling', got {self.decode!r}")
        for name, low in (
            ("samples", 0),
            ("batch_size", 1),
            ("seed", 0),
            ("augment", 1),
            ("lower_augment", 1),
            ("lower_samples", 0),
            ("lower_top", 0),
        ):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                raise InputError(f"{name} must be an integer >= {low}, got {value!r}")
        if self.augment > 1 and self.method not in AUGMENT_METHODS:
            raise InputError(
                f"augment applies to {', '.join(sorted(AUGMENT_METHODS))}, not {self.method}"
            )
        if self.lower_augment > N_SYMMETRIES:
            raise InputError(
                f"lower_augment must be at most {N_SYMMETRIES} (the symmetries of the square), "
                f"got {self.lower_augment}"
            )
        routes = LowerDecode(self.lower_augment, self.lower_samples).routes
        if (routes > 1 or self.lower_top) and self.method not in LOWER_DECODE_METHODS:
            raise InputError(
                f"lower_augment, lower_samples and lower_top apply to "
                f"{', '.join(sorted(LOWER_DECODE_METHODS))}, not {self.method}"
            )
        if self.lower_top and routes == 1:
            raise InputError("lower_top needs lower_augment > 1 or lower_samples > 0")
        for name in ("time_limit", "refine_time"):
            value = getattr(self, name)
            if value is None and name == "time_limit":
                continue
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise InputError(f"{name} must be a number > 0, got {value!r}")
        if self.ortools_gls and self.method != "ortools":
            raise InputError("ortools_gls applies to method 'ortools' only")
        if self.refine is not None and self.refine not in REFINERS:
            raise InputError(f"refine must be one of {', '.join(REFINERS)}, got {self.refine!r}")

    @property
    def lower_decode(self) -> LowerDecode:
        """The lower layer's routes per UAV subset."""
        return LowerDecode(self.lower_augment, self.lower_samples, self.lower_top)

    @property
    def sample_count(self) -> int:
        """Samples per instance with decode "sampling" (the default when 0)."""
        return self.samples or DEFAULT_SAMPLES.get(self.method, 1)

    def generator(self) -> torch.Generator:
        gen = torch.Generator(device=self.device)
        gen.manual_seed(self.seed)
        return gen


Solver = Callable[[list[Instance], SolveOptions], list[Solution]]


def _lower_model(options: SolveOptions) -> AttentionModel:
    from storage.model_files import load_lower_model

    assert options.model is not None  # SolveOptions requires it for these methods
    return load_lower_model(options.model, options.device)


def _solve_am(instances: list[Instance], options: SolveOptions) -> list[Solution]:
    """The lower model (of a lower or a DL-DRL checkpoint) on each instance, shown at
    the D it was trained at where the tasks then fit the unit square."""
    from models.lower.solve import solve_single_uav
    from storage.model_files import load_lower_router

    assert options.model is not None  # SolveOptions requires it for this method
    model, train_distance = load_lower_router(options.model, options.device)
    return solve_single_uav(
        model,
        instances,
        options.decode,
        options.sample_count,
        options.batch_size,
        options.generator(),
        method="am",
        augment=options.augment,
        train_distance=train_distance,
    )


def _its_variant(path: str) -> str:
    """The ``its.variant`` a DL-DRL checkpoint was trained with."""
    from storage.checkpoints import CheckpointError, load_checkpoint

    ckpt = load_checkpoint(path)
    try:
        return str(ckpt["run_config"]["its"]["variant"])
    except (KeyError, TypeError):
        raise CheckpointError(f"{path}: DL-DRL checkpoint has no run_config.its.variant") from None


def check_fleet_size(
    instances: list[Instance], n_uavs: int, model: str, tracking_uri: str | None
) -> None:
    """A model allocates to the V it was trained for; never solve another V silently."""
    wrong = next((i for i in instances if i.n_uavs != n_uavs), None)
    if wrong is None:
        return
    from pipeline.tracking.registry import describe_models

    try:
        known = describe_models(tracking_uri)
    except Exception as exc:  # the registry is optional for path models
        known = f"(registry not readable: {type(exc).__name__})"
    raise InputError(
        f"instance {wrong.name!r}: n_uavs is {wrong.n_uavs} but {model} allocates to "
        f"{n_uavs} UAVs; choose a model trained for V={wrong.n_uavs}. Registered models: {known}"
    )


def _solve_dldrl(
    instances: list[Instance], options: SolveOptions, variant: str | None = None
) -> list[Solution]:
    """DL-DRL; with ``variant``, the checkpoint must have been trained with that ITS variant."""
    from models.dldrl import solve_dldrl
    from pipeline.its.local import load_dldrl_models

    assert options.model is not None
    upper, lower, layout = load_dldrl_models(options.model, options.device)
    fleet = upper.n_uavs
    if fleet is None:  # the V-agnostic model allocates to any fleet
        fleet = max((i.n_uavs for i in instances), default=1)
    else:
        check_fleet_size(instances, fleet, options.model_uri or options.model, options.tracking_uri)
    if variant is not None:
        found = _its_variant(options.model)
        if found != variant:
            raise InputError(
                f"--method {options.method} takes a checkpoint trained with its.variant = "
                f"{variant!r}, but {options.model} was trained with its.variant = {found!r}; "
                "use --method dl-drl for it"
            )
    return solve_dldrl(
        upper,
        lower,
        instances,
        options.decode,
        options.sample_count,
        max(1, options.batch_size // fleet),  # B instances route B*V subsets
        options.generator(),
        layout,
        method=options.method,
        augment=options.augment,
        precision=options.precision,
        lower_decode=options.lower_decode,
    )


def _solve_dldrl_i(instances: list[Instance], options: SolveOptions) -> list[Solution]:
    """DL-DRL-I (paper V-C): the same solver on a checkpoint whose layers were trained
    independently (``its.variant = "independent"``)."""
    return _solve_dldrl(instances, options, variant="independent")


def _solve_milp(instances: list[Instance], options: SolveOptions) -> list[Solution]:
    """The MILP of eqs. 1-8 under HiGHS; prints each instance's proven bound and gap."""
    from classical.milp import check_size, solve_milp

    check_size(instances, options.milp_max_tasks)  # refuse before any work
    limit = MILP_TIME_LIMIT if options.time_limit is None else options.time_limit
    solutions = []
    for inst in instances:
        result = solve_milp(inst, time_limit=limit, max_tasks=options.milp_max_tasks)
        print(result.summary())
        solutions.append(result.solution)
    return solutions


def _solve_ortools(instances: list[Instance], options: SolveOptions) -> list[Solution]:
    from classical.ortools_solver import solve_ortools

    limit = options.time_limit
    if options.ortools_gls and limit is None:
        limit = 1.0
    return [solve_ortools(inst, gls=options.ortools_gls, time_limit=limit) for inst in instances]


def _solve_pyvrp(instances: list[Instance], options: SolveOptions) -> list[Solution]:
    from classical.pyvrp_solver import DEFAULT_TIME_LIMIT, solve_pyvrp

    limit = DEFAULT_TIME_LIMIT if options.time_limit is None else options.time_limit
    return [solve_pyvrp(inst, time_limit=limit, seed=options.seed) for inst in instances]


def _solve_kmeans_vnd(instances: list[Instance], options: SolveOptions) -> list[Solution]:
    from classical.vnd import solve_kmeans_vnd

    return [solve_kmeans_vnd(inst, seed=options.seed) for inst in instances]


def _solve_kmeans_am(instances: list[Instance], options: SolveOptions) -> list[Solution]:
    from classical.kmeans_am import solve_kmeans_am

    return solve_kmeans_am(
        _lower_model(options),
        instances,
        options.decode,
        options.sample_count,
        options.batch_size,
        options.generator(),
        seed=options.seed,
    )


#: Method name -> solver. What each can take (memory, size caps): pipeline/method_limits.py.
METHODS: dict[str, Solver] = {
    "am": _solve_am,
    "dl-drl": _solve_dldrl,
    "dl-drl-i": _solve_dldrl_i,
    "milp": _solve_milp,
    "ortools": _solve_ortools,
    "pyvrp": _solve_pyvrp,
    "kmeans-vnd": _solve_kmeans_vnd,
    "kmeans-am": _solve_kmeans_am,
}


def resolved(options: SolveOptions) -> SolveOptions:
    """``options`` with a ``models:/`` model replaced by the checkpoint it registers."""
    from pipeline.tracking.registry import is_model_uri, resolve_model

    if options.model is None or not is_model_uri(options.model):
        return options
    path = resolve_model(options.model, options.tracking_uri)
    return dataclasses.replace(options, model=str(path), model_uri=options.model)


def post_search(instance: Instance, solution: Solution, options: SolveOptions) -> Solution:
    """``solution`` after the polish and the refinement that ``options`` ask for."""
    if options.polish:
        from classical.pyvrp_solver import pyvrp_local_search

        solution = pyvrp_local_search(instance, solution, seed=options.seed)
    if options.refine == "pyvrp":
        from classical.pyvrp_solver import refine_pyvrp

        solution = refine_pyvrp(instance, solution, options.refine_time, seed=options.seed)
    return solution


def check_features(instances: list[Instance], options: SolveOptions) -> None:
    """Refuse, naming the instance, method and feature, what ``options`` cannot plan for.

    Raises:
        InputError: for the first instance using a feature its method (or the
            polish or refinement) does not handle.
    """
    supported = SUPPORTS[options.method]
    if options.method in ("dl-drl", "dl-drl-i") and options.model:
        supported = DLDRL_SUPPORTS.get(_upper_kind(options.model), supported)
    steps = [(options.method, supported)]
    if options.polish:
        steps.append(("polish", POST_SEARCH_SUPPORTS))
    if options.refine is not None:
        steps.append((f"refine {options.refine}", POST_SEARCH_SUPPORTS))
    for inst in instances:
        for step, supported in steps:
            missing = sorted(inst.features - supported)
            if missing:
                raise InputError(
                    f"instance {inst.name!r} uses {', '.join(missing)}, which {step} does not "
                    f"handle; methods that do: {', '.join(_methods_for(inst.features))}"
                )


def _methods_for(features: frozenset[str]) -> list[str]:
    return [m for m, supported in SUPPORTS.items() if features <= supported] or ["none"]


def planned_fleet(instance: Instance) -> tuple[Instance, tuple[int, ...]]:
    """``instance`` with at most as many UAVs as tasks (at least one), and which UAVs.

    A UAV beyond the task count can only stay at the depot, and the classical
    solvers model every UAV explicitly (OR-Tools with 10^8 vehicles never
    returns), so they plan this fleet and :func:`with_idle_uavs` adds the others.
    With per-UAV ranges the planned UAVs are those of the longest ranges (ties
    by index); the second value gives, for each planned route, its UAV's index.
    """
    fleet = max(instance.n_tasks, 1)
    if instance.n_uavs <= fleet:
        return instance, tuple(range(instance.n_uavs))
    if instance.uav_ranges is None:
        return dataclasses.replace(instance, n_uavs=fleet), tuple(range(fleet))
    order = sorted(range(instance.n_uavs), key=lambda k: (-instance.uav_ranges[k], k))  # type: ignore[index]
    keep = tuple(sorted(order[:fleet]))
    ranges = tuple(instance.uav_ranges[k] for k in keep)
    planned = dataclasses.replace(
        instance, n_uavs=fleet, max_distance=max(ranges), uav_ranges=ranges
    )
    return planned, keep


def with_idle_uavs(solution: Solution, uavs: tuple[int, ...], n_uavs: int) -> Solution:
    """``solution``'s routes placed at UAVs ``uavs`` of ``n_uavs``, the others empty."""
    if uavs == tuple(range(n_uavs)) and len(solution.routes) == n_uavs:
        return solution
    routes: list[tuple[int, ...]] = [()] * n_uavs
    lengths = [0.0] * n_uavs
    ids = solution.route_task_ids
    named: list[tuple[object, ...]] = [()] * n_uavs
    for r, uav in enumerate(uavs):
        if r < len(solution.routes):
            routes[uav] = solution.routes[r]
            lengths[uav] = solution.route_lengths[r]
            if ids is not None:
                named[uav] = ids[r]
    return dataclasses.replace(
        solution,
        routes=tuple(routes),
        route_lengths=tuple(lengths),
        route_task_ids=None if ids is None else tuple(named),  # type: ignore[arg-type]
    )


def solve(instances: list[Instance], options: SolveOptions) -> list[Solution]:
    """Solve ``instances`` with ``options.method``, then polish and refine each solution.

    An instance too large for the method's memory or size model is refused first
    (:func:`pipeline.method_limits.check_limits`). A learned method solves the fleet
    its model was trained for (or refuses).
    A classical one plans at most one UAV per task (:func:`planned_fleet`), with
    a logged note when that leaves UAVs idle; every solution has ``n_uavs`` routes.
    """
    check_limits(instances, options)  # before any work, a download included
    options = resolved(options)
    check_features(instances, options)
    work = instances
    uavs = [tuple(range(i.n_uavs)) for i in instances]
    if options.method not in MODEL_METHODS:
        plans = [planned_fleet(i) for i in instances]
        work = [p for p, _ in plans]
        uavs = [u for _, u in plans]
        for given, planned in zip(instances, work, strict=True):
            if planned is not given:
                logger.warning(
                    "instance %r: n_uavs is %d but it has %d task(s); %s plans %d route(s) "
                    "and the other %d UAV(s) stay at the depot",
                    given.name,
                    given.n_uavs,
                    given.n_tasks,
                    options.method,
                    planned.n_uavs,
                    given.n_uavs - planned.n_uavs,
                )
    solutions = METHODS[options.method](work, options)
    if options.polish or options.refine is not None:
        solutions = [post_search(i, s, options) for i, s in zip(work, solutions, strict=True)]
    return [
        with_idle_uavs(s, u, i.n_uavs) for i, s, u in zip(instances, solutions, uavs, strict=True)
    ]
