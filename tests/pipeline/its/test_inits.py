"""An ITS run's ``lower_init``/``upper_init``: a path made absolute, or a ``models:/``
URI resolved in a real MLflow registry before any actor starts."""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest
import torch

from models.configs import from_dict, to_dict
from models.errors import InputError
from pipeline.cli.main import main as dldrl
from pipeline.cli.register import SHIPPED, register_one
from pipeline.cli.ship import metadata
from pipeline.config import ITSRunConfig
from pipeline.its.inits import located_inits
from pipeline.run_its import main as run_its
from pipeline.tracking.registry import cached_model_uri, file_sha256
from storage.checkpoints import load_checkpoint
from storage.model_files import init_weights

ROOT = Path(__file__).resolve().parents[3]
U4 = SHIPPED / "dldrl-u4-n80.pt"


def _u4_n80_config(**changes: str) -> ITSRunConfig:
    """The U4-N80 shared-baseline continuation's config (the shipped model's
    architecture), shrunk to seconds of work."""
    raw = tomllib.loads((ROOT / "configs" / "its_u4_n80_shared25_cpu.toml").read_text())
    raw.update(changes)
    raw["upper"].update(epoch_size=8, batch_size=4, val_size=8)
    raw["lower"].update(epoch_size=16, batch_size=8, val_size=8)
    raw["its"]["epochs"] = 1
    raw["pipeline"]["register"] = False
    return from_dict(ITSRunConfig, raw, "config")


def test_a_relative_path_becomes_absolute_and_a_missing_one_is_named(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    monkeypatch.chdir(ROOT)
    config = _u4_n80_config(lower_init="", upper_init="checkpoints/dldrl-u4-n80.pt")
    found = located_inits(config, None)
    assert found.upper_init == str(U4)
    assert found.lower_init == ""  # no init: the layer starts from its seed
    assert dataclasses.replace(found, upper_init=config.upper_init) == config  # nothing else
    missing = dataclasses.replace(config, lower_init="checkpoints/nope.pt")
    with pytest.raises(InputError, match=r"^lower_init 'checkpoints/nope.pt': no such file"):
        located_inits(missing, None)


def test_a_models_uri_resolves_to_the_registered_file(
    tracking_uri: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("DLDRL_HOME", str(tmp_path / "home"))  # the download cache
    register_one(U4, "dldrl-u4-n80", "champion", tracking_uri, {})
    config = _u4_n80_config(
        lower_init="models:/dldrl-u4-n80/1", upper_init="models:/dldrl-u4-n80@champion"
    )
    found = located_inits(config, tracking_uri)
    for path in (found.lower_init, found.upper_init):
        assert Path(path).is_absolute()
        assert Path(path).is_relative_to(tmp_path / "home")
        assert file_sha256(path) == file_sha256(U4)  # the very file that was registered
    lower, upper = init_weights(found)
    shipped = load_checkpoint(U4)
    assert lower is not None
    assert upper is not None
    assert all(torch.equal(upper[k], shipped["upper"][k]) for k in shipped["upper"])
    assert all(torch.equal(lower[k], shipped["lower"][k]) for k in shipped["lower"])

    # The version, not the alias (which moves), names where the run started.
    assert cached_model_uri(found.upper_init) == "models:/dldrl-u4-n80/1"
    assert cached_model_uri(U4) is None
    progress = {"config": to_dict(found), "history": [], "wall_s": 0.0, "run_id": "r"}
    shipped_meta = metadata(progress, "m", "c.toml", "cpu", "test")
    assert shipped_meta["upper_start"] == shipped_meta["lower_start"] == "models:/dldrl-u4-n80/1"
    assert shipped_meta["config"]["upper_init"] == "models:/dldrl-u4-n80/1"

    unknown = dataclasses.replace(config, upper_init="models:/dldrl-u4-n81@champion")
    with pytest.raises(InputError, match=r"^upper_init 'models:/dldrl-u4-n81@champion': "):
        located_inits(unknown, tracking_uri)


#: The continuation config's epochs, shrunk to seconds of work.
SHRINK = (
    (
        "epoch_size = 512\nbatch_size = 32\nval_size = 500",
        "epoch_size = 8\nbatch_size = 4\nval_size = 8",
    ),
    (
        "epoch_size = 5120\nbatch_size = 512\nval_size = 500",
        "epoch_size = 16\nbatch_size = 8\nval_size = 8",
    ),
)


def _small_config_text() -> str:
    text = (ROOT / "configs" / "its_u4_n80_shared25_cpu.toml").read_text()
    for big, small in SHRINK:
        assert big in text
        text = text.replace(big, small)
    return text


def _toml(config_text: str, path: Path, **inits: str) -> Path:
    lines = [f'{key} = "{value}"' for key, value in inits.items()]
    body = [line for line in config_text.splitlines() if not line.startswith(tuple(inits))]
    path.write_text("\n".join([*lines, *body]) + "\n", encoding="utf-8")
    return path


def test_dldrl_its_trains_from_a_registry_uri(
    tracking_uri: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("DLDRL_HOME", str(tmp_path / "home"))
    register_one(U4, "dldrl-u4-n80", "champion", tracking_uri, {})
    text = _small_config_text()
    uri = "models:/dldrl-u4-n80@champion"
    config = _toml(text, tmp_path / "from_registry.toml", lower_init=uri, upper_init=uri)
    out = tmp_path / "run.pt"
    argv = ["its", "--config", str(config), "--out", str(out), "--max-steps", "1", "--quiet"]
    assert dldrl([*argv, "--tracking-uri", tracking_uri]) == 0
    run = load_checkpoint(out)
    stored = run["run_config"]
    assert file_sha256(stored["upper_init"]) == file_sha256(U4)
    assert stored["lower_init"] == stored["upper_init"]
    # Step 1 trained the upper layer only: the lower layer is still the registry's.
    assert run["cursor"] == 1
    shipped = load_checkpoint(U4)["lower"]
    assert all(torch.equal(run["lower"][k], shipped[k]) for k in shipped)


def test_run_its_refuses_an_unknown_model_before_any_actor_starts(
    tracking_uri: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    text = (ROOT / "configs" / "its_u4_n80_shared25_cpu.toml").read_text()
    config = _toml(text, tmp_path / "unknown.toml", upper_init="models:/no-such-model@champion")
    store = tmp_path / "store"
    argv = ["--config", str(config), "--store", str(store), "--tracking-uri", tracking_uri]
    assert run_its([*argv, "--run-id", "unknown"]) == 2
    [line] = capsys.readouterr().err.splitlines()  # one line: no traceback
    assert line.startswith("run_its.py: error: upper_init 'models:/no-such-model@champion': ")
    assert not (store / "runs" / "unknown").exists()  # refused before the coordinator


def test_run_its_starts_its_ray_learners_from_a_registry_uri(
    tracking_uri: str, tmp_path: Path
) -> None:
    home = tmp_path / "home"
    register_one(U4, "dldrl-u4-n80", "champion", tracking_uri, {})
    uri = "models:/dldrl-u4-n80@champion"
    config = _toml(_small_config_text(), tmp_path / "ray.toml", lower_init=uri, upper_init=uri)
    store = tmp_path / "store"
    argv = ["--address", "local", "--config", str(config), "--store", str(store),
            "--tracking-uri", tracking_uri, "--run-id", "from-registry",
            "--max-steps", "1"]  # fmt: skip
    env = {**os.environ, "DLDRL_HOME": str(home), "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0"}
    run = subprocess.run(
        [sys.executable, str(ROOT / "pipeline" / "run_its.py"), *argv],
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    assert run.returncode == 0, run.stderr[-2000:]
    progress = json.loads((store / "runs" / "from-registry" / "progress.json").read_text())
    assert progress["cursor"] == 1
    # The run's config holds the checkpoint the URI named, downloaded once.
    for key in ("lower_init", "upper_init"):
        path = Path(progress["config"][key])
        assert path.is_relative_to(home)
        assert file_sha256(path) == file_sha256(U4)
    # Its MLflow run names the registry version it started from.
    from mlflow import MlflowClient

    params = MlflowClient(tracking_uri).get_run(progress["tracking_run_id"]).data.params
    assert params["lower_init_model"] == params["upper_init_model"] == "models:/dldrl-u4-n80/1"
