"""The README's command blocks marked ``<!-- readme-test: NAME -->`` run as written.

Each marked block is run line by line by bash in a fresh folder whose ``.venv``
links to the project's, so ``.venv/bin/dldrl ...`` means what it means in a clone.
The shipped models are registered first in a private MLflow store (the set-up's
``dldrl register --shipped``), which ``MLFLOW_TRACKING_URI`` points the commands at.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from models import allocator
from models.problem.checker import check_all
from models.problem.io import instance_to_dict, load_instances, load_solutions
from pipeline.cli.main import main as dldrl

ROOT = Path(__file__).resolve().parents[2]


def readme_block(name: str) -> list[str]:
    """The commands of the bash block after ``<!-- readme-test: name -->``, with
    backslash continuations joined."""
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    match = re.search(
        rf"<!-- readme-test: {re.escape(name)} -->\s*```bash\n(.*?)```", text, re.DOTALL
    )
    assert match is not None, f"README has no block marked readme-test: {name}"
    joined = match.group(1).replace("\\\n", " ")
    return [line.strip() for line in joined.splitlines() if line.strip()]


@pytest.fixture
def clone_dir(tmp_path: Path) -> Path:
    work = tmp_path / "work"
    work.mkdir()
    (work / ".venv").symlink_to(Path(sys.prefix))  # the interpreter running the tests
    return work


def test_learned_search_and_lower_decode_blocks_run_as_written(
    clone_dir: Path, tracking_uri: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("DLDRL_HOME", str(tmp_path / "home"))
    monkeypatch.setenv("MLFLOW_TRACKING_URI", tracking_uri)
    assert dldrl(["register", "--shipped"]) == 0
    env = {**os.environ, "MLFLOW_TRACKING_URI": tracking_uri}
    commands = readme_block("learned-search")
    assert any("--refine pyvrp" in c for c in commands)
    # The lower-decode block too, in the same folder and registry (one set-up).
    more = readme_block("lower-decode")
    assert any("--lower-augment 8" in c for c in more)
    for command in [*commands, *more]:
        proc = subprocess.run(
            ["bash", "-c", command], cwd=clone_dir, env=env, capture_output=True, text=True,
            timeout=300,
        )  # fmt: skip
        assert proc.returncode == 0, f"{command}\n{proc.stdout}\n{proc.stderr}"
        assert "Traceback" not in proc.stderr
    insts = load_instances(clone_dir / "u4n200.json")
    refined = load_solutions(clone_dir / "u4n200-refined.json")
    augmented = load_solutions(clone_dir / "u4n200-aug8-polish.json")
    assert all(r.feasible for r in check_all(insts, refined) + check_all(insts, augmented))
    assert {s.method for s in refined} == {"dl-drl → PyVRP 0.5 s"}
    assert {s.method for s in augmented} == {"dl-drl-aug8 + PyVRP LS"}
    assert all(s.time_s >= 0.5 for s in refined)  # the method's time plus the budget
    lowered = load_solutions(clone_dir / "u4n200-laug8.json")
    assert all(r.feasible for r in check_all(insts, lowered))
    assert {s.method for s in lowered} == {"dl-drl-aug8-laug8"}
    top = load_solutions(clone_dir / "u4n200-ltop2.json")
    assert all(r.feasible for r in check_all(insts, top))
    assert {s.method for s in top} == {"dl-drl-aug8-laug8-lsampling4-ltop2"}


@pytest.mark.distributed
@pytest.mark.slow
@pytest.mark.exclusive
def test_ray_cluster_block_runs_as_written(tracking_uri: str, tmp_path: Path) -> None:
    """The local-cluster block, literally, from the repository root; only the
    placeholder paths are filled in. It starts (and stops) Ray on its default ports."""
    commands = readme_block("ray-cluster")
    assert commands[0] == "source .venv/bin/activate"
    assert commands[-1] == "ray stop"
    store = tmp_path / "store"
    script = "\n".join(commands)
    script = script.replace("/abs/path/store", str(store))
    script = script.replace("sqlite:////abs/path/mlflow.db", tracking_uri)
    assert "/abs/path" not in script
    env = {k: v for k, v in os.environ.items() if k != "VIRTUAL_ENV"}
    # set -e: the first failing command fails the block; the trap always stops Ray.
    full = f"set -e\ntrap 'ray stop --force >/dev/null 2>&1 || true' EXIT\n{script}\n"
    proc = subprocess.run(
        ["bash", "-c", full], cwd=ROOT, env=env, capture_output=True, text=True, timeout=900
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert "joined the Ray cluster" in proc.stdout  # not an embedded one
    assert "finished at step 24/24" in proc.stdout
    runs = list((store / "runs").iterdir())
    assert len(runs) == 1
    progress = json.loads((runs[0] / "progress.json").read_text())
    assert progress["status"] == "finished"
    assert progress["cursor"] == progress["total_steps"] == 24
    # The job's MLflow run and registered model (this is CI's one tiny ITS job).
    check_tiny_run_tracked_and_registered(progress["tracking_run_id"], tracking_uri, tmp_path)


def check_tiny_run_tracked_and_registered(run_id: str, tracking_uri: str, tmp_path: Path) -> None:
    """The tiny config's MLflow run (params, one metric per epoch, the figures) and
    its registered model, pulled by alias: by ``dldrl solve`` and by pyfunc."""
    import mlflow.pyfunc
    from mlflow import MlflowClient

    from pipeline.tracking.registry import _global_uris

    client = MlflowClient(tracking_uri=tracking_uri, registry_uri=tracking_uri)
    run = client.get_run(run_id)
    assert run.info.status == "FINISHED"
    assert run.data.params["problem.n_uavs"] == "4"
    assert len(client.get_metric_history(run_id, "upper/objective")) == 6  # upper epochs
    lower = client.get_metric_history(run_id, "lower/objective")
    assert len(lower) == 3 + 2 + 2 + 1 + 1  # pretraining, two intensive pairs, alternate
    figures = {f.path for f in client.list_artifacts(run_id, "figures")}
    assert figures == {"figures/learning_curves.png", "figures/routes.png"}
    mv = client.get_model_version_by_alias("dldrl-u4-n20", "champion")
    assert mv.tags["n_uavs"] == "4"
    assert mv.run_id == run_id

    inst_path, sol_path = tmp_path / "inst.json", tmp_path / "sol.json"
    argv = ["generate", "--tasks", "20", "--uavs", "4", "--count", "8", "--seed", "5",
            "--out", str(inst_path)]  # fmt: skip
    assert dldrl(argv) == 0
    argv = ["solve", str(inst_path), "--method", "dl-drl", "--model",
            "models:/dldrl-u4-n20@champion", "--tracking-uri", tracking_uri,
            "--out", str(sol_path)]  # fmt: skip
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("DLDRL_HOME", str(tmp_path / "home"))
        assert dldrl(argv) == 0
    instances, solutions = load_instances(inst_path), load_solutions(sol_path)
    assert all(r.feasible for r in check_all(instances, solutions))
    assert sum(s.objective for s in solutions) / len(solutions) > 8  # > a quarter of tasks
    with _global_uris(tracking_uri):  # restored after: later tests keep their defaults
        model = mlflow.pyfunc.load_model("models:/dldrl-u4-n20@champion")
        out = model.predict([instance_to_dict(instances[0])])
    assert out[0]["routes"] == [[int(t) for t in r] for r in solutions[0].routes]


def test_bench_block_runs_as_written(clone_dir: Path) -> None:
    commands = readme_block("bench")
    assert len(commands) == 2
    for command, layer in zip(commands, ("upper", "lower"), strict=True):
        proc = subprocess.run(
            ["bash", "-c", command], cwd=clone_dir, capture_output=True, text=True, timeout=300
        )
        assert proc.returncode == 0, f"{command}\n{proc.stdout}\n{proc.stderr}"
        result = json.loads(proc.stdout.strip().splitlines()[-1])
        assert result["layer"] == layer
        assert {"fast_inst_per_s", "reference_inst_per_s", "threads", "bf16"} <= set(result)
        if allocator.choice() == "jemalloc" and allocator.jemalloc_path() is not None:
            assert result["allocator"] == "jemalloc"  # the command re-executed itself


@pytest.mark.slow
def test_own_maps_block_runs_as_written(clone_dir: Path) -> None:
    """Generate clustered maps and convert a file into Zarr sets, then train the tiny
    config's first upper epoch on the maps (a fresh clone has ``configs/``)."""
    from storage.checkpoints import load_checkpoint
    from storage.instance_store import InstanceSetReader

    (clone_dir / "configs").symlink_to(ROOT / "configs")
    commands = readme_block("own-maps")
    assert any("--distribution clustered" in c for c in commands)
    for command in commands:
        proc = subprocess.run(
            ["bash", "-c", command], cwd=clone_dir, capture_output=True, text=True, timeout=600
        )
        assert proc.returncode == 0, f"{command}\n{proc.stdout}\n{proc.stderr}"
        assert "Traceback" not in proc.stderr
    maps = InstanceSetReader.open(clone_dir / "maps.zarr").meta
    assert (maps.count, maps.n_tasks, maps.source) == (
        1200,
        20,
        "clustered(clusters=5, spread=0.05)",
    )
    fields = InstanceSetReader.open(clone_dir / "fields.zarr").meta
    assert (fields.count, fields.per_instance_d) == (300, True)
    ckpt = load_checkpoint(clone_dir / "runs" / "maps.pt")
    assert ckpt["cursor"] == 5
    uri = f"file://{(clone_dir / 'maps.zarr').resolve()}"
    assert ckpt["run_config"]["problem"]["instances"] == uri
    assert ckpt["instance_set"]["uri"] == uri
    assert ckpt["history"][-1]["kind"] == "train_upper"


def test_missions_block_runs_as_written(clone_dir: Path) -> None:
    for part in ("docs", "benchmarks", "checkpoints"):
        (clone_dir / part).symlink_to(ROOT / part)
    commands = readme_block("missions")
    assert len(commands) == 5
    for command in commands:
        proc = subprocess.run(
            ["bash", "-c", command], cwd=clone_dir, capture_output=True, text=True, timeout=300
        )
        assert proc.returncode == 0, f"{command}\n{proc.stdout}\n{proc.stderr}"
        assert "Traceback" not in proc.stderr
    mission = load_instances(ROOT / "docs" / "examples" / "mission.json")
    (sol,) = load_solutions(clone_dir / "mission-pyvrp.json")
    assert check_all(mission, [sol])[0].feasible
    assert sol.route_task_ids is not None
    (learned,) = load_solutions(clone_dir / "mission-dldrl.json")
    assert check_all(mission, [learned])[0].feasible
    assert learned.method == "dl-drl-sampling128 → PyVRP 1 s"
    chao = load_instances(ROOT / "benchmarks" / "data" / "chao_set4" / "p4.3.k.txt")
    assert check_all(chao, load_solutions(clone_dir / "p4.3.k-pyvrp.json"))[0].feasible
    assert (clone_dir / "p4.3.k.png").stat().st_size > 10_000


@pytest.mark.slow
def test_imitate_block_runs_as_written(clone_dir: Path, tmp_path: Path) -> None:
    """Labels first, then the tiny imitation config, which finds them in its label
    store and solves nothing again for the upper layer."""
    from storage.checkpoints import load_checkpoint

    (clone_dir / "configs").symlink_to(ROOT / "configs")
    env = {**os.environ, "DLDRL_HOME": str(tmp_path / "home")}
    env.pop("MLFLOW_TRACKING_URI", None)
    commands = readme_block("imitate")
    assert len(commands) == 2
    for command in commands:
        proc = subprocess.run(
            ["bash", "-c", command], cwd=clone_dir, env=env, capture_output=True, text=True,
            timeout=600,
        )  # fmt: skip
        assert proc.returncode == 0, f"{command}\n{proc.stdout}\n{proc.stderr}"
        assert "Traceback" not in proc.stderr
    ckpt = load_checkpoint(clone_dir / "runs" / "im.pt")
    rows = {r["kind"]: r for r in ckpt["history"]}
    assert rows["generate_labels"]["labels/reused"] == 1.0  # the first command's labels
    assert rows["imitate_lower"]["lower/imitation_loss"] > 0
    assert ckpt["cursor"] == len(ckpt["history"])
