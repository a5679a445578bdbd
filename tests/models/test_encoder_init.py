"""The attention initialisation is pinned: Kool's uniform(±1/sqrt(fan)) on the fused
qkv weight (fan = d), which beat the per-head bound 1/sqrt(d/M) in the upper-layer
A/B of docs/BENCHMARKS.md. A change to it must be a decision, not an accident."""

from __future__ import annotations

import math

import pytest
import torch

from models.encoder import MultiHeadAttention


@pytest.mark.parametrize(("dim", "heads"), [(128, 8), (32, 4)])
def test_qkv_and_output_weights_are_uniform_within_one_over_sqrt_d(dim, heads):
    torch.manual_seed(0)
    mha = MultiHeadAttention(dim, heads)
    bound = 1.0 / math.sqrt(dim)
    for w in (mha.qkv.weight, mha.out.weight):
        w = w.detach()
        assert float(w.abs().max()) <= bound
        # Uniform on [-b, b]: the largest of thousands of draws is close to b, and the
        # standard deviation is b / sqrt(3); the per-head bound would be sqrt(M) larger.
        assert float(w.abs().max()) > 0.95 * bound
        assert float(w.std()) == pytest.approx(bound / math.sqrt(3), rel=0.05)
