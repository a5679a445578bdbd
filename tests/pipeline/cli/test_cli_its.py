"""``dldrl its`` and ``dldrl solve --method dl-drl`` end to end on a micro configuration."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from testkit import run_cli

from models.configs import load_config
from models.problem.checker import check_all
from models.problem.io import load_instances, load_solutions
from models.training.its_schedule import its_schedule
from pipeline.config import ITSRunConfig

MICRO = """\
threads = 1
[problem]
n_tasks = 8
n_uavs = 2
[upper_model]
n_uavs = 2
embed_dim = 16
n_heads = 2
n_layers = 1
ff_hidden = 32
[lower_model]
embed_dim = 16
n_heads = 2
n_layers = 1
ff_hidden = 32
[upper]
epoch_size = 64
batch_size = 32
val_size = 32
[upper.baseline]
eval_size = 32
[lower]
epoch_size = 64
batch_size = 32
val_size = 32
[lower.baseline]
eval_size = 32
[its]
pretrain_epochs = 1
epochs = 3
intensive_epochs = 2
continuous_epochs = 2
"""


@pytest.fixture(scope="module")
def its_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    root = tmp_path_factory.mktemp("its")
    cfg = root / "micro.toml"
    cfg.write_text(MICRO, encoding="utf-8")
    ckpt = root / "its.pt"
    code, out, err = run_cli(["its", "--config", str(cfg), "--out", str(ckpt), "--max-steps", "4"])
    assert code == 0, err
    assert "step 4/" in out
    code, out, err = run_cli(["its", "--out", str(ckpt), "--resume", "--quiet"])
    assert code == 0, err
    n = len(list(its_schedule(load_config(cfg, ITSRunConfig).its)))
    assert f"step {n}/{n}" in out
    curve = [json.loads(x) for x in ckpt.with_suffix(".curve.jsonl").read_text().splitlines()]
    assert [c["step"] for c in curve] == list(range(n))
    return root, ckpt


@pytest.mark.parametrize("decode", ["greedy", "sampling"])
def test_solve_with_dldrl_checkpoint_is_checked_feasible(its_run, decode):
    root, ckpt = its_run
    inst = root / "u2.json"
    assert (
        run_cli(
            [
                "generate",
                "--tasks",
                "15",
                "--uavs",
                "2",
                "--count",
                "6",
                "--seed",
                "3",
                "--out",
                str(inst),
            ]
        )[0]
        == 0
    )
    out = root / f"sol-{decode}.json"
    code, _stdout, err = run_cli(
        [
            "solve",
            str(inst),
            "--method",
            "dl-drl",
            "--model",
            str(ckpt),
            "--decode",
            decode,
            "--samples",
            "8",
            "--out",
            str(out),
        ]
    )
    assert code == 0, err
    sols = load_solutions(out)
    assert all(r.feasible for r in check_all(load_instances(inst), sols))
    assert all(len(s.routes) == 2 for s in sols)
    assert run_cli(["check", str(inst), str(out)])[0] == 0


def test_dldrl_errors_are_clean(its_run, tmp_path):
    _root, ckpt = its_run
    inst = tmp_path / "u3.json"
    assert (
        run_cli(
            [
                "generate",
                "--tasks",
                "5",
                "--uavs",
                "3",
                "--count",
                "1",
                "--seed",
                "3",
                "--out",
                str(inst),
            ]
        )[0]
        == 0
    )
    code, _, err = run_cli(
        [
            "solve",
            str(inst),
            "--method",
            "dl-drl",
            "--model",
            str(ckpt),
            "--out",
            str(tmp_path / "s.json"),
        ]
    )
    assert code == 2
    assert "V=3" in err
    assert "Traceback" not in err
    code, _, err = run_cli(["solve", str(inst), "--method", "dl-drl", "--out", str(tmp_path / "s")])
    assert code == 2
    assert "--model" in err
    code, _, err = run_cli(["its", "--out", str(tmp_path / "none.pt")])
    assert code == 2
    assert "--config" in err
