"""Helpers of the evaluation tests: their CSV files, a bad grid's one-line error, and
tiny untrained DL-DRL checkpoints (the command line in-process is ``testkit.run_cli``)."""

from __future__ import annotations

import csv
from pathlib import Path

import torch
from testkit import TINY_MODEL, run_cli

from models.configs import from_dict, to_dict
from models.lower.attention_model import AttentionModel
from models.upper.allocation_model import AllocationPolicy
from pipeline.config import ITSRunConfig
from storage.checkpoints import save_checkpoint


def read_csv(path: Path) -> list[dict[str, str]]:
    with path.open(newline="", encoding="utf-8") as f:
        return list(csv.DictReader(f))


def dldrl_checkpoint(path: Path, variant: str) -> Path:
    """An untrained micro DL-DRL checkpoint (V = 2, trained-at N = 6) of an ITS variant."""
    cfg = from_dict(
        ITSRunConfig,
        {
            "problem": {"n_tasks": 6, "n_uavs": 2},
            "upper_model": {"n_uavs": 2, **TINY_MODEL},
            "lower_model": {**TINY_MODEL},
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
