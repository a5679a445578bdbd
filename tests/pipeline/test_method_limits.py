"""pipeline/method_limits.py: each method's memory estimate and caps, checked by hand,
against the memory this process really has, and against one real solve's peak RSS."""

from __future__ import annotations

import json
import resource
import subprocess
import sys
from pathlib import Path

import pytest

from models.errors import InputError
from models.problem.generate import generate_instances
from models.problem.instance import Instance
from pipeline.method_limits import (
    KMEANS_VND_MAX_TASKS,
    LEARNED,
    MIB,
    Knobs,
    available_memory,
    check_limits,
    estimate,
    largest_rows,
    learned_bytes,
    rows_per_pass,
)
from pipeline.solvers import METHODS, SolveOptions

ROOT = Path(__file__).resolve().parents[2]
GIB = 2**30


def one(n: int, v: int = 4) -> Instance:
    return generate_instances(n, v, 1, seed=1)[0]


def test_every_method_has_an_estimate() -> None:
    inst = one(50)
    for method in METHODS:
        est = estimate(method, inst, Knobs())
        assert 0 < est.bytes < GIB, method
        assert est.how


def test_the_classical_estimates_by_hand() -> None:
    inst = one(1000)
    n = 1002  # the depot, 1000 tasks and an end node
    assert estimate("ortools", inst, Knobs()).bytes == 52 * n * n + 40 * MIB
    assert estimate("pyvrp", inst, Knobs()).bytes == 32 * n * n + 32 * MIB
    assert estimate("kmeans-vnd", inst, Knobs()).bytes == 24 * 1000 * 4 + 32 * n * n + 32 * MIB
    milp = estimate("milp", one(20), Knobs())
    assert milp.bytes == int(2.5 * 1024 * 4 * 22 * 22) + 64 * MIB
    assert not milp.over_cap
    assert estimate("milp", one(31), Knobs()).over_cap == "milp takes at most 30 tasks"
    assert not estimate("kmeans-vnd", one(KMEANS_VND_MAX_TASKS), Knobs()).over_cap
    assert estimate("kmeans-vnd", one(KMEANS_VND_MAX_TASKS + 1), Knobs()).over_cap


@pytest.mark.parametrize(
    ("method", "group", "knobs", "rows"),
    [
        ("dl-drl", 10, Knobs(), 10),  # greedy: the 10 instances in one pass of 64
        ("dl-drl", 1000, Knobs(), 64),  # batch 256 // V = 4 instances per pass
        ("dl-drl", 1000, Knobs(decode="sampling", samples=128), 128),  # one instance
        ("dl-drl", 1000, Knobs(decode="sampling", samples=16), 64),  # 4 instances x 16
        ("dl-drl", 1000, Knobs(augment=8), 64),  # 8 instances x 8 copies
        ("am", 1000, Knobs(decode="sampling", samples=1280), 1280),
        ("kmeans-am", 1000, Knobs(decode="sampling", samples=1280), 4 * 1280),
        ("kmeans-am", 1000, Knobs(), 256),  # 64 instances x 4 clusters
    ],
)
def test_rows_per_pass_follow_each_solvers_batching(
    method: str, group: int, knobs: Knobs, rows: int
) -> None:
    assert rows_per_pass(method, group, 4, knobs) == rows


def test_the_learned_estimate_by_hand() -> None:
    greedy = Knobs()
    # dl-drl, N = 1000, V = 4, one row: 512 MiB + 2 KiB x 1001 + 2 KiB x 4 x 251.
    assert learned_bytes("dl-drl", 1000, 4, 1, greedy) == 512 * MIB + 2048 * (1001 + 4 * 251)
    lower = Knobs(lower_routes=72)  # --lower-augment 8 --lower-samples 8: 28 subsets a pass
    assert learned_bytes("dl-drl", 500, 4, 64, lower) == (
        512 * MIB + 2048 * 64 * 501 + 5 * 1024 * 28 * 72 * 126
    )
    sampling = Knobs(decode="sampling", samples=1280)
    assert learned_bytes("kmeans-am", 1000, 4, 5120, sampling) == 512 * MIB + 5 * 1024 * 5120 * 251
    # The project's large-scale case fits in well under a GiB.
    assert estimate("dl-drl", one(60_000), greedy).bytes < GIB
    rows = largest_rows("dl-drl", 50, 4, greedy, 8 * GIB)
    assert learned_bytes("dl-drl", 50, 4, rows, greedy) <= 8 * GIB
    assert learned_bytes("dl-drl", 50, 4, rows + 1, greedy) > 8 * GIB


def test_the_memory_is_the_least_of_meminfo_and_the_address_space() -> None:
    with open("/proc/meminfo", encoding="ascii") as f:
        meminfo = next(int(x.split()[1]) * 1024 for x in f if x.startswith("MemAvailable:"))
    room = available_memory()
    assert 0 < room <= meminfo
    soft, hard = resource.getrlimit(resource.RLIMIT_AS)
    with open("/proc/self/status", encoding="ascii") as f:
        vm = next(int(x.split()[1]) * 1024 for x in f if x.startswith("VmSize:"))
    resource.setrlimit(resource.RLIMIT_AS, (vm + GIB, hard))
    try:
        limited = available_memory()
    finally:
        resource.setrlimit(resource.RLIMIT_AS, (soft, hard))
    # The 1 GiB of room (less what was mapped since), unless the machine has less.
    assert min(0.9 * GIB, 0.9 * room) <= limited <= GIB


def test_check_limits_refuses_by_the_given_memory_and_names_everything() -> None:
    inst = one(4000)
    options = SolveOptions(method="ortools")
    check_limits([inst], options, memory=900 * MIB)  # 52 x 4002^2 B + 40 MiB = 834 MiB
    with pytest.raises(InputError) as info:
        check_limits([inst], options, memory=600 * MIB)
    # pyvrp and kmeans-vnd need 521 MiB, dl-drl 512 MiB + 2 KiB x (4001 + 4 x 1001).
    assert str(info.value) == (
        f"instance {inst.name!r} (N = 4000 tasks, V = 4 UAVs): ortools needs about 834 MiB "
        "(52 B x (N + 2)^2 + 40 MiB), but this machine has 600 MiB available; methods that "
        "can take it with their default options: dl-drl, dl-drl-i, pyvrp, kmeans-vnd, "
        "kmeans-am (the learned ones with --model)"
    )
    model = str(ROOT / "checkpoints" / "dldrl-u4-n80.pt")
    polished = SolveOptions(method="dl-drl", model=model, polish=True)
    big = one(6000)  # dl-drl 535 MiB, PyVRP 32 x 6002^2 B + 32 MiB = 1.1 GiB
    with pytest.raises(InputError) as info:
        check_limits([big], polished, memory=GIB)
    assert str(info.value).startswith(
        f"instance {big.name!r} (N = 6000 tasks, V = 4 UAVs): PyVRP's --polish or --refine "
        "needs about 1.1 GiB (32 B x (N + 2)^2 + 32 MiB), but this machine has 1 GiB "
        "available; leave out --polish and --refine; "
    )


def test_learned_methods_are_limited_per_pass_not_per_file() -> None:
    model = str(ROOT / "checkpoints" / "dldrl-u4-n80.pt")
    many = generate_instances(50, 4, 100, seed=0)
    greedy = SolveOptions(method="dl-drl", model=model, batch_size=10**12)
    check_limits(many, greedy)  # 100 rows of 51 nodes
    sampling = SolveOptions(
        method="dl-drl", model=model, decode="sampling", samples=10**6, batch_size=10**12
    )
    with pytest.raises(InputError, match=r"R = 100000000 rows per pass"):
        check_limits(many, sampling)
    assert all(m in METHODS for m in LEARNED)


PEAK = """
import json
from models.problem.generate import generate_instances
from pipeline.solvers import SolveOptions, solve

def hwm():  # this process's peak RSS (ru_maxrss would start at the parent's)
    with open("/proc/self/status", encoding="ascii") as f:
        return next(int(x.split()[1]) * 1024 for x in f if x.startswith("VmHWM:"))

inst = generate_instances(2000, 4, 1, seed=1)
before = hwm()
solve(inst, SolveOptions(method="pyvrp", time_limit=0.5))
print(json.dumps(hwm() - before))
"""


def test_a_real_pyvrp_solve_peaks_below_its_estimate() -> None:
    """The peak RSS of a fresh process grows by about 130 MB over the solve."""
    run = subprocess.run(
        [sys.executable, "-c", PEAK], capture_output=True, text=True, check=True, cwd=ROOT
    )
    grew = json.loads(run.stdout.strip().splitlines()[-1])
    assert 0 < grew <= estimate("pyvrp", one(2000), Knobs()).bytes
