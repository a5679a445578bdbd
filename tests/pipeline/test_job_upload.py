"""What `ray job submit --working-dir .` uploads: under Ray's limit, with every
checkpoint a shipped config starts from.

The file set is the repository's tracked files (a fresh clone's), filtered by Ray's
own reading of .gitignore and .rayignore, as its upload walks them: a path is left
out when it or a folder above it matches.
"""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

from ray._private.runtime_env.packaging import get_excludes_from_ignore_files

ROOT = Path(__file__).resolve().parents[2]
#: The dashboard's request-body limit that a working-dir upload must stay under.
RAY_UPLOAD_LIMIT = 100 * 1024 * 1024


def _uploaded() -> list[str]:
    """Tracked paths (relative, posix) that the upload keeps."""
    excludes = get_excludes_from_ignore_files(ROOT, include_gitignore=True)
    tracked = subprocess.run(
        ["git", "ls-files"], cwd=ROOT, capture_output=True, text=True, check=True, timeout=60
    ).stdout.split()
    return [
        name
        for name in tracked
        # the path itself and every folder above it, short of the root
        if not any(e(ROOT / p) for p in (Path(name), *Path(name).parents[:-1]) for e in excludes)
    ]


def _started_from() -> set[str]:
    refs: set[str] = set()
    for toml in [*ROOT.glob("configs/**/*.toml"), *ROOT.glob("tests/data/*.toml")]:
        refs |= set(re.findall(r"checkpoints/[A-Za-z0-9_.-]+\.pt", toml.read_text()))
    return refs


def test_every_checkpoint_a_shipped_config_starts_from_is_uploaded() -> None:
    missing = sorted(_started_from() - set(_uploaded()))
    assert not missing, f"add to .rayignore as !PATH (a job could not start from them): {missing}"


def test_the_upload_stays_under_rays_limit() -> None:
    size = sum((ROOT / name).stat().st_size for name in _uploaded() if (ROOT / name).is_file())
    assert size < RAY_UPLOAD_LIMIT * 0.9, f"upload {size / 2**20:.1f} MiB"


def test_the_ignore_rules_leave_out_what_a_job_never_reads() -> None:
    uploaded = set(_uploaded())
    assert "pipeline/run_its.py" in uploaded
    assert not any(p.startswith(("docs/", "tests/", ".git/")) for p in uploaded)
    assert "checkpoints/dldrl-cont-u6-n500.pt" not in uploaded  # started from by no config
