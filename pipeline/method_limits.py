"""The largest instance each solve method can take, checked before any work.

:func:`check_limits` runs first in :func:`pipeline.solvers.solve`, before a model is
downloaded or a matrix allocated. It estimates every method's peak memory on every
instance (below), compares it with what this process can still get
(:func:`available_memory`), applies the hard size caps, and refuses with an
:class:`~models.errors.InputError` that gives the instance's size, the estimate,
the machine's memory and the methods that can take the instance.

The estimates, per method (n = N + 2 nodes: the depot, the tasks and an end node).
They are fitted to the peak RSS measured on the 2-core CPU machine (N = 100 ... 8000),
with a margin of 1.2x to 2.5x:

* ``ortools``: ``52 n^2 + 40 MiB``: the [n, n] int64 distance matrix, its Python list
  for ``RegisterTransitMatrix`` and OR-Tools' own copy (202 MB measured at N = 2000);
  N ~ 20 000 fits in 20 GiB, and the 60 000-task instance needs 174 GiB.
* ``pyvrp`` (and ``--polish``, ``--refine pyvrp`` after any method): ``32 n^2 +
  32 MiB``: the matrix in float64 and int64, and ProblemData's distance and duration
  copies (418 MB at N = 4000); N ~ 25 000 in 20 GiB.
* ``kmeans-vnd``: ``24 N V + 32 n^2 + 32 MiB``: K-means' [N, V] distances, then VND's
  [m, m] matrices per cluster of m tasks (the largest cluster may hold every task).
  Time: one descent takes about ``5.3e-8 m^2.5`` s (38 s at U4 N = 8000, four
  clusters of 2000), so it takes at most :data:`KMEANS_VND_MAX_TASKS` = 10 000 tasks:
  about 1 min there with equal clusters, 9 min if K-means puts every task in one. At
  60 000 tasks it would take 1.6 h to 13 h; it is refused at once.
* ``milp``: ``2.5 KiB V n^2 + 64 MiB`` for the V (N + 2)^2 binary arc variables in
  HiGHS, and at most ``--milp-max-tasks`` tasks (default 30; refused by
  :func:`classical.milp.check_size`, which says why).
* ``dl-drl``, ``dl-drl-i``: ``512 MiB + 2 KiB R (N + 1) + 2 KiB L (ceil(N / V) + 1)``
  per forward pass of R rows (instances per pass x ``--augment`` x ``--samples``) and
  the lower layer's L subset rows (R V greedy; with ``--lower-augment`` or
  ``--lower-samples`` at most 2048 routes a pass, 5 KiB a node). Linear in N, since
  attention runs as flash attention (no N x N matrix): 0.9 GB at N = 60 000 greedy.
* ``am``: ``512 MiB + 2 KiB R (N + 1)`` greedy, 5 KiB per node-row sampling;
  ``kmeans-am`` the same with R = instances x V x samples rows of ceil(N / V) + 1.

So ``--samples``, ``--batch-size`` and ``--augment`` set R: ``--samples 10**12``
asks for 10^12 rows and is refused with its estimate; ``--batch-size 10**12`` alone
is not (a pass holds at most the instances of the file), but with many instances
and many samples it is.
"""

from __future__ import annotations

import contextlib
import math
import os
import resource
from dataclasses import dataclass
from typing import TYPE_CHECKING

from models.adapter import ROUTES_PER_PASS
from models.errors import InputError
from models.problem.instance import Instance

if TYPE_CHECKING:
    from pipeline.solvers import SolveOptions

KIB, MIB, GIB = 2**10, 2**20, 2**30

#: kmeans-vnd's cap on tasks (its time model is in the module notes).
KMEANS_VND_MAX_TASKS = 10_000
#: Seconds of one VND descent over a cluster of m tasks: ``VND_SECONDS * m ** 2.5``.
VND_SECONDS = 5.3e-8

LEARNED = ("dl-drl", "dl-drl-i", "am", "kmeans-am")


@dataclass(frozen=True)
class Knobs:
    """What a method's memory depends on besides the instance (SolveOptions' fields)."""

    decode: str = "greedy"
    samples: int = 1  # per instance when decode is "sampling"
    batch_size: int = 256
    augment: int = 1
    lower_routes: int = 1  # routes per UAV subset (LowerDecode.routes)
    milp_max_tasks: int = 30
    post_search: bool = False  # polish or refine: PyVRP on every solution

    @classmethod
    def of(cls, options: SolveOptions) -> Knobs:
        return cls(
            decode=options.decode,
            samples=options.sample_count,
            batch_size=options.batch_size,
            augment=options.augment,
            lower_routes=options.lower_decode.routes,
            milp_max_tasks=options.milp_max_tasks,
            post_search=options.polish or options.refine is not None,
        )


@dataclass(frozen=True)
class Estimate:
    """Peak bytes of one method on one instance (or one pass of a group), and how."""

    bytes: int
    how: str
    #: A hard cap on tasks, and why, when the instance is over it.
    over_cap: str = ""


def _n(inst: Instance) -> int:
    return inst.n_tasks + 2


def _classical(method: str, inst: Instance, knobs: Knobs) -> Estimate:
    n, v = _n(inst), min(inst.n_uavs, max(inst.n_tasks, 1))  # solvers plan <= N UAVs
    if method == "ortools":
        return Estimate(52 * n * n + 40 * MIB, "52 B x (N + 2)^2 + 40 MiB")
    if method == "pyvrp":
        return Estimate(32 * n * n + 32 * MIB, "32 B x (N + 2)^2 + 32 MiB")
    if method == "kmeans-vnd":
        m = inst.n_tasks
        est = Estimate(24 * m * v + 32 * n * n + 32 * MIB, "24 B x N V + 32 B x (N + 2)^2 + 32 MiB")
        if m > KMEANS_VND_MAX_TASKS:
            even = v * VND_SECONDS * (m / v) ** 2.5
            worst = VND_SECONDS * m**2.5
            est = Estimate(
                est.bytes,
                est.how,
                f"kmeans-vnd takes at most {KMEANS_VND_MAX_TASKS} tasks: its descent over a "
                f"cluster of m tasks takes about {VND_SECONDS:g} x m^2.5 s (38 s at U4 "
                f"N = 8000), here {_duration(even)} with {v} equal clusters and up to "
                f"{_duration(worst)} if K-means puts every task in one",
            )
        return est
    if method == "milp":
        est = Estimate(int(2.5 * KIB * v * n * n) + 64 * MIB, "2.5 KiB x V (N + 2)^2 + 64 MiB")
        if inst.n_tasks > knobs.milp_max_tasks:
            return Estimate(est.bytes, est.how, f"milp takes at most {knobs.milp_max_tasks} tasks")
        return est
    raise KeyError(method)


def rows_per_pass(method: str, group: int, v: int, knobs: Knobs) -> int:
    """R: the rows one forward pass of a learned method decodes, for ``group``
    instances of one size (how each solver splits its batches)."""
    k = knobs.samples if knobs.decode == "sampling" else 1
    batch = max(1, knobs.batch_size // v) if method in ("dl-drl", "dl-drl-i") else knobs.batch_size
    per = max(1, batch // k) if k > 1 else batch
    if method == "kmeans-am":
        return min(group, max(1, per // v)) * v * k
    per = max(1, per // knobs.augment)
    return min(group, per) * knobs.augment * k


def learned_bytes(method: str, n: int, v: int, rows: int, knobs: Knobs) -> int:
    """Peak bytes of one forward pass of ``rows`` rows of a learned method at N = ``n``."""
    sampled = knobs.decode == "sampling" and knobs.samples > 1
    if method in ("am", "kmeans-am"):
        nodes = n + 1 if method == "am" else math.ceil(n / v) + 1
        return 512 * MIB + (5 if sampled else 2) * KIB * rows * nodes
    sub = math.ceil(n / v) + 1
    routes = knobs.lower_routes
    if routes == 1:
        lower = 2 * KIB * rows * v * sub
    else:
        lower = 5 * KIB * min(rows * v, max(1, ROUTES_PER_PASS // routes)) * routes * sub
    return 512 * MIB + 2 * KIB * rows * (n + 1) + lower


def largest_rows(method: str, n: int, v: int, knobs: Knobs, memory: int) -> int:
    """The most rows per pass that fit in ``memory`` (0: not even one)."""
    low, high = 0, 1
    while learned_bytes(method, n, v, high, knobs) <= memory and high < 2**62:
        low, high = high, high * 2
    while high - low > 1:  # learned_bytes grows with the rows
        mid = (low + high) // 2
        low, high = (mid, high) if learned_bytes(method, n, v, mid, knobs) <= memory else (low, mid)
    return low


def _learned(method: str, inst: Instance, group: int, knobs: Knobs) -> Estimate:
    n, v = inst.n_tasks, inst.n_uavs
    r = rows_per_pass(method, group, v, knobs)
    k = knobs.samples if knobs.decode == "sampling" else 1
    node = "5 KiB" if method in ("am", "kmeans-am") and k > 1 else "2 KiB"
    nodes = "ceil(N / V) + 1" if method == "kmeans-am" else "N + 1"
    how = f"512 MiB + {node} x R x ({nodes}) nodes"
    if method in ("dl-drl", "dl-drl-i"):
        how += " + the lower layer's subsets"
    rows = "instances x V x samples" if method == "kmeans-am" else "instances x augment x samples"
    how += f", R = {r} rows per pass ({rows}: augment {knobs.augment}, samples {k})"
    return Estimate(learned_bytes(method, n, v, r, knobs), how)


def estimate(method: str, inst: Instance, knobs: Knobs, group: int = 1) -> Estimate:
    """The peak memory of ``method`` on ``inst`` (one of ``group`` instances of its
    size and fleet, for the learned methods' batches); the post-search steps are
    PyVRP's (:func:`check_limits` checks them too)."""
    if method in LEARNED:
        return _learned(method, inst, group, knobs)
    return _classical(method, inst, knobs)


def available_memory(device: str = "cpu") -> int:
    """Bytes this process can still allocate: the least of the machine's
    ``MemAvailable``, the cgroup's room and the address-space limit's room
    (``ulimit -v``); a CUDA device's free memory for ``cuda[:k]``."""
    if device.startswith("cuda"):
        import torch

        return int(torch.cuda.mem_get_info(torch.device(device))[0])
    room = [_meminfo_available()]
    room += _cgroup_room()
    soft, _ = resource.getrlimit(resource.RLIMIT_AS)
    if soft != resource.RLIM_INFINITY:
        room.append(soft - _status_kib("VmSize") * KIB)
    return max(0, min(room))


def _meminfo_available() -> int:
    with contextlib.suppress(OSError), open("/proc/meminfo", encoding="ascii") as f:
        for line in f:
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * KIB
    # No /proc (not Linux): the pages the OS reports free.
    return int(os.sysconf("SC_AVPHYS_PAGES")) * int(os.sysconf("SC_PAGE_SIZE"))


def _read_int(path: str) -> int | None:
    try:
        with open(path, encoding="ascii") as f:
            text = f.read().strip()
    except OSError:
        return None
    return int(text) if text.isdigit() else None


def _cgroup_room() -> list[int]:
    for limit, usage in (
        ("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory.current"),
        (
            "/sys/fs/cgroup/memory/memory.limit_in_bytes",
            "/sys/fs/cgroup/memory/memory.usage_in_bytes",
        ),
    ):
        cap, used = _read_int(limit), _read_int(usage)
        if cap is not None and used is not None and cap < 2**60:
            return [cap - used]
    return []


def _status_kib(key: str) -> int:
    with contextlib.suppress(OSError), open("/proc/self/status", encoding="ascii") as f:
        for line in f:
            if line.startswith(key + ":"):
                return int(line.split()[1])
    return 0  # no /proc: nothing counted against the address-space limit


def _size(n: float) -> str:
    for unit, scale in (("TiB", 2**40), ("GiB", GIB), ("MiB", MIB)):
        if n >= scale:
            return f"{n / scale:.3g} {unit}"
    return f"{n / KIB:.3g} KiB"


def _duration(s: float) -> str:
    return f"{s / 3600:.2g} h" if s >= 3600 else f"{s / 60:.2g} min" if s >= 60 else f"{s:.2g} s"


def _groups(instances: list[Instance]) -> dict[tuple[int, int], list[Instance]]:
    out: dict[tuple[int, int], list[Instance]] = {}
    for inst in instances:
        out.setdefault((inst.n_tasks, inst.n_uavs), []).append(inst)
    return out


def _fits(method: str, inst: Instance, memory: int) -> bool:
    from pipeline.solvers import SUPPORTS

    if not inst.features <= SUPPORTS[method] or (method == "am" and inst.n_uavs != 1):
        return False
    est = estimate(method, inst, Knobs())
    return not est.over_cap and est.bytes <= memory


def alternatives(inst: Instance, memory: int) -> str:
    """Which methods take ``inst`` in ``memory`` with their default options."""
    from pipeline.solvers import METHODS

    ok = [m for m in METHODS if _fits(m, inst, memory)]
    learned = " (the learned ones with --model)" if any(m in LEARNED for m in ok) else ""
    return (
        f"methods that can take it with their default options: {', '.join(ok) or 'none'}{learned}"
    )


def check_limits(
    instances: list[Instance], options: SolveOptions, memory: int | None = None
) -> None:
    """Refuse, before any work, an instance ``options.method`` (or its polish or
    refinement) cannot take.

    Raises:
        InputError: naming the instance, its size, the estimate, the memory this
            process has (``memory``, default :func:`available_memory` of the
            method's device) and the methods that can take it.
    """
    knobs = Knobs.of(options)
    if options.method == "milp":  # its own refusal, with the reason (classical/milp.py)
        from classical.milp import check_size

        check_size(instances, knobs.milp_max_tasks)
    device = options.device if options.method in LEARNED else "cpu"
    rooms: dict[str, int] = {}

    def room(where: str) -> int:
        if where not in rooms:
            rooms[where] = memory if memory is not None else available_memory(where)
        return rooms[where]

    for (n, v), group in _groups(instances).items():
        inst = group[0]
        size = f"instance {inst.name!r} (N = {n} tasks, V = {v} UAVs)"
        steps = [(options.method, estimate(options.method, inst, knobs, len(group)), device)]
        if knobs.post_search:
            steps.append(("PyVRP's --polish or --refine", _classical("pyvrp", inst, knobs), "cpu"))
        for step, est, where in steps:
            if est.over_cap:
                raise InputError(f"{size}: {est.over_cap}; {alternatives(inst, room('cpu'))}")
            if est.bytes > room(where):
                machine = f"the {where} device" if where != "cpu" else "this machine"
                raise InputError(
                    f"{size}: {step} needs about {_size(est.bytes)} ({est.how}), but {machine} "
                    f"has {_size(room(where))} available{_hint(step, inst, knobs, room(where))}; "
                    f"{alternatives(inst, room('cpu'))}"
                )


def _hint(step: str, inst: Instance, knobs: Knobs, room: int) -> str:
    if step not in LEARNED:
        return "; leave out --polish and --refine" if step.startswith("PyVRP") else ""
    rows = largest_rows(step, inst.n_tasks, inst.n_uavs, knobs, room)
    return f"; at most {rows} rows per pass fit: lower --samples, --batch-size or --augment"
