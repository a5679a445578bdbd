"""The whole ITS schedule end to end in one process."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from models.dldrl import random_allocation_solve, solve_dldrl
from models.problem.checker import check_all
from models.problem.generate import generate_instances
from pipeline.config import ITSRunConfig, from_dict, load_config
from pipeline.its_schedule import its_schedule
from pipeline.local_its import ITSRun, run_its_local
from storage.checkpoints import load_checkpoint

ROOT = __import__("pathlib").Path(__file__).resolve().parents[2]

MICRO = {
    "problem": {"n_tasks": 8, "n_uavs": 2},
    "upper_model": {"n_uavs": 2, "embed_dim": 16, "n_heads": 2, "n_layers": 1, "ff_hidden": 32},
    "lower_model": {"embed_dim": 16, "n_heads": 2, "n_layers": 1, "ff_hidden": 32},
    # lr 3e-3 makes the lower baseline get replaced at step 4 (L2.0), after which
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


# Cut points: inside the intensive phase after generating data (4), between its
# lower epochs (5), after the refresh (7), and inside the alternate phase (9), where
# the lower baseline's evaluation set comes from the upper policy's allocations.
@pytest.mark.parametrize("cut", [4, 5, 7, 9])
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
    assert full.history[4]["lower/baseline_updated"] == 1.0
    for metric in (
        "upper/cost",
        "lower/cost",
        "upper/val_greedy_objective",
        "lower/candidate_eval_cost",
        "lower/baseline_p_value",
        "upper/candidate_eval_cost",
        "upper/baseline_p_value",
    ):
        assert [h.get(metric) for h in full.history] == [h.get(metric) for h in resumed.history]


def test_refresh_step_gives_the_upper_baseline_the_new_lower_model(tmp_path):
    cfg = from_dict(ITSRunConfig, MICRO)
    run = run_its_local(cfg, tmp_path / "r.pt", max_steps=7, progress=False)
    steps = list(its_schedule(cfg.its))
    assert steps[6].kind == "refresh_baseline"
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
        run.run_step(step)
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


def test_tiny_config_is_what_the_docs_say():
    cfg = load_config(ROOT / "configs" / "its_u4_n20_tiny.toml", ITSRunConfig)
    assert (cfg.problem.n_tasks, cfg.problem.n_uavs) == (20, 4)
    assert dataclasses.asdict(cfg.its)["variant"] == "its"
