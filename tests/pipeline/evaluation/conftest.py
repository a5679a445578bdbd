"""Fixtures of the evaluation tests: tiny untrained DL-DRL checkpoints per module."""

from __future__ import annotations

from pathlib import Path

import pytest
from evaluation_cli import dldrl_checkpoint


@pytest.fixture(scope="module")
def checkpoints(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("ckpt")
    return {
        "its": dldrl_checkpoint(root / "its.pt", "its"),
        "independent": dldrl_checkpoint(root / "independent.pt", "independent"),
    }
