"""The models on a CUDA GPU: solving, both layers' bf16 training steps, re-scoring.

Skipped without CUDA. ``benchmarks/device_check.sh`` runs this file on a GPU
machine, which may have only torch, numpy and pytest: so it imports nothing else.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from models.dldrl import DLDRLPolicy, solve_dldrl
from models.lower.attention_model import AttentionModel
from models.problem.checker import check_solution
from models.problem.generate import generate_instances
from models.training.step_speed import measure_step
from models.upper.allocation_model import AllocationPolicy, UpperModelConfig
from models.upper.dataset import UniformInstanceDataset

pytestmark = [
    pytest.mark.gpu,
    pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA"),
]


def test_solve_on_cuda_gives_checked_solutions() -> None:
    torch.manual_seed(0)
    upper = AllocationPolicy(UpperModelConfig(3)).cuda()
    lower = AttentionModel().cuda()
    instances = generate_instances(30, 3, 6, seed=1)
    for decode, samples in (("greedy", 1), ("sampling", 16)):
        solutions = solve_dldrl(
            upper, lower, instances, decode, samples, generator=torch.Generator("cuda")
        )
        for inst, sol in zip(instances, solutions, strict=True):
            result = check_solution(inst, sol)
            assert result.feasible, result.errors


@pytest.mark.parametrize("layer", ["upper", "lower"])
def test_bf16_training_step_on_cuda(layer: str) -> None:
    speed = measure_step(layer, 20, 2, 16, "auto", steps=1, device="cuda")
    assert speed.precision == ("bf16" if torch.cuda.is_bf16_supported() else "fp32")
    assert math.isfinite(speed.inst_per_s)
    assert speed.inst_per_s > 0


def test_score_on_cuda_equals_cpu() -> None:
    torch.manual_seed(0)
    upper = AllocationPolicy(UpperModelConfig(4))
    tasks = torch.randn(4, 25, 128)
    uav = torch.from_numpy(np.random.default_rng(0).integers(0, 4, (4, 25)))
    cpu = upper.score(tasks, uav)
    gpu = upper.cuda().score(tasks.cuda(), uav.cuda()).cpu()
    torch.testing.assert_close(gpu, cpu, rtol=1e-3, atol=1e-3)


def test_policy_rollout_on_cuda_under_bf16_autocast() -> None:
    torch.manual_seed(0)
    policy = DLDRLPolicy(AllocationPolicy(UpperModelConfig(2)), AttentionModel()).cuda()
    batch = UniformInstanceDataset.generate(15, 8, 0, device="cuda").batch(np.arange(8))
    with torch.autocast("cuda", dtype=torch.bfloat16):
        roll = policy(batch, "sample", 2, torch.Generator("cuda").manual_seed(0))
    assert roll.cost.shape == (8, 2)
    assert torch.isfinite(roll.log_likelihood).all()
