"""The MLflow model registry: register trained DL-DRL models, pull them by alias.

One registered model bundles both layers: an MLflow *pyfunc* model whose artifact
is our solver checkpoint (the two state_dicts and their configs, loaded with
``weights_only=True``) and whose code is this project's packages. That avoids
``mlflow.pytorch.log_model``'s default pt2 format, which keeps only ``forward`` and
loses the decoders. ``mlflow.pyfunc.load_model("models:/dldrl-u4-n80@champion")``
gives a model whose ``predict`` takes instance dicts (the JSON format) and returns
solution dicts; ``dldrl solve --model models:/…`` downloads the checkpoint and
uses it directly.

Tags on each version: ``n_uavs``, ``n_tasks`` (the training N), ``device``,
``data_seen``, so that a mismatched instance can be told which models exist.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import logging
import os
import re
import shutil
import sys
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from models.errors import InputError

log = logging.getLogger(__name__)

CHECKPOINT_ARTIFACT = "checkpoint"
MODEL_PREFIX = "models:/"


def _requirements() -> list[str]:
    import mlflow
    import numpy
    import torch

    return [
        f"torch=={torch.__version__.split('+')[0]}",
        f"numpy=={numpy.__version__}",
        f"mlflow=={mlflow.__version__}",
        "scipy",
    ]


def _code_paths() -> list[str]:
    """The project's packages, shipped with the model so it loads without them."""
    import models
    import pipeline
    import storage

    return [str(Path(m.__file__).parent) for m in (models, pipeline, storage) if m.__file__]


def pyfunc_model() -> Any:
    import mlflow.pyfunc

    class DLDRLModel(mlflow.pyfunc.PythonModel):  # type: ignore[misc,name-defined]
        """Solve instance dicts with both layers (greedy; params may ask sampling)."""

        def load_context(self, context: Any) -> None:
            from pipeline.its.local import load_dldrl_models

            path = context.artifacts[CHECKPOINT_ARTIFACT]
            self.upper, self.lower, self.layout = load_dldrl_models(path, "cpu")

        # No type hints: MLflow would try to derive an input schema from them.
        def predict(self, context, model_input, params=None):  # type: ignore[no-untyped-def]
            import torch

            from models.dldrl import solve_dldrl
            from models.problem.io import instance_from_dict, solution_to_dict

            p = params or {}
            rows = model_input if isinstance(model_input, list) else [model_input]
            instances = [instance_from_dict(r, f"input[{i}]") for i, r in enumerate(rows)]
            gen = torch.Generator().manual_seed(int(p.get("seed", 0)))
            decode = str(p.get("decode", "greedy"))
            samples = int(p.get("samples", 128 if decode == "sampling" else 1))
            sols = solve_dldrl(
                self.upper, self.lower, instances, decode, samples, 64, gen, self.layout
            )
            return [solution_to_dict(s) for s in sols]

    return DLDRLModel()


@contextlib.contextmanager
def _global_uris(uri: str) -> Iterator[None]:
    """``log_model`` only knows MLflow's global URIs, which also set environment
    variables; put them back afterwards so no later default silently points here."""
    import mlflow

    saved = {k: os.environ.get(k) for k in ("MLFLOW_TRACKING_URI", "MLFLOW_REGISTRY_URI")}
    mlflow.set_tracking_uri(uri)
    mlflow.set_registry_uri(uri)
    try:
        yield
    finally:
        # None puts MLflow back to "not set" (its own default), without the env var.
        mlflow.set_tracking_uri(saved["MLFLOW_TRACKING_URI"])  # type: ignore[arg-type]
        mlflow.set_registry_uri(saved["MLFLOW_REGISTRY_URI"])  # type: ignore[arg-type]
        for key, value in saved.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value


@contextlib.contextmanager
def _quiet_model_logging() -> Iterator[None]:
    """Silence MLflow's known-harmless chatter while a model is logged, so that a user
    of ``dldrl register`` or ``make run`` sees the project's own lines.

    Per model MLflow says: "Add type hints to the predict method" (our ``predict``
    takes JSON-like dicts on purpose, so there is no schema to infer), that
    ``python_model`` is serialised with CloudPickle (ours is defined in code that
    ships with the model), an artifact download bar, and "Successfully registered
    model" / "Created version" on stderr (we print one line of our own). What it
    writes to stderr is shown after all when logging fails.
    """
    pyfunc_log = logging.getLogger("mlflow.pyfunc")
    level = pyfunc_log.level
    bar = os.environ.get("MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR")
    captured = io.StringIO()
    pyfunc_log.setLevel(logging.ERROR)
    os.environ["MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR"] = "false"
    try:
        with warnings.catch_warnings(), contextlib.redirect_stderr(captured):
            warnings.filterwarnings("ignore", message=".*Add type hints to the `predict`")
            yield
    except BaseException:
        sys.stderr.write(captured.getvalue())
        raise
    finally:
        pyfunc_log.setLevel(level)
        if bar is None:
            os.environ.pop("MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR", None)
        else:
            os.environ["MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR"] = bar


def file_sha256(path: str | Path) -> str:
    """The hex sha256 of a file: the ``sha256`` tag of every registered version."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def register_model(
    tracking_uri: str,
    run_id: str,
    checkpoint: str,
    name: str,
    aliases: str | tuple[str, ...] = "champion",
    tags: dict[str, str] | None = None,
) -> str:
    """Log ``checkpoint`` as a pyfunc model of MLflow run ``run_id``, register it as a
    new version of ``name`` and point ``aliases`` (one or several) at it. Returns the
    version.

    Every version is tagged with the file's ``sha256``: ``dldrl ship`` copies a run's
    export byte for byte, so ``dldrl register --shipped`` can tell that the alias
    already names this file and register no second copy of it."""
    import mlflow
    import mlflow.pyfunc
    from mlflow import MlflowClient

    client = MlflowClient(tracking_uri=tracking_uri, registry_uri=tracking_uri)
    with _global_uris(tracking_uri), _quiet_model_logging(), mlflow.start_run(run_id=run_id):
        info = mlflow.pyfunc.log_model(
            name="model",
            python_model=pyfunc_model(),
            artifacts={CHECKPOINT_ARTIFACT: checkpoint},
            code_paths=_code_paths(),
            pip_requirements=_requirements(),
            registered_model_name=name,
        )
    mv = client.get_model_version(name, str(info.registered_model_version))
    for key, value in {"sha256": file_sha256(checkpoint), **(tags or {})}.items():
        client.set_model_version_tag(name, mv.version, key, value)
    for alias in (aliases,) if isinstance(aliases, str) else aliases:
        client.set_registered_model_alias(name, alias, mv.version)
    return str(mv.version)


def is_model_uri(text: str) -> bool:
    return text.startswith(MODEL_PREFIX)


def _models_cache() -> Path:
    return Path(os.environ.get("DLDRL_HOME", "~/.dldrl")).expanduser() / "models"


def cached_model_uri(path: str | Path) -> str | None:
    """The ``models:/NAME/VERSION`` that :func:`resolve_model` downloaded to ``path``;
    None for a file outside its cache. A run started from ``models:/NAME@ALIAS`` holds
    only the resolved path, and an alias moves: the version is what names its start."""
    try:
        rel = Path(path).resolve().relative_to(_models_cache().resolve())
    except ValueError:
        return None
    # <store key>/<name>/<version>/<the artifact's own folders>/<file>.pt
    if len(rel.parts) < 4 or not rel.parts[2].isdigit():
        return None
    return f"{MODEL_PREFIX}{rel.parts[1]}/{rel.parts[2]}"


def resolve_model(uri: str, tracking_uri: str | None = None) -> Path:
    """A local checkpoint path for ``uri``: a path as is, a ``models:/`` URI downloaded
    from the registry (cached under ``$DLDRL_HOME/models``).

    The file is checked against its version's ``sha256`` tag (which
    :func:`register_model` sets) on every call, a cache hit included: a cached file
    that does not match is downloaded once more, and a download that does not match
    is removed from the cache and refused.

    Raises:
        InputError: an unknown model or version, a version without a ``sha256``
            tag, or a file whose sha256 is not the tag's (naming the URI and both).
    """
    if not is_model_uri(uri):
        return Path(uri)
    from mlflow import MlflowClient

    from pipeline.tracking.mlflow_run import default_tracking_uri

    turi = tracking_uri or default_tracking_uri()
    client = MlflowClient(tracking_uri=turi, registry_uri=turi)
    name, version = _parse(uri, client, turi)
    mv = client.get_model_version(name, version)
    expected = str(dict(mv.tags or {}).get("sha256", ""))
    if not re.fullmatch(r"[0-9a-f]{64}", expected):
        raise InputError(
            f"{uri}: version {version} of {name!r} has no valid sha256 tag ({expected!r}), so "
            "its download cannot be checked; register the checkpoint again (dldrl register)"
        )
    # Keyed by the registry too: two stores may both have a version 1 of a name.
    store_key = hashlib.sha256(turi.encode()).hexdigest()[:12]
    dest = _models_cache() / store_key / _component(name, uri) / _component(version, uri)
    found = sorted(dest.rglob("*.pt")) if dest.exists() else []
    if found:
        digest = file_sha256(found[0])
        if digest == expected:
            return found[0]
        log.warning(
            "%s: the cached %s has sha256 %s, but the version's sha256 tag is %s; "
            "downloading it again",
            uri,
            found[0],
            digest,
            expected,
        )
        shutil.rmtree(dest)
    path = _download(uri, client, mv, dest, turi)
    digest = file_sha256(path)
    if digest != expected:
        shutil.rmtree(dest, ignore_errors=True)  # never left behind for a later cache hit
        raise InputError(
            f"{uri}: the registry's checkpoint for version {version} of {name!r} has sha256 "
            f"{digest}, but the version's sha256 tag is {expected}; refusing it (the "
            "artifact store does not hold the file that was registered)"
        )
    return path


def _component(text: str, uri: str) -> str:
    """``text`` as one folder name of the download cache, or InputError."""
    from storage.filesystem import StorageError, check_name

    try:
        return check_name(text, f"{uri}: model name or version")
    except StorageError as exc:
        raise InputError(str(exc)) from None


def _download(uri: str, client: Any, mv: Any, dest: Path, turi: str) -> Path:
    """Download version ``mv``'s checkpoint into ``dest``; its path."""
    from mlflow.artifacts import download_artifacts

    dest.mkdir(parents=True, exist_ok=True)
    os.environ.setdefault("MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR", "false")
    # Only the checkpoint: the model's bundled code is for mlflow.pyfunc.load_model.
    # MLflow 3 versions point at a logged model (source models:/m-<id>); the model's
    # own artifact location is what can be downloaded from.
    src = str(mv.source)
    model_id = getattr(mv, "model_id", None) or (
        src[len(MODEL_PREFIX) :] if src.startswith(MODEL_PREFIX + "m-") else None
    )
    source = str(client.get_logged_model(model_id).artifact_location) if model_id else src
    local = download_artifacts(
        artifact_uri=f"{source.rstrip('/')}/artifacts", dst_path=str(dest), tracking_uri=turi
    )
    found = sorted(Path(local).rglob("*.pt"))
    if not found:
        raise InputError(f"{uri}: version {mv.version} of {mv.name!r} holds no checkpoint")
    return found[0]


def _parse(uri: str, client: Any, turi: str) -> tuple[str, str]:
    rest = uri[len(MODEL_PREFIX) :]
    if "@" in rest:
        name, alias = rest.split("@", 1)
        try:
            return name, str(client.get_model_version_by_alias(name, alias).version)
        except Exception:
            raise InputError(_unknown(uri, client, turi)) from None
    if "/" in rest:
        name, version = rest.split("/", 1)
        try:
            client.get_model_version(name, version)
        except Exception:
            raise InputError(_unknown(uri, client, turi)) from None
        return name, version
    raise InputError(f"{uri}: use models:/<name>@<alias> or models:/<name>/<version>")


def versions_of_run(tracking_uri: str, name: str, mlflow_run_id: str) -> list[dict[str, Any]]:
    """The versions of ``name`` that MLflow run ``mlflow_run_id`` logged, oldest first,
    each with its tags (``[]`` when the name is not registered yet)."""
    from mlflow import MlflowClient

    client = MlflowClient(tracking_uri=tracking_uri, registry_uri=tracking_uri)
    found = client.search_model_versions(f"name='{name}' and run_id='{mlflow_run_id}'")
    rows = [{"name": name, "version": str(mv.version), "tags": dict(mv.tags)} for mv in found]
    return sorted(rows, key=lambda r: int(r["version"]))


def list_models(tracking_uri: str | None = None) -> list[dict[str, Any]]:
    """Every registered model version with its tags (``n_uavs``, ``n_tasks`` ...)."""
    from mlflow import MlflowClient

    from pipeline.tracking.mlflow_run import default_tracking_uri

    turi = tracking_uri or default_tracking_uri()
    client = MlflowClient(tracking_uri=turi, registry_uri=turi)
    out = []
    for rm in client.search_registered_models():
        aliases = dict(getattr(rm, "aliases", {}) or {})
        for mv in client.search_model_versions(f"name='{rm.name}'"):
            out.append(
                {
                    "name": rm.name,
                    "version": str(mv.version),
                    "aliases": sorted(a for a, v in aliases.items() if str(v) == str(mv.version)),
                    "tags": dict(mv.tags),
                }
            )
    return out


def describe_models(tracking_uri: str | None = None) -> str:
    """One entry per registered model: its aliased versions, or else its newest one.

    Not every version: a registry that a demo or a training loop has filled with
    dozens of versions would bury the one a user should pick.
    """
    rows = list_models(tracking_uri)
    if not rows:
        return "no models are registered"
    shown = []
    for name in dict.fromkeys(r["name"] for r in rows):
        versions = [r for r in rows if r["name"] == name]
        aliased = [r for r in versions if r["aliases"]]
        shown += aliased or [max(versions, key=lambda r: int(r["version"]))]
    rows = shown
    return "; ".join(
        f"models:/{r['name']}/{r['version']}"
        + (f" (@{', @'.join(r['aliases'])})" if r["aliases"] else "")
        + (f" V={r['tags']['n_uavs']}" if "n_uavs" in r["tags"] else "")
        for r in rows
    )


def _unknown(uri: str, client: Any, turi: str) -> str:
    return f"{uri} is not in the registry at {turi}; registered: {describe_models(turi)}"
