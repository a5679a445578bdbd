"""``dldrl solve --method {ortools,pyvrp,kmeans-vnd,kmeans-am}`` end to end, checked by
``dldrl check``."""

from __future__ import annotations

from pathlib import Path

import pytest
from testkit import run_cli

from models.configs import to_dict
from models.lower.attention_model import AttentionModel, LowerModelConfig
from models.problem.checker import check_all
from models.problem.io import load_instances, load_solutions
from storage.checkpoints import save_checkpoint


@pytest.fixture(scope="module")
def workdir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("baselines-cli")
    argv = ["generate", "--tasks", "15", "--uavs", "2", "--count", "3", "--seed", "4"]
    code, _, err = run_cli([*argv, "--out", str(root / "inst.json")])
    assert code == 0, err
    cfg = LowerModelConfig(embed_dim=16, n_heads=2, n_layers=1, ff_hidden=32)
    save_checkpoint(
        root / "lower.pt",
        {"layer": "lower", "model_config": to_dict(cfg), "model": AttentionModel(cfg).state_dict()},
    )
    return root


#: Case -> the method's solve options ({model} is the tiny lower checkpoint).
CASES = {
    "ortools": "--method ortools",
    "ortools-gls": "--method ortools --ortools-gls --time-limit 0.1",
    "pyvrp": "--method pyvrp --time-limit 0.2 --seed 3",
    "kmeans-vnd": "--method kmeans-vnd --seed 1",
    "kmeans-am": "--method kmeans-am --model {model}",
    "kmeans-am-sampling": "--method kmeans-am --model {model} --decode sampling --samples 4",
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_solve_then_check(workdir, case):
    inst, out = workdir / "inst.json", workdir / f"{case}.json"
    extra = CASES[case].replace("{model}", str(workdir / "lower.pt")).split()
    code, stdout, err = run_cli(["solve", str(inst), *extra, "--out", str(out)])
    assert code == 0, err
    assert "solved 3 instances" in stdout
    sols = load_solutions(out)
    results = check_all(load_instances(inst), sols)
    assert all(r.feasible for r in results), [r.errors for r in results]
    assert all(len(s.routes) == 2 for s in sols)
    code, stdout, err = run_cli(["check", str(inst), str(out)])
    assert code == 0, err
    assert "(0 failed)" in stdout
    if not case.startswith("kmeans-am"):  # the untrained model may stay home
        assert all(s.objective > 0 for s in sols)


def test_kmeans_am_without_model_is_a_clean_error(workdir):
    inst = workdir / "inst.json"
    argv = ["solve", str(inst), "--method", "kmeans-am", "--out", str(workdir / "x.json")]
    code, _, err = run_cli(argv)
    assert code == 2
    assert "--model" in err


def test_bad_time_limit_is_a_usage_error(workdir):
    argv = ["solve", str(workdir / "inst.json"), "--method", "pyvrp", "--time-limit", "0"]
    code, _, err = run_cli([*argv, "--out", str(workdir / "y.json")])
    assert code == 2
    assert "--time-limit" in err
