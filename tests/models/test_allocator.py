"""The allocator switch: jemalloc under ``dldrl`` and ``run_its.py`` where Ray ships it,
glibc's malloc with ``DLDRL_ALLOCATOR=system``. The commands' refusal of a bad value
is in ``tests/pipeline/cli/test_allocator_env.py``."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from models import allocator
from models.errors import InputError

ROOT = Path(__file__).resolve().parents[2]
LIB = allocator.jemalloc_path()
needs_jemalloc = pytest.mark.skipif(
    LIB is None or not sys.platform.startswith("linux"), reason="no jemalloc here"
)


def test_the_choice_defaults_to_jemalloc_and_refuses_other_values() -> None:
    assert allocator.choice({}) == "jemalloc"
    assert allocator.choice({"DLDRL_ALLOCATOR": " System "}) == "system"
    with pytest.raises(InputError, match=r"DLDRL_ALLOCATOR='tcmalloc': expected one of"):
        allocator.choice({"DLDRL_ALLOCATOR": "tcmalloc"})


def test_ray_ships_the_library() -> None:
    # Ray is a dependency of the project, and its wheel carries libjemalloc.so.
    assert LIB is not None
    assert LIB.name == "libjemalloc.so"
    assert LIB.is_file()


@needs_jemalloc
def test_the_preload_puts_jemalloc_first_and_keeps_what_was_there() -> None:
    keep = allocator.KEEP
    assert allocator.preload_env_vars({}) == {"LD_PRELOAD": str(LIB), "MALLOC_CONF": keep}
    assert allocator.preload_env_vars({"LD_PRELOAD": "/x/libfoo.so"}) == {
        "LD_PRELOAD": f"{LIB} /x/libfoo.so",
        "MALLOC_CONF": keep,
    }
    mine = {"MALLOC_CONF": "narenas:1"}  # the user's jemalloc options win
    assert allocator.preload_env_vars(mine)["MALLOC_CONF"] == "narenas:1"
    assert allocator.preload_env_vars({"DLDRL_ALLOCATOR": "system"}) == {}
    assert allocator.preload_env_vars({"LD_PRELOAD": "/opt/lib/libjemalloc.so.2"}) == {}
    assert allocator.preloaded({"LD_PRELOAD": "/a/libc_hook.so:/b/libjemalloc.so"})
    assert not allocator.preloaded({"LD_PRELOAD": "/a/jemalloc-free/libfoo.so"})


@needs_jemalloc
def test_actor_options_gain_a_runtime_env_only_when_needed(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.delenv("LD_PRELOAD", raising=False)
    monkeypatch.delenv("DLDRL_ALLOCATOR", raising=False)
    monkeypatch.delenv("MALLOC_CONF", raising=False)
    opts = allocator.with_jemalloc({"num_cpus": 1})
    env_vars = {"LD_PRELOAD": str(LIB), "MALLOC_CONF": allocator.KEEP}
    assert opts == {"num_cpus": 1, "runtime_env": {"env_vars": env_vars}}
    monkeypatch.setenv("DLDRL_ALLOCATOR", "system")
    assert allocator.with_jemalloc({"num_cpus": 1}) == {"num_cpus": 1}


def _script(tmp_path: Path) -> Path:
    """A script that re-executes itself as the entry points do, then reports."""
    script = tmp_path / "entry.py"
    script.write_text(
        f"import sys\nsys.path.insert(0, {str(ROOT)!r})\n"
        "from models import allocator\n"
        "allocator.reexec_with_jemalloc()\n"
        "print(allocator.active(), sys.argv[1:])\n",
        encoding="utf-8",
    )
    return script


@needs_jemalloc
@pytest.mark.parametrize(
    ("value", "expected"), [(None, "jemalloc"), ("system", "system"), ("bogus", "system")]
)
def test_an_entry_point_reexecutes_itself_under_jemalloc(
    tmp_path: Path, value: str | None, expected: str
) -> None:
    env = {k: v for k, v in os.environ.items() if not k.startswith("DLDRL_ALLOC")}
    env.pop("LD_PRELOAD", None)
    if value is not None:
        env["DLDRL_ALLOCATOR"] = value
    proc = subprocess.run(
        [sys.executable, str(_script(tmp_path)), "a b", "--flag"],
        env=env, capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    # The arguments survive the exec unchanged, and it happens once.
    assert proc.stdout.splitlines() == [f"{expected} ['a b', '--flag']"]
    assert proc.stderr == ""


_PURGE_SCRIPT = """
import sys
sys.path.insert(0, {root!r})
from models import allocator

def rss_mb():
    for line in open("/proc/self/status"):
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024

# Blocks of many sizes, as a lower batch's activations, touched and then freed.
blocks = [bytearray((1 << 20) + k * 12_345) for k in range(300)]
del blocks
kept = rss_mb()
released = allocator.release_freed_memory()
print(allocator.active(), released, round(kept - rss_mb()))
"""


@pytest.mark.parametrize(
    "preload",
    [pytest.param(True, marks=needs_jemalloc, id="jemalloc"), pytest.param(False, id="system")],
)
def test_a_purge_gives_jemallocs_kept_pages_back_and_is_a_no_op_under_glibc(
    tmp_path: Path, preload: bool
) -> None:
    script = tmp_path / "purge.py"
    script.write_text(_PURGE_SCRIPT.format(root=str(ROOT)), encoding="utf-8")
    env = {k: v for k, v in os.environ.items() if k not in ("LD_PRELOAD", "MALLOC_CONF")}
    if preload:
        env.update(LD_PRELOAD=str(LIB), MALLOC_CONF=allocator.KEEP)
    proc = subprocess.run(
        [sys.executable, str(script)], env=env, capture_output=True, text=True, timeout=60
    )
    assert proc.returncode == 0, proc.stderr
    name, released, freed_mb = proc.stdout.split()
    if preload:
        # About 300 MB were kept after the free; the purge returns most of it.
        assert (name, released) == ("jemalloc", "True")
        assert int(freed_mb) > 200
    else:
        assert (name, released) == ("system", "False")
