"""The imitation phase of ITS (its.imitate_*_epochs, [imitate]) on both executors.

tests/data/its_imitate_micro.toml: PyVRP labels by iteration count (the same on
every machine), 2 epochs per layer in place of the pre-training, then 1 RL epoch.
"""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from models.configs import ConfigError, from_dict, load_config
from models.errors import InputError
from models.training.its_schedule import its_schedule
from pipeline.cli.main import main
from pipeline.config import ITSRunConfig
from pipeline.its.coordinator import ITSController
from pipeline.its.imitation_plan import check_imitation
from pipeline.its.local import run_its_local
from storage.checkpoints import load_checkpoint

CONFIG = Path(__file__).parents[2] / "data" / "its_imitate_micro.toml"

COMPARED = (
    "upper/imitation_loss",
    "upper/imitation_accuracy",
    "upper/val_greedy_objective",
    "lower/imitation_loss",
    "lower/val_greedy_objective",
    "labels/rows",
    "lower_labels/rows",
    "upper/objective",
    "lower/objective",
    "baseline/upper_eval_objective",
)


def _weights(path: Path) -> dict[str, torch.Tensor]:
    ckpt = load_checkpoint(path)
    return {f"u.{k}": v for k, v in ckpt["upper"].items()} | {
        f"l.{k}": v for k, v in ckpt["lower"].items()
    }


@pytest.fixture(scope="module")
def config() -> ITSRunConfig:
    return load_config(CONFIG, ITSRunConfig)


@pytest.fixture(scope="module")
def local(config, tmp_path_factory):
    out = tmp_path_factory.mktemp("imitate") / "local.pt"
    return run_its_local(config, out, progress=False), out


def test_the_schedule_imitates_in_place_of_the_pretraining(config):
    kinds = [s.kind for s in its_schedule(config.its)]
    assert kinds[:7] == [
        "generate_labels",
        "imitate_upper",
        "imitate_upper",
        "generate_lower_labels",
        "imitate_lower",
        "imitate_lower",
        "refresh_baseline",
    ]
    assert "pretrain_lower" not in kinds


def test_imitation_lowers_each_layers_supervised_loss(local):
    run, _ = local
    rows = {
        k: [r for r in run.history if r["kind"] == k] for k in ("imitate_upper", "imitate_lower")
    }
    for kind, layer in (("imitate_upper", "upper"), ("imitate_lower", "lower")):
        losses = [r[f"{layer}/imitation_loss"] for r in rows[kind]]
        assert len(losses) == 2
        assert losses[1] < losses[0], (kind, losses)
    assert rows["imitate_upper"][0]["upper/imitation_labelled"] > 0


def test_a_run_stopped_mid_phase_resumes_to_the_same_weights(config, local, tmp_path):
    _, full = local
    out = tmp_path / "stopped.pt"
    run_its_local(config, out, progress=False, max_steps=5)  # after the first lower epoch
    resumed = run_its_local(config, out, resume=True, progress=False)
    assert resumed.cursor == len(list(its_schedule(config.its)))
    a, b = _weights(full), _weights(out)
    assert [k for k in a if not torch.equal(a[k], b[k])] == []


@pytest.mark.distributed
def test_the_ray_coordinator_runs_the_same_phase(config, local, tmp_path, local_ray):
    run, full = local
    ctl = ITSController(config, str(tmp_path / "store"), "ray")
    try:
        ctl.run()
        ctl.export_model(str(tmp_path / "ray.pt"))
    finally:
        ctl.shutdown()
    assert [r["kind"] for r in ctl.progress.history] == [r["kind"] for r in run.history]
    for a, b in zip(run.history, ctl.progress.history, strict=True):
        assert {k: a.get(k) for k in COMPARED} == {k: b.get(k) for k in COMPARED}, a["step"]
    a, b = _weights(full), _weights(tmp_path / "ray.pt")
    assert [k for k in a if not torch.equal(a[k], b[k])] == []


def test_dldrl_its_runs_the_config(tmp_path, capsys):
    assert main(["its", "--config", str(CONFIG), "--out", str(tmp_path / "run.pt")]) == 0
    out = capsys.readouterr().out
    assert "imitate imitate_lower" in out
    assert "step 11/11" in out


def test_what_the_phase_cannot_do_is_refused_up_front(config):
    stored = from_dict(ITSRunConfig, {"problem": {"instances": "file:///x.zarr"}}, "c", base=config)
    with pytest.raises(InputError, match=r"problem\.instances"):
        check_imitation(stored)
    with pytest.raises(ConfigError, match="imitate_placement"):
        from_dict(ITSRunConfig, {"its": {"imitate_placement": "last"}}, "c")
    with pytest.raises(ConfigError, match="unknown method"):
        from_dict(ITSRunConfig, {"imitate": {"teacher": {"method": "nope"}}}, "c")


def test_the_teachers_own_subsets_join_the_lower_labels(config, tmp_path):
    im = {"lower_teacher_subsets": True}
    its = {"imitate_upper_epochs": 1, "imitate_lower_epochs": 1, "epochs": 0}
    both = from_dict(ITSRunConfig, {"imitate": im, "its": its}, "c", base=config)
    plain = from_dict(ITSRunConfig, {"its": its}, "c", base=config)
    rows = {}
    for name, cfg in (("both", both), ("plain", plain)):
        run = run_its_local(cfg, tmp_path / f"{name}.pt", progress=False)
        (lower,) = [r for r in run.history if r["kind"] == "imitate_lower"]
        rows[name] = lower
    # 24 instances x 2 UAVs of the policy's subsets, plus 48 x 2 of the teacher's.
    assert rows["plain"]["lower/imitation_examples"] == 48
    assert rows["both"]["lower/imitation_examples"] == 48 + 96
