"""Keep a training run from moving ``@champion`` off a shipped model.

The set-up registers every shipped checkpoint (``checkpoints/<name>.pt``) as
``models:/<name>@champion``, and the README solves with those URIs. An ITS run
registers its versions under ``[pipeline] model_name`` and points ``@champion`` at
each accepted policy, starting with the first one, so a run (new or resumed) whose
model name is a shipped name would make ``models:/<name>@champion`` load an early
model of that run instead of the shipped one, silently and mid-run. That is refused
before any actor starts unless the user asks for it.
"""

from __future__ import annotations

from pathlib import Path

from models.errors import InputError


def shipped_champion(tracking_uri: str, name: str, root: Path | None = None) -> Path | None:
    """The shipped checkpoint that ``models:/<name>@champion`` holds in the registry
    at ``tracking_uri``, or None (no such shipped model, no such alias, or the alias
    names another file). Files are matched by the ``sha256`` tag every version gets."""
    from mlflow import MlflowClient

    from pipeline.cli.register import SHIPPED, aliased_version, shipped_models
    from pipeline.tracking.registry import file_sha256

    found = [Path(m["path"]) for m in shipped_models(root or SHIPPED) if m["name"] == name]
    if not found or not found[0].is_file():
        return None
    client = MlflowClient(tracking_uri=tracking_uri, registry_uri=tracking_uri)
    current = aliased_version(client, name, "champion")
    if current is None:
        return None
    return found[0] if current.tags.get("sha256") == file_sha256(found[0]) else None


def check_champion_is_not_shipped(
    tracking_uri: str, name: str, replace: bool, root: Path | None = None
) -> None:
    """Raise :class:`InputError` when ``models:/<name>@champion`` is a shipped
    checkpoint and ``replace`` (``run_its.py --replace-shipped-champion``) is off."""
    if replace:
        return
    shipped = shipped_champion(tracking_uri, name, root)
    if shipped is None:
        return
    raise InputError(
        f"[pipeline] model_name {name!r}: models:/{name}@champion in {tracking_uri} is the "
        f"shipped {shipped.name}, and this run would move @champion to its own versions "
        "(from its first accepted policy on). Give the run its own [pipeline] model_name, "
        "or pass --replace-shipped-champion to let it take the alias"
    )
