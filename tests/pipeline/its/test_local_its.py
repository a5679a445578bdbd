"""The whole ITS schedule end to end in one process."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import torch
from testkit import TINY_MODEL

from models.configs import ConfigError, from_dict, load_config
from models.dldrl import solve_dldrl
from models.problem.checker import check_all
from models.problem.generate import generate_instances
from models.random_allocation import random_allocation_solve
from models.training.its_schedule import its_schedule
from models.training.layers import build_models
from pipeline.config import ITSRunConfig
from pipeline.its.local import ITSRun, run_its_local
from pipeline.its.runner import run_step
from pipeline.tracking.run_tracker import model_name
from storage.checkpoints import CheckpointError, load_checkpoint, save_checkpoint
from storage.model_files import init_weights

ROOT = Path(__file__).resolve().parents[3]

MICRO = {
    "problem": {"n_tasks": 8, "n_uavs": 2},
    "upper_model": {"n_uavs": 2, **TINY_MODEL},
    "lower_model": {**TINY_MODEL},
    # lr 3e-3 makes the lower baseline get replaced at step 5 (L2.0), after which
    # its evaluation set is built from the upper policy's allocations.
    "upper": {
        "epoch_size": 64,
        "batch_size": 32,
        "val_size": 32,
        "optim": {"lr": 3e-3},
        "baseline": {"eval_size": 32},
    },
    "lower": {
        "epoch_size": 64,
        "batch_size": 32,
        "val_size": 32,
        "optim": {"lr": 3e-3},
        "baseline": {"eval_size": 32},
    },
    "its": {"pretrain_epochs": 1, "epochs": 3, "intensive_epochs": 2, "continuous_epochs": 2},
}


@pytest.fixture(scope="module")
def full_micro_run(tmp_path_factory):
    path = tmp_path_factory.mktemp("full") / "full.pt"
    return run_its_local(from_dict(ITSRunConfig, MICRO), path, progress=False), path


# Steps: P R0 U1 U2 G2 L2.0 L2.1 R2 U3 G3 L3.0 R3. Cut points: after generating
# data (5), between the intensive lower epochs (6), after the refresh (8), and
# inside the alternate phase (10), where the lower baseline's evaluation set comes
# from the upper policy's allocations.
@pytest.mark.parametrize("cut", [5, 6, 8, 10])
def test_stopped_and_resumed_its_run_equals_uninterrupted(tmp_path, full_micro_run, cut):
    cfg = from_dict(ITSRunConfig, MICRO)
    full, full_path = full_micro_run
    n_steps = len(list(its_schedule(cfg.its)))
    assert full.cursor == n_steps
    part = tmp_path / "part.pt"
    first = run_its_local(cfg, part, max_steps=cut, progress=False)
    assert first.cursor == cut
    resumed = run_its_local(None, part, resume=True, progress=False)
    assert resumed.cursor == n_steps
    assert [h["step"] for h in resumed.history] == list(range(n_steps))
    for key in ("upper", "lower"):
        a, b = load_checkpoint(full_path)[key], load_checkpoint(part)[key]
        for name in a:
            torch.testing.assert_close(a[name], b[name], rtol=0, atol=0, msg=f"{key}.{name}")
    assert full.history[5]["kind"] == "train_lower"
    assert full.history[5]["lower/baseline_updated"] == 1.0
    for metric in (
        "upper/objective",
        "lower/objective",
        "upper/val_greedy_objective",
        "lower/candidate_eval_objective",
        "lower/baseline_p_value",
        "upper/candidate_eval_objective",
        "upper/baseline_p_value",
    ):
        assert [h.get(metric) for h in full.history] == [h.get(metric) for h in resumed.history]


def test_refresh_step_gives_the_upper_baseline_the_new_lower_model(tmp_path):
    cfg = from_dict(ITSRunConfig, MICRO)
    run = run_its_local(cfg, tmp_path / "r.pt", max_steps=8, progress=False)
    steps = list(its_schedule(cfg.its))
    assert steps[7].kind == "refresh_baseline"
    rollout = run.upper_trainer.baseline.rollout  # type: ignore[attr-defined]
    for name, value in run.lower.state_dict().items():
        torch.testing.assert_close(rollout.policy.lower.state_dict()[name], value, rtol=0, atol=0)


@pytest.mark.slow
def test_tiny_u4_run_beats_random_allocation():
    """The shipped tiny config (U4, N=20): the trained upper policy, greedy, beats a
    uniformly random allocation routed by the same lower model."""
    torch.set_num_threads(2)
    cfg = load_config(ROOT / "configs" / "its_u4_n20_tiny.toml", ITSRunConfig)
    run = ITSRun.create(cfg)
    for step in its_schedule(cfg.its):
        run_step(run, step)
    test = generate_instances(20, 4, 100, seed=1234)
    trained = solve_dldrl(run.upper, run.lower, test, "greedy")
    rand = random_allocation_solve(run.lower, test, seed=0)
    for sols in (trained, rand):
        assert all(r.feasible for r in check_all(test, sols))
    t = np.mean([s.objective for s in trained])
    r = np.mean([s.objective for s in rand])
    print(f"tiny U4-N20 ITS: trained greedy {t:.2f}, random allocation {r:.2f}")
    # Measured figures are in docs/BENCHMARKS.md; the margin asserted is 1.5 tasks.
    assert t >= r + 1.5, (t, r)


def test_pretraining_is_followed_by_a_baseline_refresh(tmp_path):
    """Without it the first upper t-test compares against the untrained lower model."""
    cfg = from_dict(ITSRunConfig, MICRO)
    run = run_its_local(cfg, tmp_path / "p.pt", max_steps=2, progress=False)
    assert [h["kind"] for h in run.history] == ["pretrain_lower", "refresh_baseline"]
    rollout = run.upper_trainer.baseline.rollout  # type: ignore[attr-defined]
    for name, value in run.lower.state_dict().items():
        torch.testing.assert_close(rollout.policy.lower.state_dict()[name], value, rtol=0, atol=0)


def test_resume_accepts_more_epochs_and_refuses_other_changes(tmp_path):
    cfg = from_dict(ITSRunConfig, MICRO)
    out = tmp_path / "g.pt"
    run_its_local(cfg, out, progress=False)
    more = dataclasses.replace(cfg, its=dataclasses.replace(cfg.its, epochs=4))
    grown = run_its_local(more, out, resume=True, progress=False)
    assert grown.cursor == len(list(its_schedule(more.its)))
    curve = out.with_suffix(".curve.jsonl").read_text().splitlines()
    assert len(curve) == grown.cursor  # rewritten from history, then appended
    other = dataclasses.replace(cfg, seed=99, its=more.its)
    with pytest.raises(ConfigError, match="seed"):
        run_its_local(other, out, resume=True, progress=False)


def test_tiny_config_is_what_the_docs_say():
    cfg = load_config(ROOT / "configs" / "its_u4_n20_tiny.toml", ITSRunConfig)
    assert (cfg.problem.n_tasks, cfg.problem.n_uavs) == (20, 4)
    assert dataclasses.asdict(cfg.its)["variant"] == "its"


def test_a_lower_only_continuation_trains_the_lower_layer_under_a_frozen_upper_policy(
    full_micro_run, tmp_path
):
    start, start_path = full_micro_run
    its = {"pretrain_epochs": 0, "epochs": 2, "variant": "lower-only"}
    cfg = dataclasses.replace(
        from_dict(ITSRunConfig, {**MICRO, "its": its}),
        lower_init=str(start_path),
        upper_init=str(start_path),
    )
    run = run_its_local(cfg, tmp_path / "lower-only.pt", progress=False)
    assert [h["kind"] for h in run.history] == [
        "generate_lower_data",
        "train_lower",
        "refresh_baseline",
    ] * 2
    # The refresh revalues the frozen policy with each new lower model.
    assert all("baseline/upper_eval_objective" in h for h in run.history[2::3])
    for name, value in start.upper.state_dict().items():
        torch.testing.assert_close(run.upper.state_dict()[name], value, rtol=0, atol=0)
    lower = start.lower.state_dict()
    assert not all(torch.equal(run.lower.state_dict()[k], v) for k, v in lower.items())


def test_a_dldrl_checkpoint_can_seed_another_runs_lower_layer(full_micro_run, tmp_path):
    # U6 training starts its lower layer from the U4 model's (configs/its_u6_n80_cpu.toml).
    from storage.model_files import load_lower_model

    run, path = full_micro_run
    assert load_checkpoint(path)["layer"] == "dldrl"
    lower = load_lower_model(path)
    for name, value in run.lower.state_dict().items():
        torch.testing.assert_close(lower.state_dict()[name], value, rtol=0, atol=0)
    micro_v3 = {**MICRO, "problem": {"n_tasks": 8, "n_uavs": 3}}
    micro_v3["upper_model"] = {**MICRO["upper_model"], "n_uavs": 3}
    cfg = dataclasses.replace(from_dict(ITSRunConfig, micro_v3), lower_init=str(path))
    _, seeded = build_models(cfg.training, *init_weights(cfg.training))
    for name, value in run.lower.state_dict().items():
        torch.testing.assert_close(seeded.state_dict()[name], value, rtol=0, atol=0)


def test_a_dldrl_checkpoint_can_seed_another_runs_upper_layer(full_micro_run, tmp_path):
    # U4-N200 fine-tunes from the U4-N80 model (configs/its_u4_n200_cpu.toml).
    run, path = full_micro_run
    bigger = {**MICRO, "problem": {"n_tasks": 12, "n_uavs": 2}}
    cfg = dataclasses.replace(from_dict(ITSRunConfig, bigger), upper_init=str(path))
    upper, _ = build_models(cfg.training, *init_weights(cfg.training))
    for name, value in run.upper.state_dict().items():
        torch.testing.assert_close(upper.state_dict()[name], value, rtol=0, atol=0)
    fresh, _ = build_models(cfg.training)
    assert not all(torch.equal(fresh.state_dict()[k], v) for k, v in run.upper.state_dict().items())


def test_upper_init_must_fit_the_upper_model(full_micro_run):
    _, path = full_micro_run
    other = {**MICRO, "problem": {"n_tasks": 8, "n_uavs": 3}}
    other["upper_model"] = {**MICRO["upper_model"], "n_uavs": 3}
    cfg = dataclasses.replace(from_dict(ITSRunConfig, other), upper_init=str(path))
    with pytest.raises(CheckpointError, match=r"upper_init .* differs"):
        build_models(cfg.training, *init_weights(cfg.training))


def test_upper_init_must_be_a_dldrl_checkpoint(tmp_path):
    lower_only = tmp_path / "lower.pt"
    save_checkpoint(lower_only, {"layer": "lower"})
    cfg = dataclasses.replace(from_dict(ITSRunConfig, MICRO), upper_init=str(lower_only))
    with pytest.raises(CheckpointError, match="not a DL-DRL checkpoint"):
        build_models(cfg.training, *init_weights(cfg.training))


@pytest.mark.parametrize("path", sorted((ROOT / "configs").glob("its_*.toml")), ids=str)
def test_every_shipped_its_config_loads(path):
    cfg = load_config(path, ITSRunConfig)
    assert cfg.precision == "auto"


@pytest.mark.parametrize("path", sorted((ROOT / "configs").glob("its_*.toml")), ids=str)
def test_a_shipped_config_never_registers_over_the_model_it_starts_from(path):
    # A run takes @champion of the name it registers under; one started from a
    # shipped model under that model's own name would move the champion every
    # user pulls to the run's versions.
    cfg = load_config(path, ITSRunConfig)
    starts = {Path(p).stem for p in (cfg.training.upper_init, cfg.training.lower_init) if p}
    assert model_name(cfg) not in starts


def test_precision_is_validated():
    with pytest.raises(ValueError, match="precision must be one of"):
        from_dict(ITSRunConfig, {**MICRO, "precision": "fp16"})
