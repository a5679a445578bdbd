"""End to end: ``ray start --head`` on 127.0.0.1, ``ray job submit`` of the tiny ITS
config, then the MLflow run, its artifacts and the registered model, pulled by
alias and solving instances that the checker accepts."""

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

from models.problem.checker import check_solution
from models.problem.io import instance_to_dict, load_instances, load_solutions
from pipeline.cli.main import main as dldrl
from storage.instance_source import open_reader

pytestmark = pytest.mark.distributed

REPO = Path(__file__).resolve().parents[2]
BIN = Path(sys.executable).parent
TINY = "configs/its_u4_n20_tiny.toml"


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


def test_ray_job_submit_trains_tracks_and_registers(ray_head, tracking_uri, tmp_path):
    address, env = ray_head
    store = tmp_path / "store"
    job = _submit(address, env, "--config", TINY, "--store", str(store),
                  "--tracking-uri", tracking_uri, "--run-id", "tiny-job")  # fmt: skip
    assert job.returncode == 0, job.stdout[-3000:] + job.stderr[-3000:]
    assert "joined the Ray cluster" in job.stdout  # not an embedded one
    assert "tiny-job: finished at step 24/24" in job.stdout

    progress = json.loads((store / "runs" / "tiny-job" / "progress.json").read_text())
    assert progress["status"] == "finished"
    assert progress["cursor"] == progress["total_steps"] == 24
    client = MlflowClient(tracking_uri=tracking_uri, registry_uri=tracking_uri)
    run = client.get_run(progress["tracking_run_id"])
    assert run.info.status == "FINISHED"
    assert run.data.params["problem.n_uavs"] == "4"
    upper_cost = client.get_metric_history(run.info.run_id, "upper/objective")
    assert len(upper_cost) == 6  # one per upper epoch
    lower_cost = client.get_metric_history(run.info.run_id, "lower/objective")
    assert len(lower_cost) == 3 + 2 + 2 + 1 + 1  # pretraining, two intensive pairs, alternate
    figures = {f.path for f in client.list_artifacts(run.info.run_id, "figures")}
    assert figures == {"figures/learning_curves.png", "figures/routes.png"}

    mv = client.get_model_version_by_alias("dldrl-u4-n20", "champion")
    assert mv.tags["n_uavs"] == "4"
    assert mv.run_id == run.info.run_id

    inst_path, sol_path = tmp_path / "inst.json", tmp_path / "sol.json"
    assert (
        dldrl(
            [
                "generate",
                "--tasks",
                "20",
                "--uavs",
                "4",
                "--count",
                "8",
                "--seed",
                "5",
                "--out",
                str(inst_path),
            ]
        )
        == 0
    )
    home = {"DLDRL_HOME": str(tmp_path / "home")}
    os.environ.update(home)
    try:
        assert (
            dldrl(
                [
                    "solve",
                    str(inst_path),
                    "--method",
                    "dl-drl",
                    "--model",
                    "models:/dldrl-u4-n20@champion",
                    "--tracking-uri",
                    tracking_uri,
                    "--out",
                    str(sol_path),
                ]
            )
            == 0
        )
    finally:
        os.environ.pop("DLDRL_HOME")
    instances, solutions = load_instances(inst_path), load_solutions(sol_path)
    for inst, sol in zip(instances, solutions, strict=True):
        assert check_solution(inst, sol).feasible
    assert sum(s.objective for s in solutions) / len(solutions) > 8  # > a quarter of tasks

    import mlflow.pyfunc

    from pipeline.tracking.registry import _global_uris

    with _global_uris(tracking_uri):  # restored after: later tests keep their defaults
        model = mlflow.pyfunc.load_model("models:/dldrl-u4-n20@champion")
        out = model.predict([instance_to_dict(instances[0])])
    assert out[0]["routes"] == [[int(t) for t in r] for r in solutions[0].routes]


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
