"""End to end on a real head node (``ray start --head`` on 127.0.0.1, own ports):
``ray job submit`` of a run on a user's Zarr set, stopped part-way and resumed from
its shards by a second job. The tiny config's job, its MLflow run and its registered
model are checked by the README's ray-cluster block
(``tests/pipeline/test_readme_commands.py``), so CI runs that job once."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from mlflow import MlflowClient

from pipeline.cli.main import main as dldrl
from storage.instance_source import open_reader

pytestmark = pytest.mark.distributed

REPO = Path(__file__).resolve().parents[2]
BIN = Path(sys.executable).parent


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture(scope="module")
def ray_head(tmp_path_factory):
    """A real head node with the job server, stopped by ending its ``--block``
    process (``ray stop`` would stop every Ray on the machine)."""
    env = {**os.environ, "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0"}
    subprocess.run(
        [BIN / "ray", "get-auth-token", "--generate"],
        env=env,
        check=True,
        capture_output=True,
        timeout=60,
    )
    # Own ports for everything that listens: other Ray instances may hold the defaults.
    port, dash, agent, metrics = (_free_port() for _ in range(4))
    log = tmp_path_factory.mktemp("ray") / "head.log"
    with log.open("w") as out:
        head = subprocess.Popen(
            [
                BIN / "ray",
                "start",
                "--head",
                "--block",
                "--node-ip-address",
                "127.0.0.1",
                "--port",
                str(port),
                "--dashboard-host",
                "127.0.0.1",
                "--dashboard-port",
                str(dash),
                "--include-dashboard",
                "true",
                "--num-cpus",
                "2",
                "--dashboard-agent-listen-port",
                str(agent),
                "--metrics-export-port",
                str(metrics),
                "--disable-usage-stats",
            ],
            env=env,
            stdout=out,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
    address = f"http://127.0.0.1:{dash}"
    deadline = time.time() + 240
    while True:
        # The job agent comes up after the dashboard: a trivial job proves both.
        probe = subprocess.run(
            [BIN / "ray", "job", "submit", "--address", address, "--", "true"],
            env=env,
            capture_output=True,
            text=True,
            timeout=120,
        )
        if probe.returncode == 0:
            break
        if time.time() > deadline or head.poll() is not None:
            head.terminate()
            pytest.fail(f"ray head did not come up: {log.read_text()[-2000:]}")
        time.sleep(2)
    yield address, env
    head.terminate()
    try:
        head.wait(timeout=60)
    except subprocess.TimeoutExpired:
        os.killpg(head.pid, 9)


def _submit(address: str, env: dict[str, str], *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [
            BIN / "ray",
            "job",
            "submit",
            "--address",
            address,
            "--working-dir",
            str(REPO),
            "--",
            str(BIN / "python"),
            "pipeline/run_its.py",
            *args,
        ],
        env=env,
        capture_output=True,
        text=True,
        timeout=900,
    )


def test_ray_job_submit_trains_on_a_zarr_set_and_resumes(ray_head, tracking_uri, tmp_path):
    """A user's own maps: ``dldrl generate --out maps.zarr``, a job that trains on
    them (the rollout workers read their blocks from the set) stopped part-way, and a
    second job that resumes the run from its shards to the end."""
    address, env = ray_head
    maps = tmp_path / "maps.zarr"
    argv = ["generate", "--tasks", "8", "--count", "96", "--seed", "3",
            "--distribution", "clustered", "--clusters", "2", "--out", str(maps)]  # fmt: skip
    assert dldrl(argv) == 0
    config = tmp_path / "maps.toml"
    text = (REPO / "tests" / "data" / "its_micro.toml").read_text()
    text = text.replace("n_tasks = 8\n", f'n_tasks = 8\ninstances = "file://{maps}"\n')
    config.write_text(text.replace("pretrain_epochs = 1", "pretrain_epochs = 0"))
    store = tmp_path / "store"
    common = ["--store", str(store), "--tracking-uri", tracking_uri]

    first = _submit(address, env, "--config", str(config), "--run-id", "maps-job",
                    "--max-steps", "3", *common)  # fmt: skip
    assert first.returncode == 0, first.stdout[-3000:] + first.stderr[-3000:]
    assert "joined the Ray cluster" in first.stdout
    record = store / "runs" / "maps-job" / "progress.json"
    progress = json.loads(record.read_text())
    assert progress["cursor"] == 3
    assert progress["status"] == "running"
    assert progress["instance_set"]["uri"] == f"file://{maps}"
    shards = sorted((store / "runs" / "maps-job" / "data" / "lower-e00001").glob("*.parquet"))
    assert len(shards) == 4  # epoch 1's 64 instances in shards of 16, rolled by the workers
    sidecar = json.loads(Path(f"{shards[0]}.json").read_text())
    assert tuple(sidecar["instance_range"]) == (0, 16)  # the set's first rows
    coords, _ = open_reader(f"file://{maps}").rows(0, 1)
    table = pq.read_table(shards[0]).to_pylist()
    rows = [r for r in table if r["instance"] == 0]
    tasks = np.array([xy for r in rows for xy in r["tasks"]])  # its UAVs' subsets
    assert np.allclose(rows[0]["depot"], coords[0, 0], atol=1e-6)
    assert np.allclose(np.sort(tasks, axis=0), np.sort(coords[0, 1:], axis=0), atol=1e-6)

    again = _submit(address, env, "--resume", "maps-job", *common)
    assert again.returncode == 0, again.stdout[-3000:] + again.stderr[-3000:]
    assert "maps-job: finished at step 8/8" in again.stdout
    done = json.loads(record.read_text())
    assert done["status"] == "finished"
    assert done["tracking_run_id"] == progress["tracking_run_id"]
    assert done["instance_set"] == progress["instance_set"]
    assert [r["step"] for r in done["history"]] == list(range(8))
    client = MlflowClient(tracking_uri=tracking_uri)
    assert client.get_run(done["tracking_run_id"]).info.status == "FINISHED"
