"""Fixtures shared by the model tests."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest
import torch

from models.configs import load_config
from models.lower.attention_model import AttentionModel, LowerModelConfig
from models.upper.allocation_model import AllocationPolicy, UpperModelConfig
from pipeline.config import ITSRunConfig


@pytest.fixture(scope="module")
def models() -> tuple[AllocationPolicy, AttentionModel]:
    """A tiny untrained DL-DRL pair for V = 3 (upper, lower), in eval mode, seeded."""
    torch.manual_seed(0)
    upper = AllocationPolicy(UpperModelConfig(3, 32, 4, 2, 64)).eval()
    lower = AttentionModel(LowerModelConfig(embed_dim=32, n_heads=4, n_layers=2, ff_hidden=64))
    return upper, lower.eval()


@pytest.fixture
def its_config(tmp_path: Path) -> Callable[[str], ITSRunConfig]:
    """Loads an ITS run config for a 12-task, 3-UAV problem plus the given TOML text."""

    def load(text: str) -> ITSRunConfig:
        path = tmp_path / "its.toml"
        path.write_text(
            "[problem]\nn_tasks = 12\nn_uavs = 3\n[upper_model]\nn_uavs = 3\n" + text,
            encoding="utf-8",
        )
        return load_config(path, ITSRunConfig)

    return load
