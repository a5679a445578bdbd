"""Fixtures shared by the model tests."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import torch

from models.configs import load_config
from models.lower.attention_model import AttentionModel, LowerModelConfig
from models.problem.generate import generate_instances
from models.problem.instance import Instance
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


@pytest.fixture
def solver_instances() -> Callable[[int], list[Instance]]:
    """Instances for the DL-DRL solver at V = 3, by seed: 5 uniform ones of 25 tasks,
    one in metres, one with prizes, an empty one and one of a single task."""

    def make(seed: int) -> list[Instance]:
        rng = np.random.default_rng(seed)
        out = generate_instances(25, 3, 5, seed, max_distance=2.0)
        out += [
            Instance(rng.random(2) * 500, rng.random((12, 2)) * 900, 3, 700.0, name="metres"),
            Instance(
                rng.random(2), rng.random((9, 2)), 3, 1.5, prizes=rng.random(9), name="prizes"
            ),
            Instance(np.zeros(2), np.zeros((0, 2)), 3, 2.0, name="empty"),
            Instance(np.zeros(2), np.array([[0.1, 0.1]]), 3, 2.0, name="one task"),
        ]
        return out

    return make
