"""``dldrl bench train`` end to end (tiny sizes: speed itself is never asserted)."""

from __future__ import annotations

import json

import pytest

from models.precision import resolve_precision
from pipeline.cli.main import main


@pytest.mark.parametrize("layer", ["upper", "lower"])
def test_bench_train_prints_one_json_line(layer: str, capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["bench", "train", "--tasks", "8", "--uavs", "2", "--batch", "4", "--steps", "1"]
    assert main([*argv, "--layer", layer, "--json"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 1
    result = json.loads(lines[0])
    assert result["layer"] == layer
    assert (result["tasks"], result["uavs"], result["batch"]) == (8, 2, 4)
    assert result["fast_inst_per_s"] > 0
    assert result["reference_inst_per_s"] > 0
    assert result["threads"] >= 1
    assert result["bf16"] is (resolve_precision("auto", "cpu") == "bf16")


@pytest.mark.parametrize("layer", ["upper", "lower"])
def test_bench_train_times_an_imitation_step_too(
    layer: str, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = ["bench", "train", "--tasks", "8", "--uavs", "2", "--batch", "4", "--steps", "1"]
    assert main([*argv, "--layer", layer, "--imitate", "--json"]) == 0
    result = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert result["imitation_inst_per_s"] > 0
    assert main([*argv, "--layer", layer, "--imitate"]) == 0
    assert "x the RL step" in capsys.readouterr().out


def test_bench_train_human_output(capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["bench", "train", "--tasks", "6", "--uavs", "2", "--batch", "2", "--steps", "1"]
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert "fp32 reference step" in out
    assert "speed-up" in out


@pytest.mark.parametrize(
    ("extra", "needle"),
    [
        (["--batch", "0"], "--batch"),
        (["--layer", "middle"], "--layer"),
        (["--device", "cuda:7"], "--device"),
        (["--device", "tpu"], "--device"),
    ],
)
def test_bench_train_bad_arguments_exit_2(
    extra: list[str], needle: str, capsys: pytest.CaptureFixture[str]
) -> None:
    code = main(["bench", "train", "--tasks", "4", "--batch", "2", *extra])
    err = capsys.readouterr().err
    assert code == 2, err
    assert needle in err
    assert "Traceback" not in err
