"""Fixtures shared by the whole suite."""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

import pytest
from hypothesis import settings

# Every Ray process of the tests stays on 127.0.0.1. Ray rewrites a 127.0.0.1
# *address to connect to* into this host's outward IP unless "clusters" are off
# (its flag for single-machine use); set before anything imports ray.
os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")

# Under pytest-xdist (`make test` runs two workers) each worker keeps its Ray files,
# `ray_current_cluster` included, in its own temp root: otherwise a command that
# looks for a running cluster (run_its.py's default `--address auto`, `dldrl demo`)
# would join the other worker's embedded Ray.
if "PYTEST_XDIST_WORKER" in os.environ:
    _ray_root = Path(tempfile.gettempdir()) / f"dldrl-{os.environ['PYTEST_XDIST_WORKER']}"
    _ray_root.mkdir(exist_ok=True)
    os.environ["RAY_TMPDIR"] = str(_ray_root)

# Hypothesis' per-example deadline is a timed assertion, which the suite never
# makes (speed is a benchmark figure); two workers on two cores would trip it.
settings.register_profile("dldrl", deadline=None)
settings.load_profile("dldrl")


@pytest.fixture(scope="session")
def migrated_db(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A fresh MLflow sqlite database costs ~8 s of migrations: do it once per session."""
    from mlflow import MlflowClient

    db = tmp_path_factory.mktemp("mlflow") / "template.db"
    MlflowClient(tracking_uri=f"sqlite:///{db}").search_experiments()
    return db


@pytest.fixture
def tracking_uri(migrated_db: Path, tmp_path: Path) -> str:
    """A private copy of the migrated database, as an absolute sqlite URI."""
    db = tmp_path / "mlflow.db"
    shutil.copy(migrated_db, db)
    return f"sqlite:///{db}"


@pytest.fixture(scope="module")
def local_ray():
    """A fresh 2-CPU local Ray on 127.0.0.1 for one test module (never one found running)."""
    import ray

    ray.init(
        address="local",
        num_cpus=2,
        include_dashboard=False,
        _node_ip_address="127.0.0.1",
        logging_level="ERROR",
        configure_logging=False,
    )
    yield
    ray.shutdown()
