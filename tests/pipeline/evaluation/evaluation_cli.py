"""Helpers of the evaluation tests: the command line in-process, its CSV files, a
bad grid's one-line error, and tiny untrained DL-DRL checkpoints."""

from __future__ import annotations

import contextlib
import csv
import io
from pathlib import Path

import torch

from models.configs import from_dict, to_dict
from models.lower.attention_model import AttentionModel
from models.upper.allocation_model import AllocationPolicy
from pipeline.cli.main import main
from pipeline.config import ITSRunConfig
from storage.checkpoints import save_checkpoint


def run_cli(argv: list[str]) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(argv)
    return code, out.getvalue(), err.getvalue()


def read_csv(path: Path) -> list[dict[str, str]]:
    with path.open(newline="", encoding="utf-8") as f:
        return list(csv.DictReader(f))


def dldrl_checkpoint(path: Path, variant: str) -> Path:
    """An untrained micro DL-DRL checkpoint (V = 2, trained-at N = 6) of an ITS variant."""
    cfg = from_dict(
        ITSRunConfig,
        {
            "problem": {"n_tasks": 6, "n_uavs": 2},
            "upper_model": {"n_uavs": 2, "embed_dim": 16, "n_heads": 2, "n_layers": 1,
                            "ff_hidden": 32},
            "lower_model": {"embed_dim": 16, "n_heads": 2, "n_layers": 1, "ff_hidden": 32},
            "its": {"variant": variant},
        },
    )  # fmt: skip
    torch.manual_seed(0)
    payload = {
        "layer": "dldrl",
        "run_config": to_dict(cfg),
        "upper_config": to_dict(cfg.upper_model),
        "lower_config": to_dict(cfg.lower_model),
        "upper": AllocationPolicy(cfg.upper_model).state_dict(),
        "lower": AttentionModel(cfg.lower_model).state_dict(),
    }
    return save_checkpoint(path, payload)


def bad_grid(tmp_path: Path, body: str) -> tuple[int, str]:
    grid = tmp_path / "bad.toml"
    grid.write_text(body)
    out = tmp_path / "o"
    code, _, err = run_cli(["evaluate", "--config", str(grid), "--out", str(out), "--no-mlflow"])
    assert "Traceback" not in err
    return code, err
