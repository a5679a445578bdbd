"""jemalloc under the training and solving processes, where it is at hand.

Why: glibc's malloc serves every block above its mmap threshold (at most 32 MB) with
a fresh ``mmap`` and unmaps it on ``free``. A training step's activations at
N = 200 are hundreds of such blocks ([B, V, N, d] alone is 157 MB at U6, B = 256),
so every step faults in and zeroes its memory again: on the 2-core machine the
U6-N200 learner took ~50 000 page faults a second and spent ~17 % of its CPU time
in the kernel. jemalloc, told never to purge (:data:`KEEP`), keeps freed pages for
reuse: 5-7x fewer page faults and 1.3-1.7x the training step's speed there
(docs/BENCHMARKS.md, "jemalloc"). Ray ships a build of it
(``ray/core/libjemalloc.so``), so nothing is installed. The price is memory, which
a trainer gives back once an epoch (:func:`release_freed_memory`).

An allocator can only be chosen before a process starts, so the entry points
(``dldrl`` and ``pipeline/run_its.py``) re-execute themselves once with
``LD_PRELOAD`` set (:func:`reexec_with_jemalloc`); the processes they start, an
embedded Ray's workers included, inherit it, and the ITS actors get it through their
``runtime_env`` (:func:`with_jemalloc`). ``DLDRL_ALLOCATOR=system`` keeps glibc's
malloc. Only Linux is touched, and only when the library exists.

Stdlib only (and the project's error type): this runs before torch is imported.
"""

from __future__ import annotations

import importlib.util
import os
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from models.errors import InputError

#: ``jemalloc`` (the default, where found) or ``system`` (glibc's malloc).
ENV = "DLDRL_ALLOCATOR"
CHOICES = ("jemalloc", "system")
#: jemalloc's options unless ``MALLOC_CONF`` says otherwise: keep freed pages.
KEEP = "dirty_decay_ms:-1,muzzy_decay_ms:-1"
#: Set on the re-executed process, so that a failed preload cannot loop.
_REEXEC_MARK = "DLDRL_ALLOCATOR_REEXEC"


def choice(env: Mapping[str, str] | None = None) -> str:
    """The allocator asked for in ``env`` (default ``os.environ``)."""
    value = (os.environ if env is None else env).get(ENV, "jemalloc").strip().lower()
    if value not in CHOICES:
        raise InputError(f"{ENV}={value!r}: expected one of {', '.join(CHOICES)}")
    return value


def jemalloc_path() -> Path | None:
    """Ray's bundled ``libjemalloc.so``, found without importing Ray, or None."""
    try:
        spec = importlib.util.find_spec("ray")
    except (ImportError, ValueError):
        return None
    if spec is None or not spec.submodule_search_locations:
        return None
    for folder in spec.submodule_search_locations:
        lib = Path(folder) / "core" / "libjemalloc.so"
        if lib.is_file():
            return lib
    return None


def preloaded(env: Mapping[str, str] | None = None) -> bool:
    """Whether ``env``'s ``LD_PRELOAD`` (default ``os.environ``) names a jemalloc."""
    value = (os.environ if env is None else env).get("LD_PRELOAD", "")
    return any("jemalloc" in Path(p).name for p in value.replace(":", " ").split())


def preload_env_vars(env: Mapping[str, str] | None = None) -> dict[str, str]:
    """The variables that start a process under jemalloc: ``LD_PRELOAD`` with the
    library first and ``MALLOC_CONF`` (:data:`KEEP` unless set), or ``{}`` where it
    is off, missing or already there."""
    env = os.environ if env is None else env
    if not sys.platform.startswith("linux") or choice(env) != "jemalloc" or preloaded(env):
        return {}
    lib = jemalloc_path()
    if lib is None:
        return {}
    rest = env.get("LD_PRELOAD", "").strip()
    # Never give pages back: with jemalloc's default decay (10 s) the freed blocks
    # are purged and faulted in again, and a step took 2.5x glibc's page faults.
    return {"LD_PRELOAD": f"{lib} {rest}".strip(), "MALLOC_CONF": env.get("MALLOC_CONF", KEEP)}


def with_jemalloc(actor_options: dict[str, Any]) -> dict[str, Any]:
    """Ray actor options with a ``runtime_env`` that starts the actor under jemalloc,
    so that a cluster from ``ray start`` runs it too. Unchanged where this process
    (and so the Ray it started) already has it, or it is off or missing."""
    extra = preload_env_vars()
    return {**actor_options, "runtime_env": {"env_vars": extra}} if extra else actor_options


def active() -> str:
    """``jemalloc`` when this process has a jemalloc mapped, else ``system``."""
    try:
        maps = Path("/proc/self/maps").read_text(encoding="utf-8", errors="replace")
    except OSError:
        return "system"
    return "jemalloc" if "libjemalloc" in maps else "system"


def reexec_with_jemalloc() -> None:
    """Replace this process by the same command line (``sys.orig_argv``: a script,
    a console script or ``-m``) under jemalloc, when it is wanted and not there yet;
    otherwise return. Only an entry point calls it, before anything else is imported."""
    if os.environ.get(_REEXEC_MARK) or active() == "jemalloc":
        return
    try:
        extra = preload_env_vars()
    except InputError:
        return  # the command reports the bad DLDRL_ALLOCATOR itself
    if not extra:
        return
    env = {**os.environ, **extra, _REEXEC_MARK: "1"}
    sys.stdout.flush()
    sys.stderr.flush()
    os.execve(sys.executable, [sys.executable, *sys.orig_argv[1:]], env)


#: ``mallctl`` name that purges every arena (``MALLCTL_ARENAS_ALL`` is 4096).
_PURGE_ALL = b"arena.4096.purge"


def release_freed_memory() -> bool:
    """Give jemalloc's kept free pages back to the OS; True where it did.

    Why: under :data:`KEEP` jemalloc never purges, and it coalesces freed extents
    only when it purges. The lower layer's batches change shape from batch to batch
    (each is padded to its largest subset, and finished routes leave it), so the
    kept fragments stop fitting the next requests: a U4-N80 lower-only run grew
    about 1 GB an epoch until Ray's memory monitor killed it at epoch 11
    (docs/BENCHMARKS.md, "jemalloc's kept pages"). One purge an epoch bounds that,
    at the cost of faulting one batch's pages in again. Under glibc it does nothing.
    """
    if active() != "jemalloc":
        return False
    import ctypes

    try:
        mallctl = ctypes.CDLL(None).mallctl
    except (OSError, AttributeError):
        return False
    mallctl.argtypes = [ctypes.c_char_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p]
    mallctl.argtypes += [ctypes.c_size_t]
    return int(mallctl(_PURGE_ALL, None, None, None, 0)) == 0
