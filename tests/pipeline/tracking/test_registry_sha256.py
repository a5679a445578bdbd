"""Registry downloads are checked against their version's ``sha256`` tag, cache hits
too (issue 37 §3), on a real MLflow sqlite store with the shipped U4 model.

The tampering is done to real files: the download cache under ``$DLDRL_HOME`` and
the artifact store next to the database (``mlartifacts``), as an attacker or a
corrupted disk would.
"""

from __future__ import annotations

import logging
import shutil
from pathlib import Path

import pytest
from testkit import run_cli

from models.errors import InputError
from pipeline.cli.register import SHIPPED, register_one
from pipeline.tracking.registry import file_sha256, resolve_model

U4 = SHIPPED / "dldrl-u4-n80.pt"
URI = "models:/dldrl-u4-n80@champion"


@pytest.fixture
def registered(tracking_uri: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> str:
    monkeypatch.setenv("DLDRL_HOME", str(tmp_path / "home"))  # the download cache
    assert register_one(U4, "dldrl-u4-n80", "champion", tracking_uri, {}) == ("1", True)
    return tracking_uri


def _stored(tmp_path: Path) -> Path:
    """The registered checkpoint in the artifact store (not the download cache)."""
    (path,) = [p for p in (tmp_path / "mlartifacts").rglob("*.pt") if p.name == U4.name]
    return path


def test_a_bad_cache_hit_is_downloaded_again(
    registered: str, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    good = file_sha256(U4)
    path = resolve_model(URI, registered)
    assert path.is_relative_to(tmp_path / "home")
    assert file_sha256(path) == good
    assert resolve_model(URI, registered) == path  # a good hit: the same file

    with path.open("ab") as f:
        f.write(b"tampered")
    bad = file_sha256(path)
    with caplog.at_level(logging.WARNING, logger="pipeline.tracking.registry"):
        again = resolve_model(URI, registered)
    assert file_sha256(again) == good
    assert again.read_bytes() == U4.read_bytes()
    assert f"{URI}: the cached {path} has sha256 {bad}, but the version's sha256 tag is {good}" in (
        caplog.text
    )


def test_a_download_that_is_not_the_registered_file_is_refused(
    registered: str, tmp_path: Path
) -> None:
    good = file_sha256(U4)
    stored = _stored(tmp_path)
    assert file_sha256(stored) == good
    data = bytearray(stored.read_bytes())
    data[-1] ^= 0xFF  # the store now holds another file
    stored.write_bytes(bytes(data))
    bad = file_sha256(stored)
    assert bad != good
    message = (
        f"{URI}: the registry's checkpoint for version 1 of 'dldrl-u4-n80' has sha256 {bad}, "
        f"but the version's sha256 tag is {good}; refusing it"
    )
    with pytest.raises(InputError) as info:
        resolve_model(URI, registered)
    assert str(info.value).startswith(message)
    assert not list((tmp_path / "home").rglob("*.pt"))  # nothing bad left for a later hit

    # Through the command line: one line, exit 2, no solution.
    inst, out = tmp_path / "one.json", tmp_path / "out.json"
    inst.write_text('{"depot": [0, 0], "tasks": [[0.5, 0.5]], "n_uavs": 4, "max_distance": 2}')
    argv = ["solve", str(inst), "--method", "dl-drl", "--model", URI, "--out", str(out)]
    code, _, err = run_cli([*argv, "--tracking-uri", registered])
    assert code == 2
    assert err.startswith(f"dldrl: error: {message}")
    assert err.count("\n") == 1
    assert not out.exists()

    # A bad cache over a bad store: downloaded once more, then refused.
    cache = next((tmp_path / "home" / "models").iterdir())  # <store key>/<name>/<version>
    hit = cache / "dldrl-u4-n80" / "1" / "artifacts" / U4.name
    hit.parent.mkdir(parents=True)
    shutil.copyfile(stored, hit)
    with pytest.raises(InputError, match="refusing it"):
        resolve_model(URI, registered)
    assert not hit.exists()


def test_a_version_without_its_tag_is_refused(registered: str) -> None:
    from mlflow import MlflowClient

    client = MlflowClient(tracking_uri=registered, registry_uri=registered)
    client.delete_model_version_tag("dldrl-u4-n80", "1", "sha256")
    with pytest.raises(InputError, match=r"version 1 of 'dldrl-u4-n80' has no valid sha256 tag"):
        resolve_model(URI, registered)
    client.set_model_version_tag("dldrl-u4-n80", "1", "sha256", "not-a-digest")
    with pytest.raises(InputError, match=r"has no valid sha256 tag \('not-a-digest'\)"):
        resolve_model(URI, registered)
