"""benchmarks.step_flops: the attention FLOP count by hand, and the script end to end."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import torch
import torch.nn.functional as F
from torch.utils.flop_counter import FlopCounterMode

from benchmarks.step_flops import _ATTENTION, matmul_gflops

ROOT = Path(__file__).resolve().parents[2]


def test_cpu_attention_is_counted_as_its_two_products() -> None:
    # q, k, v of [b=1, h=2, s=3, d=4]: q k^T and (softmax) v are each 1*2 products of
    # a [3, 4] x [4, 3] (or [3, 3] x [3, 4]) matrix, 2 * 3 * 4 * 3 = 72 FLOPs apiece.
    q, k, v = (torch.randn(1, 2, 3, 4, requires_grad=True) for _ in range(3))
    counter = FlopCounterMode(display=False, custom_mapping=_ATTENTION)
    with counter:
        out = F.scaled_dot_product_attention(q, k, v)
    assert counter.get_total_flops() == 2 * 2 * 72
    # backward (the counter starts again at zero): flash attention recomputes the
    # scores, then one product each for the gradients of v, the scores, q and k
    with counter:
        out.sum().backward()
    assert counter.get_total_flops() == 5 * 2 * 72


def test_matmul_rate_is_positive_and_finite() -> None:
    rate = matmul_gflops(64, 64, 64, reps=2)
    assert 0 < rate < 1e6


def test_the_script_prints_one_line_per_layer_and_nothing_else() -> None:
    run = subprocess.run(
        [
            sys.executable,
            "-m",
            "benchmarks.step_flops",
            "--tasks",
            "10",
            "--uavs",
            "2",
            "--batch",
            "4",
            "--steps",
            "1",
            "--top",
            "3",
            "--gemm",
            "64",
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
        check=True,
    )
    assert run.stderr == ""
    lines = [json.loads(line) for line in run.stdout.splitlines()]
    assert [r["layer"] for r in lines] == ["upper", "lower"]
    for r in lines:
        assert r["gflop_per_instance"] > 0
        assert r["achieved_gflops"] > 0
        assert r["bound_inst_per_s"] > 0
        assert 0.9 < sum(r["flop_share"].values()) <= 1.0 + 1e-6
        assert len(r["top_self_cpu"]) == 3
        assert all(0 <= op["share"] <= 1 for op in r["top_self_cpu"])
