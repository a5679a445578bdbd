"""A training run may not move ``@champion`` off a shipped model unless asked to."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from models.errors import InputError
from pipeline.cli.register import SHIPPED, register_one
from pipeline.run_its import main as run_its
from pipeline.tracking.mlflow_run import experiment_id
from pipeline.tracking.registry import register_model
from pipeline.tracking.shipped_guard import check_champion_is_not_shipped, shipped_champion

ROOT = Path(__file__).resolve().parents[3]


def _shipped_root(tmp_path: Path, name: str) -> Path:
    """A checkpoints folder with one shipped model ``name`` (a real DL-DRL file)."""
    root = tmp_path / "checkpoints"
    root.mkdir()
    shutil.copyfile(SHIPPED / "dldrl-u4-n80.pt", root / f"{name}.pt")
    meta = {"name": name, "checkpoint": f"{name}.pt", "n_uavs": 4, "n_tasks": 80}
    (root / f"{name}.json").write_text(json.dumps(meta), encoding="utf-8")
    return root


def test_the_guard_sees_the_shipped_file_only_while_champion_names_it(
    tracking_uri: str, tmp_path: Path
) -> None:
    name = "dldrl-guard-u4-n80"
    root = _shipped_root(tmp_path, name)
    # Nothing registered yet: no alias to protect.
    assert shipped_champion(tracking_uri, name, root) is None
    register_one(root / f"{name}.pt", name, "champion", tracking_uri, {})
    assert shipped_champion(tracking_uri, name, root) == root / f"{name}.pt"
    # A name that is not shipped is never guarded, whatever the registry holds.
    assert shipped_champion(tracking_uri, "dldrl-other-u4-n80", root) is None
    with pytest.raises(InputError) as err:
        check_champion_is_not_shipped(tracking_uri, name, replace=False, root=root)
    text = str(err.value)
    assert f"model_name {name!r}" in text
    assert f"models:/{name}@champion" in text
    assert "--replace-shipped-champion" in text
    check_champion_is_not_shipped(tracking_uri, name, replace=True, root=root)
    # Once a run's own version (another file) holds @champion, the shipped file no
    # longer does: resuming that run is the user's choice already made.
    from mlflow import MlflowClient

    # An experiment with its artifacts next to the database, not in ./mlruns.
    client = MlflowClient(tracking_uri=tracking_uri)
    run = client.create_run(experiment_id(client, "guard", tracking_uri)).info.run_id
    register_model(tracking_uri, run, str(SHIPPED / "dldrl-u6-n80.pt"), name)
    assert shipped_champion(tracking_uri, name, root) is None
    check_champion_is_not_shipped(tracking_uri, name, replace=False, root=root)


def test_run_its_refuses_a_shipped_model_name_before_any_actor_starts(
    tracking_uri: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    register_one(SHIPPED / "dldrl-u4-n80.pt", "dldrl-u4-n80", "champion", tracking_uri, {})
    text = (ROOT / "configs" / "its_u4_n20_tiny.toml").read_text(encoding="utf-8")
    assert "model_name" not in text  # the tiny config registers as dldrl-u4-n20
    config = tmp_path / "shipped_name.toml"
    config.write_text(text.replace("[pipeline]", '[pipeline]\nmodel_name = "dldrl-u4-n80"'))
    store = tmp_path / "store"
    argv = ["--config", str(config), "--store", str(store), "--tracking-uri", tracking_uri]
    assert run_its([*argv, "--run-id", "guarded"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("run_its.py: error: [pipeline] model_name 'dldrl-u4-n80'")
    assert "Traceback" not in err
    assert err.count("\n") == 1
    # Refused before the coordinator wrote anything: no run, nothing to resume.
    assert not (store / "runs" / "guarded").exists()
