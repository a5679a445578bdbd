"""The durable progress record of a distributed ITS run, kept in the shard store.

``runs/<run_id>/progress.json`` is rewritten atomically (temp name, rename) after
every schedule step. It is the authority on resume: it names the step cursor, the
learner checkpoints that belong to that cursor, the upper policy's version, the
MLflow run, the learning curve so far, and the sha256 of the stored instance set
the run trains on, if any. A checkpoint written for a step whose
progress record never landed is simply not named, so a crash between the two
repeats that step instead of mixing two states.
"""

from __future__ import annotations

import json
import posixpath
from dataclasses import asdict, dataclass, field
from typing import Any

from storage import filesystem as sfs
from storage.filesystem import StorageError, StoreRoot, resolve_root

PROGRESS_FILE = "progress.json"
FORMAT = "dldrl-its-progress"
FORMAT_VERSION = 1


@dataclass(frozen=True)
class RunProgress:
    """Where one ITS run stands. ``cursor`` is the index of the next step to run."""

    run_id: str
    config: dict[str, Any]
    cursor: int = 0
    total_steps: int = 0
    upper_checkpoint: str = ""
    lower_checkpoint: str = ""
    upper_version: int = 0
    tracking_run_id: str = ""
    status: str = "running"
    wall_s: float = 0.0
    history: list[dict[str, Any]] = field(default_factory=list)
    #: Registered model versions, e.g. ``[{"name": ..., "version": "3", "step": 40}]``.
    registered: list[dict[str, Any]] = field(default_factory=list)
    #: Lower datasets whose manifest is written (complete), by dataset id.
    datasets: list[str] = field(default_factory=list)
    #: The stored instance set the run trains on (``[problem] instances``): its URI,
    #: size and sha256 (:func:`storage.instance_source.instance_set_record`), so a
    #: resume refuses a changed set; empty for the uniform generator.
    instance_set: dict[str, Any] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        return {"format": FORMAT, "format_version": FORMAT_VERSION, **asdict(self)}

    @classmethod
    def from_json(cls, d: dict[str, Any], where: str) -> RunProgress:
        if d.get("format") != FORMAT or d.get("format_version") != FORMAT_VERSION:
            raise StorageError(f"{where}: not a {FORMAT} v{FORMAT_VERSION} record")
        body = {k: v for k, v in d.items() if k not in ("format", "format_version")}
        try:
            return cls(**body)
        except TypeError as exc:
            raise StorageError(f"{where}: bad progress record: {exc}") from None


def run_dir(root: str | StoreRoot, run_id: str) -> str:
    store = resolve_root(root)
    return store.join("runs", sfs.check_name(run_id, "run id"))


def run_model_path(root: str | StoreRoot, run_id: str) -> str:
    """Where a finished run exports its solver checkpoint (``dldrl solve --model``)."""
    return posixpath.join(run_dir(root, run_id), "model.pt")


def run_best_val_path(root: str | StoreRoot, run_id: str) -> str:
    """Where a run exports the pair with its best greedy validation so far."""
    return posixpath.join(run_dir(root, run_id), "model-best-val.pt")


def run_data_root(root: str | StoreRoot, run_id: str) -> str:
    """Where run ``run_id`` keeps its lower-layer datasets: ``<store>/runs/<RUN>/data``.

    A URI or path (not a bare in-filesystem path), so workers in other processes
    resolve it as they resolve the store. Datasets live inside their run: two runs
    in one store must never see each other's shards (a dataset is reused on resume
    when its plan matches, and another run's epoch 4 may well match).
    """
    store = resolve_root(root)
    sfs.check_name(run_id, "run id")
    if "://" not in store.uri:
        return store.join("runs", run_id, "data")  # an absolute local path
    return f"{store.uri.rstrip('/')}/runs/{run_id}/data"


def save_progress(root: str | StoreRoot, progress: RunProgress) -> None:
    store = resolve_root(root)
    path = posixpath.join(run_dir(store, progress.run_id), PROGRESS_FILE)
    store.fs.create_dir(posixpath.dirname(path), recursive=True)
    data = json.dumps(progress.to_json(), indent=1, sort_keys=True).encode("utf-8")
    sfs.atomic_write_bytes(store.fs, path, data)


def load_progress(root: str | StoreRoot, run_id: str) -> RunProgress | None:
    """The run's record, or None when the store has no run of that id."""
    store = resolve_root(root)
    path = posixpath.join(run_dir(store, run_id), PROGRESS_FILE)
    if not sfs.exists(store.fs, path):
        return None
    raw = sfs.read_bytes(store.fs, path)
    try:
        d = json.loads(raw)
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise StorageError(f"{path}: progress record is not valid JSON: {exc}") from None
    if not isinstance(d, dict):
        raise StorageError(f"{path}: progress record is not a JSON object")
    return RunProgress.from_json(d, path)


def list_runs(root: str | StoreRoot) -> list[str]:
    """Run ids that have a progress record in the store."""
    import pyarrow.fs as pafs

    store = resolve_root(root)
    base = store.join("runs")
    if not sfs.exists(store.fs, base):
        return []
    infos = store.fs.get_file_info(pafs.FileSelector(base, allow_not_found=True))
    return sorted(
        posixpath.basename(i.path)
        for i in infos
        if i.type == pafs.FileType.Directory
        and sfs.exists(store.fs, posixpath.join(i.path, PROGRESS_FILE))
    )
