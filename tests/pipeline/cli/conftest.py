"""Fixtures of the command tests: one tiny pretraining run per module."""

from __future__ import annotations

import pytest
from lower_cli import Trained, train_tiny


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory) -> Trained:
    return train_tiny(tmp_path_factory)
