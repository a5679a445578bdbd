"""Fixtures shared by the model tests."""

from __future__ import annotations

import pytest
import torch

from models.lower.attention_model import AttentionModel, LowerModelConfig
from models.upper.allocation_model import AllocationPolicy, UpperModelConfig


@pytest.fixture(scope="module")
def models() -> tuple[AllocationPolicy, AttentionModel]:
    """A tiny untrained DL-DRL pair for V = 3 (upper, lower), in eval mode, seeded."""
    torch.manual_seed(0)
    upper = AllocationPolicy(UpperModelConfig(3, 32, 4, 2, 64)).eval()
    lower = AttentionModel(LowerModelConfig(embed_dim=32, n_heads=4, n_layers=2, ff_hidden=64))
    return upper, lower.eval()
