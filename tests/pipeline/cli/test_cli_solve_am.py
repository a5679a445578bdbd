"""``dldrl solve --method am`` end to end with a tiny pretrained lower model
(one module-wide ``trained`` run), and its bad input."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
import torch
from lower_cli import Trained, assert_input_error, run_ok

from models.configs import to_dict
from models.lower.attention_model import AttentionModel, LowerModelConfig
from models.problem.checker import check_all
from models.problem.io import load_instances, load_solutions
from storage.checkpoints import load_checkpoint, save_checkpoint


def solve(trained: Trained, out: Path, capsys: pytest.CaptureFixture[str], *extra: str) -> str:
    return run_ok(
        ["solve", str(trained.instances), "--method", "am", "--model", str(trained.ckpt),
         "--out", str(out), *extra],
        capsys,
    )  # fmt: skip


@pytest.mark.parametrize(
    ("extra", "method"),
    [
        (["--decode", "greedy"], "am"),
        (["--decode", "sampling", "--samples", "8", "--batch-size", "16"], "am-sampling8"),
    ],
)
def test_solve_am_then_check(
    trained: Trained,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    extra: list[str],
    method: str,
) -> None:
    out = tmp_path / "sol.json"
    printed = solve(trained, out, capsys, *extra)
    assert "solved 8 instances with am: mean objective" in printed
    instances = load_instances(trained.instances)
    solutions = load_solutions(out)
    assert [s.name for s in solutions] == [i.name for i in instances]
    assert {s.method for s in solutions} == {method}
    assert all(len(s.routes) == 1 for s in solutions)
    results = check_all(instances, solutions)
    assert all(r.feasible for r in results), [r.errors for r in results if r.errors]
    assert [s.objective for s in solutions] == [r.objective for r in results]
    by_size = {i.n_tasks: s for i, s in zip(instances, solutions, strict=True)}
    assert by_size[0].routes == ((),)
    assert by_size[0].objective == 0
    assert sum(s.objective for s in solutions) > 0  # the model does route tasks
    checked = run_ok(["check", str(trained.instances), str(out)], capsys)
    assert checked.count("\tok") == 8
    assert "(0 failed)" in checked


def test_sampling_is_reproducible_for_a_seed(
    trained: Trained, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    args = ["--decode", "sampling", "--samples", "8", "--seed", "11"]
    solve(trained, tmp_path / "a.json", capsys, *args)
    solve(trained, tmp_path / "b.json", capsys, *args)
    a = [s.routes for s in load_solutions(tmp_path / "a.json")]
    b = [s.routes for s in load_solutions(tmp_path / "b.json")]
    assert a == b


def test_console_script_solves(trained: Trained, tmp_path: Path) -> None:
    # The running interpreter's scripts folder, wherever its environment lives: the
    # project installs `dldrl` there (pyproject's [project.scripts]), so it must exist.
    script = Path(sys.executable).parent / "dldrl"
    assert script.is_file(), f"{script}: the dldrl console script is not installed"
    out = tmp_path / "sol.jsonl"
    proc = subprocess.run(
        [str(script), "solve", str(trained.instances), "--method", "am", "--model",
         str(trained.ckpt), "--out", str(out)],
        capture_output=True, text=True, timeout=120, check=False,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert "solved 8 instances with am" in proc.stdout
    results = check_all(load_instances(trained.instances), load_solutions(out))
    assert len(results) == 8
    assert all(r.feasible for r in results)


# ---------------------------------------------------------------- bad input


def test_solve_with_a_missing_model(
    trained: Trained, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    missing = tmp_path / "absent.pt"
    assert_input_error(
        ["solve", str(trained.instances), "--method", "am", "--model", str(missing),
         "--out", str(tmp_path / "s.json")],
        capsys, str(missing), "does not exist",
    )  # fmt: skip
    assert not (tmp_path / "s.json").exists()


@pytest.mark.parametrize("damage", ["flip", "truncate"])
def test_solve_with_a_corrupt_model(
    trained: Trained, tmp_path: Path, capsys: pytest.CaptureFixture[str], damage: str
) -> None:
    bad = tmp_path / "bad.pt"
    raw = bytearray(trained.ckpt.read_bytes())
    if damage == "flip":
        weight = load_checkpoint(trained.ckpt)["model"]["embed_task.weight"]
        at = raw.find(weight.numpy().tobytes())
        assert at > 0
        raw[at + 5] ^= 0xFF  # one weight of the model; torch.load alone would not notice
        needle = "corrupt"
    else:
        raw = raw[: len(raw) // 3]
        needle = "cannot be read"
    bad.write_bytes(bytes(raw))
    assert_input_error(
        ["solve", str(trained.instances), "--method", "am", "--model", str(bad),
         "--out", str(tmp_path / "s.json")],
        capsys, str(bad), needle,
    )  # fmt: skip


def test_solve_with_a_checkpoint_of_another_layer(
    trained: Trained, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    other = save_checkpoint(tmp_path / "upper.pt", {"layer": "upper", "model": {}})
    assert_input_error(
        ["solve", str(trained.instances), "--method", "am", "--model", str(other),
         "--out", str(tmp_path / "s.json")],
        capsys, "not a lower-layer or DL-DRL checkpoint", "'upper'",
    )  # fmt: skip


def test_solve_with_weights_that_do_not_fit_the_config(
    trained: Trained, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    small = LowerModelConfig(embed_dim=32, n_heads=4, n_layers=2, ff_hidden=64)
    wrong = save_checkpoint(
        tmp_path / "wrong.pt",
        {"layer": "lower", "model_config": to_dict(small), "model": AttentionModel().state_dict()},
    )
    assert_input_error(
        ["solve", str(trained.instances), "--method", "am", "--model", str(wrong),
         "--out", str(tmp_path / "s.json")],
        capsys, str(wrong), "do not fit",
    )  # fmt: skip


def test_solve_am_rejects_several_uavs(
    trained: Trained, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    four = tmp_path / "u4.json"
    run_ok(
        ["generate", "--tasks", "8", "--uavs", "4", "--count", "2", "--seed", "0",
         "--out", str(four)],
        capsys,
    )  # fmt: skip
    assert_input_error(
        ["solve", str(four), "--method", "am", "--model", str(trained.ckpt),
         "--out", str(tmp_path / "s.json")],
        capsys, "u4-n8-s0-0", "n_uavs", "4",
    )  # fmt: skip
    assert not (tmp_path / "s.json").exists()


def test_solve_am_needs_a_model(
    trained: Trained, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert_input_error(
        ["solve", str(trained.instances), "--method", "am", "--out", str(tmp_path / "s.json")],
        capsys,
        "--model",
    )


@pytest.mark.skipif(torch.cuda.is_available(), reason="CUDA is present")
def test_solve_on_cuda_without_cuda(
    trained: Trained, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert_input_error(
        ["solve", str(trained.instances), "--method", "am", "--model", str(trained.ckpt),
         "--device", "cuda", "--out", str(tmp_path / "s.json")],
        capsys, "--device cuda", "CUDA is not available",
    )  # fmt: skip


def test_solve_on_an_unknown_device(
    trained: Trained, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert_input_error(
        ["solve", str(trained.instances), "--method", "am", "--model", str(trained.ckpt),
         "--device", "tpu", "--out", str(tmp_path / "s.json")],
        capsys, "--device", "'tpu'",
    )  # fmt: skip


def test_solve_with_out_under_a_regular_file(
    trained: Trained, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    assert_input_error(
        ["solve", str(trained.instances), "--method", "am", "--model", str(trained.ckpt),
         "--out", str(blocker / "s.json")],
        capsys, str(blocker),
    )  # fmt: skip
