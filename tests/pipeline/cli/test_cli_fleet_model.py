"""``dldrl solve`` with a V-agnostic DL-DRL checkpoint: one file, any fleet, missions."""

from __future__ import annotations

import contextlib
import io
from pathlib import Path

import pytest
import torch
from testkit import TINY_MODEL

from models.configs import from_dict, to_dict
from models.lower.attention_model import AttentionModel
from models.problem.checker import check_all
from models.problem.io import load_instances, load_solutions, save_instances
from models.problem.missions import MissionSpec, mission_instances
from models.upper.fleet_model import build_upper
from pipeline.cli.main import main
from pipeline.config import ITSRunConfig
from storage.checkpoints import save_checkpoint


def _checkpoint(path: Path, kind: str) -> Path:
    cfg = from_dict(
        ITSRunConfig,
        {
            "problem": {"n_tasks": 8, "n_uavs": 2},
            "upper_model": {"n_uavs": 2, **TINY_MODEL},
            "lower_model": TINY_MODEL,
        },
    )
    upper_cfg = {**to_dict(cfg.upper_model), "kind": kind}
    lower_cfg = {**to_dict(cfg.lower_model), "mission": kind == "fleet"}
    torch.manual_seed(0)
    upper = build_upper(from_dict(type(cfg.upper_model), upper_cfg))
    lower = AttentionModel(from_dict(type(cfg.lower_model), lower_cfg))
    payload = {
        "layer": "dldrl",
        "run_config": to_dict(cfg),
        "upper_config": upper_cfg,
        "lower_config": lower_cfg,
        "upper": upper.state_dict(),
        "lower": lower.state_dict(),
    }
    return save_checkpoint(path, payload)


def _run(argv: list[str]) -> tuple[int, str]:
    err = io.StringIO()
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(err):
        code = main(argv)
    return code, err.getvalue()


def test_one_fleet_checkpoint_solves_missions_of_every_fleet_size(tmp_path: Path) -> None:
    model = _checkpoint(tmp_path / "fleet.pt", "fleet")
    for v in (2, 3, 4, 6):
        insts = [
            i for i in mission_instances(10, 40, v, MissionSpec(fleet=(v, v))) if i.n_uavs == v
        ][:3]
        path = tmp_path / f"u{v}.json"
        save_instances(path, insts)
        for decode in ("greedy", "sampling"):
            out = tmp_path / f"u{v}-{decode}.json"
            code, err = _run(
                ["solve", str(path), "--method", "dl-drl", "--model", str(model),
                 "--decode", decode, "--samples", "4", "--out", str(out)]
            )  # fmt: skip
            assert code == 0, err
            sols = load_solutions(out)
            assert all(len(s.routes) == v for s in sols)
            assert all(r.feasible for r in check_all(load_instances(path), sols))


def test_a_paper_checkpoint_refuses_missions_by_name(tmp_path: Path) -> None:
    model = _checkpoint(tmp_path / "paper.pt", "paper")
    path = tmp_path / "m.json"
    save_instances(path, mission_instances(8, 2, 1, MissionSpec(fleet=(2, 2), end="random")))
    out = tmp_path / "s.json"
    code, err = _run(
        ["solve", str(path), "--method", "dl-drl", "--model", str(model), "--out", str(out)]
    )
    assert code == 2
    assert not out.exists()
    assert "uses end_depot" in err
    assert "which dl-drl does not handle" in err
    assert "Traceback" not in err


@pytest.mark.parametrize("chao", ["p4.2.a", "p4.4.k"])
def test_the_fleet_model_solves_chao_files(tmp_path: Path, chao: str) -> None:
    model = _checkpoint(tmp_path / "fleet.pt", "fleet")
    path = Path(__file__).resolve().parents[3] / "benchmarks" / "data" / "chao_set4" / f"{chao}.txt"
    out = tmp_path / "s.json"
    code, err = _run(
        ["solve", str(path), "--method", "dl-drl", "--model", str(model), "--out", str(out)]
    )
    assert code == 0, err
    assert check_all(load_instances(path), load_solutions(out))[0].feasible
