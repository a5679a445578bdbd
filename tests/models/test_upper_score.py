"""The gather-based re-scoring of allocations (``AllocationPolicy.score``).

Hand-checked ``context_sources`` fixtures, and properties over seeds against the
cumulative-max formulation it replaced (values and gradients), plus the bf16
autocast training path of the encoder's attention.
"""

from __future__ import annotations

import pytest
import torch
from torch import Tensor

from models.encoder import MultiHeadAttention
from models.upper.allocation_model import AllocationPolicy, UpperModelConfig, context_sources


def cummax_score(policy: AllocationPolicy, tasks: Tensor, uav: Tensor) -> Tensor:
    """The previous ``score``: shifted cumulative max over [BS, V, N, d]."""
    bs, n, d = tasks.shape
    v = policy.n_uavs
    mine = torch.nn.functional.one_hot(uav, v).bool().transpose(1, 2)[..., None]
    seq = torch.where(mine, tasks[:, None], torch.full_like(tasks[:, None], float("-inf")))
    running = seq.cummax(dim=2).values
    before = torch.cat(
        [torch.full_like(running[:, :, :1], float("-inf")), running[:, :, :-1]], dim=2
    )
    context = torch.where(torch.isinf(before), torch.zeros_like(before), before)
    context = context.transpose(1, 2).reshape(bs, n, v * d)
    logp = policy._contexts_to_logp(context, policy._task_term(tasks))
    return logp.gather(2, uav[..., None]).squeeze(2)


def test_context_sources_by_hand() -> None:
    # N = 4 tasks, V = 2 UAVs, d = 2 channels; UAV of each task: 0, 1, 0, 0.
    tasks = torch.tensor([[[3.0, 1.0], [5.0, 5.0], [1.0, 2.0], [4.0, 4.0]]])
    uav = torch.tensor([[0, 1, 0, 0]])
    src = context_sources(tasks, uav, 2).view(4, 2, 2)  # [step, UAV, channel]
    none = 4
    expected = torch.tensor(
        [
            [[none, none], [none, none]],  # step 0: nothing allocated yet
            [[0, 0], [none, none]],  # step 1: UAV 0 holds task 0
            [[0, 0], [1, 1]],  # step 2: UAV 1 holds task 1
            [[0, 2], [1, 1]],  # step 3: UAV 0 holds 0 and 2; channel 1 max is task 2
        ]
    )
    assert torch.equal(src, expected)


def test_context_sources_take_the_first_of_equal_values() -> None:
    tasks = torch.tensor([[[2.0], [2.0], [0.0]]])
    src = context_sources(tasks, torch.tensor([[0, 0, 0]]), 1).view(3)
    assert src.tolist() == [3, 0, 0]


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize(("n", "v"), [(1, 2), (9, 3), (30, 4)])
def test_score_equals_the_cummax_formulation(seed: int, n: int, v: int) -> None:
    torch.manual_seed(seed)
    policy = AllocationPolicy(UpperModelConfig(v, embed_dim=16, n_heads=2, ff_hidden=32))
    tasks = torch.randn(3, n, 16, requires_grad=True)
    uav = torch.randint(0, v, (3, n), generator=torch.Generator().manual_seed(seed))
    new = policy.score(tasks, uav)
    old = cummax_score(policy, tasks, uav)
    torch.testing.assert_close(new, old, rtol=0, atol=0)
    (g_new,) = torch.autograd.grad(new.sum(), tasks)
    (g_old,) = torch.autograd.grad(old.sum(), tasks)
    torch.testing.assert_close(g_new, g_old, rtol=1e-6, atol=1e-6)


def test_training_attention_under_bf16_autocast_runs_in_fp32() -> None:
    torch.manual_seed(0)
    mha = MultiHeadAttention(32, 4)
    h = torch.randn(5, 7, 32, requires_grad=True)
    mask = torch.ones(5, 1, 1, 7, dtype=torch.bool)
    mask[0, ..., 5:] = False
    with torch.autocast("cpu", dtype=torch.bfloat16):
        y = mha(h, mask)
    ref = mha(h, mask)
    # bf16 projections only: close to fp32, and the backward goes through.
    torch.testing.assert_close(y.float(), ref, rtol=0.05, atol=0.05)
    y.float().sum().backward()
    assert h.grad is not None
    assert torch.isfinite(h.grad).all()
