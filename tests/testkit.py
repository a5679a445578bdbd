"""Helpers shared by test files in several folders: ``import testkit``.

``tests/`` is on ``sys.path`` because pytest imports ``tests/conftest.py`` with its
folder prepended (there is no ``tests/__init__.py``), as the folder helpers
``lower_cli`` and ``evaluation_cli`` are found beside their conftests.
"""

from __future__ import annotations

import contextlib
import io
from pathlib import Path
from typing import Any

import pytest

from pipeline.cli.main import main

#: The micro ITS run of the pipeline tests (U2-N8, tiny models), as a TOML file.
MICRO_TOML = Path(__file__).resolve().parent / "data" / "its_micro.toml"

#: The tiny attention model of the micro ITS configs, either layer (the upper one
#: adds ``n_uavs``). A fresh dict per use: ``{"n_uavs": 2, **TINY_MODEL}``.
TINY_MODEL: dict[str, Any] = {"embed_dim": 16, "n_heads": 2, "n_layers": 1, "ff_hidden": 32}


def run_cli(argv: list[str]) -> tuple[int, str, str]:
    """``dldrl ARGV`` in-process: its exit code, stdout and stderr."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(argv)
    return code, out.getvalue(), err.getvalue()


def run_ok(argv: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    """``dldrl ARGV`` in-process, which must exit 0 (else its stderr is shown): stdout."""
    code = main(argv)
    out, err = capsys.readouterr()
    assert code == 0, err
    return out
