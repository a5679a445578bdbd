"""Fast inference: bf16 detection and autocast, and routing only distinct allocations."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import models.dldrl as dldrl
from models.dldrl import solve_dldrl
from models.lower.attention_model import AttentionModel, LowerModelConfig
from models.precision import (
    autocast,
    bf16_supported,
    resolve_precision,
)
from models.problem.checker import check_all
from models.problem.generate import generate_instances
from models.problem.instance import Instance


def _cpuinfo(tmp_path, flags: str) -> str:
    path = tmp_path / "cpuinfo"
    path.write_text(f"processor\t: 0\nflags\t\t: fpu sse2 {flags}\nbogomips\t: 1\n")
    return str(path)


def test_bf16_is_detected_from_the_cpu_flags(tmp_path):
    assert bf16_supported("cpu", _cpuinfo(tmp_path, "avx512f amx_bf16 amx_tile"))
    assert bf16_supported("cpu", _cpuinfo(tmp_path, "avx512_bf16"))
    assert not bf16_supported("cpu", _cpuinfo(tmp_path, "avx2 avx512f"))
    assert not bf16_supported("cpu", str(tmp_path / "missing"))


def test_resolve_precision(monkeypatch):
    assert resolve_precision("fp32", "cpu") == "fp32"
    assert resolve_precision("bf16", "cpu") == "bf16"
    monkeypatch.setenv("DLDRL_BF16", "0")
    assert resolve_precision("auto", "cpu") == "fp32"
    monkeypatch.delenv("DLDRL_BF16")
    expected = "bf16" if bf16_supported("cpu") else "fp32"
    assert resolve_precision("auto", "cpu") == expected
    with pytest.raises(ValueError, match="precision"):
        resolve_precision("fp16", "cpu")


def test_autocast_casts_matmuls_only_in_bf16():
    x = torch.randn(4, 8)
    w = torch.randn(8, 3)
    with autocast("bf16", "cpu"):
        assert (x @ w).dtype == torch.bfloat16
        d = torch.rand(4, 2, dtype=torch.float64)
        assert (d - d[:1]).norm(dim=-1).dtype == torch.float64  # lengths stay float64
    with autocast("fp32", "cpu"):
        assert (x @ w).dtype == torch.float32


def _instances(seed: int) -> list[Instance]:
    rng = np.random.default_rng(seed)
    return [
        *generate_instances(30, 3, 4, seed, max_distance=2.0),
        *generate_instances(4, 3, 3, seed + 1, max_distance=2.0),  # few tasks: repeats
        Instance(rng.random(2), rng.random((9, 2)), 3, 1.5, prizes=rng.random(9), name="prizes"),
    ]


@pytest.mark.parametrize("decode", ["greedy", "sampling"])
@pytest.mark.parametrize("augment", [1, 8])
def test_bf16_solutions_pass_the_checker(models, decode, augment):
    upper, lower = models
    insts = _instances(1)
    sols = solve_dldrl(
        upper,
        lower,
        insts,
        decode,
        samples=6,
        generator=torch.Generator().manual_seed(0),
        augment=augment,
        precision="bf16",
    )
    results = check_all(insts, sols)
    assert all(r.feasible for r in results), [r.errors for r in results if not r.feasible]


@pytest.mark.parametrize("seed", range(3))
def test_dedupe_gives_the_same_solutions_and_routes_fewer_rows(models, monkeypatch, seed):
    upper, lower = models
    insts = _instances(seed)
    routed_rows: list[int] = []
    real = dldrl.route_allocation

    def counting(*args, **kwargs):
        routed_rows.append(int(args[4].shape[0]))  # the allocation rows routed
        return real(*args, **kwargs)

    monkeypatch.setattr(dldrl, "route_allocation", counting)
    runs = {}
    for dedupe in (False, True):
        routed_rows.clear()
        sols = solve_dldrl(
            upper,
            lower,
            insts,
            "sampling",
            samples=16,
            generator=torch.Generator().manual_seed(seed),
            precision="fp32",
            dedupe=dedupe,
        )
        runs[dedupe] = ([(s.routes, s.objective) for s in sols], sum(routed_rows))
    assert runs[True][0] == runs[False][0]
    assert runs[False][1] == 16 * len(insts)
    assert runs[True][1] < runs[False][1]  # the 4-task instances repeat allocations


@pytest.mark.parametrize("seed", [0, 1])
def test_eval_encoder_in_pieces_equals_one_call(seed, monkeypatch):
    """Eval batch norm is per element, so pieces (and the gather-free norm) change nothing."""
    import models.lower.attention_model as am
    from models.lower.subproblems import SubproblemBatch

    torch.manual_seed(seed)
    model = AttentionModel(LowerModelConfig(embed_dim=32, n_heads=4, n_layers=2, ff_hidden=64))
    # Running statistics that are not the identity, as in a trained model.
    for m in model.modules():
        if isinstance(m, torch.nn.BatchNorm1d):
            m.running_mean.uniform_(-0.5, 0.5)
            m.running_var.uniform_(0.5, 2.0)
    model.eval()
    rows, width = 10, 7
    valid = torch.rand(rows, width) < 0.7
    valid[:, 0] = True
    batch = SubproblemBatch(
        coords=torch.rand(rows, width, 2, dtype=torch.float64),
        prizes=torch.rand(rows, width) * valid,
        node_valid=valid,
        choosable=valid & (torch.arange(width) > 0),
        max_length=torch.full((rows,), 2.0, dtype=torch.float64),
        task_ids=torch.arange(width - 1).repeat(rows, 1),
    )
    with torch.no_grad():
        whole = model.encode(batch)
        monkeypatch.setattr(am, "ENCODE_CHUNK_NODES", 3 * width)  # pieces of 3 subsets
        pieces = model.encode(batch)
    torch.testing.assert_close(pieces, whole, rtol=0, atol=1e-6)
    assert torch.all(whole[~valid] == 0)  # padding stays zero


def test_eval_masked_batch_norm_equals_normalising_the_valid_rows_only():
    from models.encoder import MaskedBatchNorm

    torch.manual_seed(3)
    bn = MaskedBatchNorm(8)
    bn.bn.running_mean.uniform_(-1, 1)
    bn.bn.running_var.uniform_(0.5, 2)
    bn.eval()
    x = torch.randn(4, 6, 8)
    valid = torch.rand(4, 6) < 0.6
    with torch.no_grad():
        got = bn(x, valid)
        rows = bn.bn(x[valid])  # the valid rows alone, in eval mode
    assert torch.equal(got[valid], rows)
    assert torch.all(got[~valid] == 0)
