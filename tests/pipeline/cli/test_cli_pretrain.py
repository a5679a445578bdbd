"""``dldrl pretrain`` end to end on a tiny configuration: checkpoints, the curve,
resuming, and bad input. The tiny run (OP8, a small model, 2 epochs of 128
instances, one thread) takes about a second."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
import torch
from lower_cli import METRICS, TINY, Trained, assert_input_error, run_ok

from models.configs import load_config, to_dict
from models.lower.attention_model import LowerModelConfig
from models.problem.checker import check_all
from models.problem.io import load_instances, load_solutions
from models.training.config import PretrainConfig
from storage.checkpoints import load_checkpoint, save_checkpoint

# ---------------------------------------------------------------- pretrain


def test_pretrain_writes_a_checkpoint_and_one_curve_line_per_epoch(trained: Trained) -> None:
    ckpt = load_checkpoint(trained.ckpt)
    assert ckpt["layer"] == "lower"
    assert ckpt["trainer"]["epoch"] == 2
    assert ckpt["instances_seen"] == 256
    assert ckpt["train_config"] == to_dict(load_config(trained.config, PretrainConfig))
    assert ckpt["model_config"] == to_dict(
        LowerModelConfig(embed_dim=32, n_heads=4, n_layers=2, ff_hidden=64)
    )
    curve = trained.ckpt.with_suffix(".curve.jsonl").read_text(encoding="utf-8").splitlines()
    rows = [json.loads(line) for line in curve]
    assert [r["epoch"] for r in rows] == [0, 1]
    assert [r["instances_seen"] for r in rows] == [128, 256]
    assert rows == ckpt["history"]
    for r in rows:
        # OP8 with unit prizes: the greedy objective is a mean count of tasks in [0, 8]
        assert 0 < r["lower/val_greedy_objective"] <= 8
        assert r["lower/objective"] == pytest.approx(r["lower/objective"])  # not NaN
    assert sorted(p.name for p in trained.ckpt.parent.iterdir()) == [
        "lower.curve.jsonl",
        "lower.pt",
    ]
    assert "epoch 0: seen 128" in trained.stdout
    assert "epoch 1: seen 256" in trained.stdout
    assert trained.stdout.rstrip().endswith(f"checkpoint {trained.ckpt}: epoch 2, 256 instances")


def copy_run(trained: Trained, dest: Path) -> Path:
    ckpt = dest / "lower.pt"
    shutil.copy(trained.ckpt, ckpt)
    shutil.copy(trained.ckpt.with_suffix(".curve.jsonl"), dest / "lower.curve.jsonl")
    return ckpt


def test_resume_with_more_epochs_extends_the_run(
    trained: Trained, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """On resume, --config may raise train.epochs (and nothing else)."""
    ckpt = copy_run(trained, tmp_path)
    out = run_ok(["pretrain", "--out", str(ckpt), "--resume", "--no-progress"], capsys)
    assert out.strip() == f"checkpoint {ckpt}: epoch 2, 256 instances"  # finished: no-op
    longer = tmp_path / "longer.toml"
    longer.write_text(TINY.replace("epochs = 2", "epochs = 4"), encoding="utf-8")
    out = run_ok(
        ["pretrain", "--config", str(longer), "--out", str(ckpt), "--resume", "--no-progress"],
        capsys,
    )
    assert out.strip().endswith(f"checkpoint {ckpt}: epoch 4, 512 instances")
    curve = ckpt.with_suffix(".curve.jsonl").read_text().splitlines()
    assert [json.loads(x)["epoch"] for x in curve] == [0, 1, 2, 3]
    # The extended run equals a run that was asked for 4 epochs from the start.
    fresh = tmp_path / "fresh"
    fresh.mkdir()
    run_ok(
        ["pretrain", "--config", str(longer), "--out", str(fresh / "f.pt"), "--no-progress"], capsys
    )
    a, b = load_checkpoint(ckpt), load_checkpoint(fresh / "f.pt")
    assert [[r[k] for k in METRICS] for r in a["history"]] == [
        [r[k] for k in METRICS] for r in b["history"]
    ]


def test_resume_with_a_changed_config_is_refused(
    trained: Trained, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    ckpt = copy_run(trained, tmp_path)
    before = ckpt.read_bytes()
    other = tmp_path / "other.toml"
    other.write_text(TINY.replace("lr = 1e-3", "lr = 2e-3"), encoding="utf-8")
    assert_input_error(
        ["pretrain", "--config", str(other), "--out", str(ckpt), "--resume", "--no-progress"],
        capsys,
        "optim.lr",
        "train.epochs",
    )
    assert ckpt.read_bytes() == before


def test_a_run_stopped_by_max_minutes_resumes_exactly(
    trained: Trained, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    ckpt = tmp_path / "part.pt"
    curve = ckpt.with_suffix(".curve.jsonl")
    out = run_ok(
        ["pretrain", "--config", str(trained.config), "--out", str(ckpt), "--max-minutes",
         "1e-9", "--no-progress"],
        capsys,
    )  # fmt: skip
    assert "epoch 1, 128 instances" in out  # stopped after the first epoch
    assert len(curve.read_text().splitlines()) == 1
    out = run_ok(["pretrain", "--out", str(ckpt), "--resume", "--no-progress"], capsys)
    assert "epoch 1: seen 256" in out
    assert "epoch 0:" not in out
    resumed = load_checkpoint(ckpt)
    full = load_checkpoint(trained.ckpt)
    assert [[r[k] for k in METRICS] for r in resumed["history"]] == [
        [r[k] for k in METRICS] for r in full["history"]
    ]
    assert [json.loads(x) for x in curve.read_text().splitlines()] == resumed["history"]
    assert resumed["model"].keys() == full["model"].keys()
    for name, tensor in full["model"].items():
        assert torch.equal(resumed["model"][name], tensor), name


def test_pretrain_without_resume_starts_over(
    trained: Trained, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    ckpt = copy_run(trained, tmp_path)
    one = tmp_path / "one.toml"
    one.write_text(TINY.replace("epochs = 2", "epochs = 1"), encoding="utf-8")
    out = run_ok(["pretrain", "--config", str(one), "--out", str(ckpt), "--no-progress"], capsys)
    assert "epoch 1, 128 instances" in out
    assert load_checkpoint(ckpt)["trainer"]["epoch"] == 1
    assert len(ckpt.with_suffix(".curve.jsonl").read_text().splitlines()) == 1


# ---------------------------------------------------------------- solve and check


def test_pretrain_with_an_unknown_key(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    config = tmp_path / "typo.toml"
    config.write_text(TINY.replace("\nval_size = 64", "\nval_sise = 64"), encoding="utf-8")
    ckpt = tmp_path / "x.pt"
    assert_input_error(
        ["pretrain", "--config", str(config), "--out", str(ckpt), "--no-progress"],
        capsys,
        "typo.toml.train",
        "val_sise",
    )
    assert not ckpt.exists()


@pytest.mark.parametrize("resume", [False, True])
def test_pretrain_needs_a_config_or_a_checkpoint(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], resume: bool
) -> None:
    argv = ["pretrain", "--out", str(tmp_path / "x.pt"), "--no-progress"]
    assert_input_error(argv + ["--resume"] * resume, capsys, "--config")
    assert list(tmp_path.iterdir()) == []


def test_pretrain_with_a_missing_config(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert_input_error(
        ["pretrain", "--config", str(tmp_path / "no.toml"), "--out", str(tmp_path / "x.pt")],
        capsys,
        "no.toml",
        "does not exist",
    )


def test_resume_from_an_exported_model_is_refused(
    trained: Trained, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    ckpt = load_checkpoint(trained.ckpt)
    exported = save_checkpoint(
        tmp_path / "export.pt",
        {"layer": "lower", "model_config": ckpt["model_config"], "model": ckpt["model"]},
    )
    assert_input_error(
        ["pretrain", "--out", str(exported), "--resume", "--no-progress"],
        capsys,
        "not a lower-layer training checkpoint",
    )


@pytest.mark.skipif(torch.cuda.is_available(), reason="CUDA is present")
def test_pretrain_on_cuda_without_cuda(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    config = tmp_path / "gpu.toml"
    config.write_text(TINY + 'device = "cuda"\n', encoding="utf-8")
    assert_input_error(
        ["pretrain", "--config", str(config), "--out", str(tmp_path / "x.pt"), "--no-progress"],
        capsys,
        "train.device cuda",
        "CUDA is not available",
    )


@pytest.mark.gpu
@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_pretrain_and_solve_on_cuda(
    trained: Trained, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    config = tmp_path / "gpu.toml"
    config.write_text(TINY + 'device = "cuda"\n', encoding="utf-8")
    ckpt = tmp_path / "gpu.pt"
    run_ok(["pretrain", "--config", str(config), "--out", str(ckpt), "--no-progress"], capsys)
    assert load_checkpoint(ckpt)["trainer"]["epoch"] == 2
    out = tmp_path / "sol.json"
    run_ok(
        ["solve", str(trained.instances), "--method", "am", "--model", str(ckpt),
         "--device", "cuda", "--decode", "sampling", "--samples", "8", "--out", str(out)],
        capsys,
    )  # fmt: skip
    results = check_all(load_instances(trained.instances), load_solutions(out))
    assert all(r.feasible for r in results)
