"""MLflow tracking of ITS steps against a real sqlite store."""

from __future__ import annotations

import pytest
from mlflow import MlflowClient
from testkit import TINY_MODEL

from models.configs import flatten, from_dict
from models.errors import InputError
from models.training.its_schedule import its_schedule
from pipeline.config import ITSRunConfig
from pipeline.its.local import run_its_local
from pipeline.tracking.mlflow_run import MLflowCallbacks, check_tracking_uri

MICRO = {
    "problem": {"n_tasks": 6, "n_uavs": 2},
    "upper_model": {"n_uavs": 2, **TINY_MODEL},
    "lower_model": {**TINY_MODEL},
    "upper": {"epoch_size": 32, "batch_size": 16, "val_size": 16, "baseline": {"eval_size": 16}},
    "lower": {"epoch_size": 32, "batch_size": 16, "val_size": 16, "baseline": {"eval_size": 16}},
    "its": {"pretrain_epochs": 1, "epochs": 2, "intensive_epochs": 0, "continuous_epochs": 1},
}


def test_its_steps_are_logged_and_a_resume_continues_the_run(tracking_uri, tmp_path):
    cfg = from_dict(ITSRunConfig, MICRO)
    cbs = MLflowCallbacks(tracking_uri, "its-test", "micro", params=flatten(cfg))
    out = tmp_path / "its.pt"
    run_its_local(cfg, out, callbacks=cbs, max_steps=3, progress=False)
    again = MLflowCallbacks(tracking_uri, run_id=cbs.run_id)
    run_its_local(None, out, resume=True, callbacks=again, progress=False)
    again.finish()
    client = MlflowClient(tracking_uri=tracking_uri)
    run = client.get_run(cbs.run_id)
    assert run.info.status == "FINISHED"
    assert run.data.params["its.epochs"] == "2"
    assert run.data.params["upper.optim.lr_decay"] == "0.995"
    steps = list(its_schedule(cfg.its))
    upper_steps = [s.index for s in steps if s.kind == "train_upper"]
    history = client.get_metric_history(cbs.run_id, "upper/objective")
    assert sorted(m.step for m in history) == upper_steps
    assert client.get_metric_history(cbs.run_id, "upper/val_greedy_objective")
    assert len(client.search_runs([run.info.experiment_id])) == 1  # resumed, not a new run


def test_relative_or_non_sqlite_uris_are_refused():
    for bad in ("sqlite:///relative.db", "file:///tmp/mlruns", "mlruns"):
        with pytest.raises(InputError, match="absolute sqlite"):
            check_tracking_uri(bad)
    assert check_tracking_uri("sqlite:////abs/x.db") == "sqlite:////abs/x.db"


def test_its_command_logs_to_mlflow_and_resumes_the_same_run(tracking_uri, tmp_path):
    import contextlib
    import io
    import json

    from pipeline.cli.main import main

    cfg_file = tmp_path / "micro.toml"
    cfg_file.write_text(
        "\n".join(
            f"[{section}]\n"
            + "\n".join(
                f"{k} = {json.dumps(v)}" for k, v in body.items() if not isinstance(v, dict)
            )
            + "".join(
                f"\n[{section}.{k}]\n"
                + "\n".join(f"{kk} = {json.dumps(vv)}" for kk, vv in v.items())
                for k, v in body.items()
                if isinstance(v, dict)
            )
            for section, body in MICRO.items()
        )
    )
    out = tmp_path / "its.pt"
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        assert (
            main(
                [
                    "its",
                    "--config",
                    str(cfg_file),
                    "--out",
                    str(out),
                    "--max-steps",
                    "2",
                    "--tracking-uri",
                    tracking_uri,
                    "--quiet",
                ]
            )
            == 0
        )
        assert (
            main(["its", "--out", str(out), "--resume", "--tracking-uri", tracking_uri, "--quiet"])
            == 0
        )
    ids = {line.split()[2] for line in buf.getvalue().splitlines() if line.startswith("MLflow")}
    assert len(ids) == 1
    client = MlflowClient(tracking_uri=tracking_uri)
    run = client.get_run(ids.pop())
    assert run.info.status == "FINISHED"
    n = len(list(its_schedule(from_dict(ITSRunConfig, MICRO).its)))
    assert max(m.step for m in client.get_metric_history(run.info.run_id, "upper/objective")) < n
    assert main(["its", "--out", str(out), "--tracking-uri", "sqlite:///rel.db"]) == 2
