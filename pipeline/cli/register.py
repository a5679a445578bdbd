"""``dldrl register``: put DL-DRL checkpoints into the MLflow model registry.

``dldrl register --shipped`` registers every model under ``checkpoints/`` that has a
metadata file ``<name>.json`` (the README set-up runs it), so that
``dldrl solve --model models:/dldrl-u4-n80@champion`` resolves on a fresh clone.
It is idempotent: a checkpoint whose sha256 the alias already points at is skipped.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from models.errors import InputError

SHIPPED = Path(__file__).resolve().parents[2] / "checkpoints"


def add_parser(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = subparsers.add_parser(
        "register",
        help="register DL-DRL checkpoints in the MLflow model registry",
        description="Register a DL-DRL checkpoint (or, with --shipped, every shipped one) "
        "as a new version of a registered model and point an alias at it.",
    )
    p.add_argument("checkpoint", nargs="?", type=Path, help="a DL-DRL checkpoint")
    p.add_argument("--name", help="registered model name, e.g. dldrl-u4-n80")
    p.add_argument("--alias", default="champion")
    p.add_argument("--shipped", action="store_true", help="every model in checkpoints/")
    p.add_argument("--tracking-uri", help="MLflow store (default: the project's, ~/.dldrl)")


def shipped_models(root: Path = SHIPPED) -> list[dict[str, Any]]:
    """The metadata of each shipped model (``checkpoints/dldrl-*.json``)."""
    out = []
    for meta in sorted(root.glob("dldrl-*.json")):
        d = json.loads(meta.read_text(encoding="utf-8"))
        for key in ("name", "checkpoint", "n_uavs", "n_tasks"):
            if key not in d:
                raise InputError(f"{meta}: metadata has no {key!r}")
        d["path"] = str(root / d["checkpoint"])
        out.append(d)
    return out


def aliased_version(client: Any, name: str, alias: str) -> Any:
    """The version ``name@alias`` points at, or None when there is no such model or alias."""
    from mlflow.exceptions import MlflowException

    try:
        return client.get_model_version_by_alias(name, alias)
    except MlflowException:
        return None


def register_one(
    path: Path, name: str, alias: str, tracking_uri: str, tags: dict[str, str]
) -> tuple[str, bool]:
    """(version, registered now?) for ``path`` under ``name@alias``."""
    from mlflow import MlflowClient

    from pipeline.its.local import load_dldrl_models
    from pipeline.tracking.mlflow_run import experiment_id
    from pipeline.tracking.registry import file_sha256, register_model

    upper, _, _ = load_dldrl_models(path)  # refuse anything that is not a DL-DRL model
    digest = file_sha256(path)
    client = MlflowClient(tracking_uri=tracking_uri, registry_uri=tracking_uri)
    current = aliased_version(client, name, alias)
    if current is not None and current.tags.get("sha256") == digest:
        return str(current.version), False
    exp_id = experiment_id(client, "dldrl-shipped", tracking_uri)
    run = client.create_run(exp_id, run_name=f"register-{name}")
    version = register_model(
        tracking_uri,
        run.info.run_id,
        str(path),
        name,
        alias,
        {
            # A V-agnostic model allocates to any fleet: its own kind in the registry.
            "n_uavs": "any" if upper.n_uavs is None else str(upper.n_uavs),
            "kind": "fleet" if upper.n_uavs is None else "paper",
            **tags,
        },
    )
    client.set_terminated(run.info.run_id)
    return version, True


def run(args: argparse.Namespace) -> int:
    from pipeline.tracking.mlflow_run import check_tracking_uri, default_tracking_uri

    uri = check_tracking_uri(args.tracking_uri) if args.tracking_uri else default_tracking_uri()
    if args.shipped:
        todo = [
            (
                Path(m["path"]),
                m["name"],
                {k: str(v) for k, v in m.items() if isinstance(v, str | int | float)},
            )
            for m in shipped_models()
        ]
    else:
        if args.checkpoint is None or not args.name:
            raise InputError("give CHECKPOINT and --name, or --shipped")
        todo = [(args.checkpoint, args.name, {})]
    for path, name, tags in todo:
        version, new = register_one(path, name, args.alias, uri, tags)
        state = "registered" if new else "already registered"
        print(f"{state}: models:/{name}@{args.alias} -> version {version} ({path.name})")
    return 0
