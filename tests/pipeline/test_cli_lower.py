"""``dldrl pretrain`` and ``dldrl solve --method am`` end to end on a tiny configuration.

The tiny run (OP8, a small model, 2 epochs of 128 instances, one thread) takes about
a second; one module-wide run is shared by the solve tests.
"""

from __future__ import annotations

import contextlib
import io
import json
import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path

import pytest
import torch

from models.lower.attention_model import AttentionModel, LowerModelConfig
from models.problem.checker import check_all
from models.problem.io import load_instances, load_solutions, save_instances
from pipeline.cli import main
from pipeline.config import PretrainConfig, load_config, to_dict
from storage.checkpoints import load_checkpoint, save_checkpoint

REPO = Path(__file__).resolve().parents[2]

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
METRICS = ("lower/loss", "lower/cost", "lower/grad_norm", "lower/val_greedy_objective")


def run_ok(argv: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    code = main(argv)
    out, err = capsys.readouterr()
    assert code == 0, err
    return out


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


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory) -> Trained:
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
        assert r["lower/cost"] == pytest.approx(r["lower/cost"])  # not NaN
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
    script = REPO / ".venv" / "bin" / "dldrl"
    if not script.exists():
        pytest.skip("the dldrl console script is not installed")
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
