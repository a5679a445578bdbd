"""Shared by the lower-layer command tests: the tiny pretraining config, a module's
trained run, and the command-line assertions."""

from __future__ import annotations

import contextlib
import io
from dataclasses import dataclass
from pathlib import Path

import pytest
from testkit import run_ok as run_ok  # the command tests import it from here

from models.problem.io import load_instances, save_instances
from pipeline.cli.main import main

TINY = """\
[problem]
n_tasks = 8

[lower_model]
embed_dim = 32
n_heads = 4
n_layers = 2
ff_hidden = 64

[optim]
lr = 1e-3

[baseline]
kind = "rollout"
eval_size = 64

[train]
epochs = 2
epoch_size = 128
batch_size = 32
val_size = 64
seed = 3
threads = 1
"""

# Compared between runs; wall-clock metrics naturally differ.
METRICS = ("lower/loss", "lower/objective", "lower/grad_norm", "lower/val_greedy_objective")


def assert_input_error(argv: list[str], capsys: pytest.CaptureFixture[str], *needles: str) -> str:
    code = main(argv)
    err = capsys.readouterr().err
    assert code == 2, err
    assert "Traceback" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("dldrl: error: "), err
    for needle in needles:
        assert needle in err, err
    return err


@dataclass(frozen=True)
class Trained:
    config: Path
    ckpt: Path
    stdout: str
    instances: Path  # single-UAV instances with 0, 8 and 12 tasks


def train_tiny(tmp_path_factory: pytest.TempPathFactory) -> Trained:
    root = tmp_path_factory.mktemp("lower")
    config = root / "tiny.toml"
    config.write_text(TINY, encoding="utf-8")
    ckpt = root / "ckpt" / "lower.pt"
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        code = main(["pretrain", "--config", str(config), "--out", str(ckpt), "--no-progress"])
    assert code == 0
    instances = root / "instances.json"
    parts = []
    for n, count in (("8", "4"), ("12", "3"), ("0", "1")):
        part = root / f"n{n}.jsonl"
        with contextlib.redirect_stdout(io.StringIO()):
            code = main(
                ["generate", "--tasks", n, "--uavs", "1", "--count", count, "--seed", "5",
                 "--out", str(part)]
            )  # fmt: skip
        assert code == 0
        parts += load_instances(part)
    save_instances(instances, parts)
    return Trained(config, ckpt, buf.getvalue(), instances)
