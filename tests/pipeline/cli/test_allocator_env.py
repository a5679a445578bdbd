"""``DLDRL_ALLOCATOR`` with a value it does not know: one line and exit 2, from
``dldrl`` and from ``pipeline/run_its.py``, before anything is read or started."""

from __future__ import annotations

from pathlib import Path

import pytest

from pipeline.cli.main import main as dldrl
from pipeline.run_its import main as run_its

ROOT = Path(__file__).resolve().parents[3]


def test_the_commands_refuse_a_bad_allocator_in_one_line(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setenv("DLDRL_ALLOCATOR", "tcmalloc")
    assert dldrl(["check", "--help"]) == 2
    assert capsys.readouterr().err.splitlines() == [
        "dldrl: error: DLDRL_ALLOCATOR='tcmalloc': expected one of jemalloc, system"
    ]
    assert run_its(["--config", str(ROOT / "configs" / "its_u4_n20_tiny.toml")]) == 2
    assert capsys.readouterr().err.splitlines() == [
        "run_its.py: error: DLDRL_ALLOCATOR='tcmalloc': expected one of jemalloc, system"
    ]
