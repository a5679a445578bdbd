"""``dldrl register --shipped`` and solving with the shipped model by its registry URI."""

from __future__ import annotations

import hashlib
import shutil
from pathlib import Path

import pytest

from models.problem.checker import check_all
from models.problem.io import load_instances, load_solutions
from pipeline.cli.main import main as dldrl
from pipeline.cli.register import SHIPPED, shipped_models
from pipeline.tracking.registry import describe_models, list_models
from storage.checkpoints import load_checkpoint, save_checkpoint


def test_every_shipped_model_has_metadata_and_a_checkpoint() -> None:
    models = shipped_models()
    assert {m["name"] for m in models} >= {
        "dldrl-u4-n80",
        "dldrl-i-u4-n80",
        "dldrl-u6-n80",
        "dldrl-i-u6-n80",
        "dldrl-top-n100",
    }
    for m in models:
        assert Path(m["path"]).is_file()
        # A V-agnostic model (n_uavs "any") is named for its missions, not a V.
        fleet = "top" if m["n_uavs"] == "any" else f"u{m['n_uavs']}"
        assert m["name"].endswith(f"{fleet}-n{m['n_tasks']}")
        assert m["upper_instances_seen"] > 0
        assert m["wall_s"] > 0
        assert (SHIPPED / f"{m['name']}.curve.jsonl").is_file()


def _generate(out: Path, uavs: int, count: int, seed: int) -> int:
    argv = ["generate", "--tasks", "80", "--uavs", str(uavs), "--count", str(count),
            "--seed", str(seed), "--out", str(out)]  # fmt: skip
    return dldrl(argv)


def _solve(instances: Path, model: str, out: Path) -> int:
    return dldrl(["solve", str(instances), "--method", "dl-drl", "--model", model,
                  "--out", str(out)])  # fmt: skip


def test_shipped_models_register_once_and_solve_by_alias(
    tracking_uri: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys
) -> None:
    monkeypatch.setenv("DLDRL_HOME", str(tmp_path / "home"))
    monkeypatch.setenv("MLFLOW_TRACKING_URI", tracking_uri)  # the "default" store here
    assert dldrl(["register", "--shipped"]) == 0
    printed = capsys.readouterr()
    assert "registered: models:/dldrl-u4-n80@champion -> version 1" in printed.out
    # The user sees the project's lines, not MLflow's known-harmless chatter.
    for chatter in ("CloudPickle", "Add type hints", "Downloading artifacts", "Created version"):
        assert chatter not in printed.out + printed.err
    assert dldrl(["register", "--shipped"]) == 0  # idempotent
    assert "already registered" in capsys.readouterr().out

    inst, sol = tmp_path / "u4.json", tmp_path / "sol.json"
    assert _generate(inst, uavs=4, count=3, seed=9) == 0
    assert _solve(inst, "models:/dldrl-u4-n80@champion", sol) == 0
    checked = check_all(load_instances(inst), load_solutions(sol))
    assert all(c.feasible for c in checked)
    assert sum(c.objective for c in checked) / 3 > 40  # a trained model: most of 80 tasks

    u6 = tmp_path / "u6.json"
    assert _generate(u6, uavs=6, count=1, seed=1) == 0
    capsys.readouterr()
    assert _solve(u6, "models:/dldrl-u4-n80@champion", sol) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1
    assert "n_uavs is 6" in err[0]
    assert "models:/dldrl-u4-n80/1 (@champion) V=4" in err[0]
    assert "models:/dldrl-u6-n80/1 (@champion) V=6" in err[0]  # the one to use instead

    # ... and the U6 model solves it.
    assert _solve(u6, "models:/dldrl-u6-n80@champion", sol) == 0
    (checked6,) = check_all(load_instances(u6), load_solutions(sol))
    assert checked6.feasible
    assert len(load_solutions(sol)[0].routes) == 6

    assert _solve(inst, "models:/dldrl-u9-n80@champion", sol) == 2
    assert "not in the registry" in capsys.readouterr().err


def test_the_model_list_shows_the_version_to_use_not_every_version(
    tracking_uri: str, tmp_path: Path
) -> None:
    shipped = load_checkpoint(SHIPPED / "dldrl-u4-n80.pt")
    shipped.pop("format")
    for k in range(3):  # three different files: three versions of one model
        path = save_checkpoint(tmp_path / f"v{k}.pt", {**shipped, "note": k})
        argv = ["register", str(path), "--name", "dldrl-many", "--tracking-uri", tracking_uri]
        assert dldrl(argv) == 0
    assert len([r for r in list_models(tracking_uri) if r["name"] == "dldrl-many"]) == 3
    text = describe_models(tracking_uri)
    assert text.count("dldrl-many") == 1
    assert "models:/dldrl-many/3 (@champion)" in text


def test_models_and_runs_keep_their_artifacts_next_to_the_database(
    tracking_uri: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # MLflow's default would be ./mlruns under whatever directory the command ran in.
    from mlflow import MlflowClient

    from pipeline.cli.register import register_one
    from pipeline.tracking.mlflow_run import MLflowCallbacks

    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    checkpoint = SHIPPED / "dldrl-u4-n80.pt"
    version, registered = register_one(checkpoint, "u4", "champion", tracking_uri, {})
    assert (version, registered) == ("1", True)
    run = MLflowCallbacks(tracking_uri, "its-test", "where")
    run.finish()
    assert list(elsewhere.iterdir()) == []
    root = (tmp_path / "mlartifacts").as_uri()
    client = MlflowClient(tracking_uri=tracking_uri)
    for name in ("dldrl-shipped", "its-test"):
        experiment = client.get_experiment_by_name(name)
        assert experiment is not None
        assert experiment.artifact_location == root
    assert any(p.is_file() for p in (tmp_path / "mlartifacts").rglob("*"))


def test_a_shipped_copy_of_a_run_version_is_not_registered_a_second_time(
    tracking_uri: str, tmp_path: Path
) -> None:
    # An ITS run registers its export; `dldrl ship` copies that file into
    # checkpoints/; `dldrl register --shipped` must then find it already registered.
    from mlflow import MlflowClient

    from pipeline.cli.register import register_one
    from pipeline.tracking.mlflow_run import experiment_id
    from pipeline.tracking.registry import register_model

    client = MlflowClient(tracking_uri=tracking_uri)
    run = client.create_run(experiment_id(client, "its-run", tracking_uri))
    export = tmp_path / "model.pt"
    shutil.copyfile(SHIPPED / "dldrl-u4-n80.pt", export)
    assert register_model(tracking_uri, run.info.run_id, str(export), "dldrl-x-u4-n80") == "1"
    shipped = tmp_path / "dldrl-x-u4-n80.pt"
    shutil.copyfile(export, shipped)
    assert register_one(shipped, "dldrl-x-u4-n80", "champion", tracking_uri, {}) == ("1", False)
    # Another file under the same name is a new version, and takes the alias.
    other = SHIPPED / "dldrl-i-u4-n80.pt"
    assert register_one(other, "dldrl-x-u4-n80", "champion", tracking_uri, {}) == ("2", True)
    digest = hashlib.sha256(other.read_bytes()).hexdigest()
    assert client.get_model_version("dldrl-x-u4-n80", "2").tags["sha256"] == digest
