"""The durable progress record of a distributed ITS run, kept in the shard store.

``runs/<run_id>/progress.json`` is rewritten atomically (temp name, rename) after
every schedule step. It is the authority on resume: it names the step cursor, the
learner checkpoints that belong to that cursor, the upper policy's version, the
MLflow run, the learning curve so far, and the sha256 of the stored instance set
the run trains on, if any. A checkpoint written for a step whose
progress record never landed is simply not named, so a crash between the two
repeats that step instead of mixing two states.

The record is data, not paths to trust: whoever can write the store can write it,
and the coordinator loads the checkpoints it names and removes the ones it stops
naming. So every field is type-checked on load (:func:`check_fields`), the record
must carry the run id it is stored under, and a checkpoint is stored as its name
under the run directory, ``checkpoints/<layer>-<step:06d>.pt``: the path is rebuilt
from this run's directory and the step (:meth:`RunProgress.checkpoint`), and any
other value is refused with a :class:`StorageError` (:func:`checkpoint_step`).
"""

from __future__ import annotations

import json
import math
import posixpath
import re
from dataclasses import asdict, dataclass, field
from typing import Any

from models.input_limits import loads_json
from storage import filesystem as sfs
from storage.filesystem import StorageError, StoreRoot, resolve_root

PROGRESS_FILE = "progress.json"
FORMAT = "dldrl-its-progress"
FORMAT_VERSION = 1
#: The layers whose learner checkpoints a record names.
LAYERS = ("upper", "lower")
#: What ``status`` may say.
STATUSES = ("running", "finished")
_TRACKING_ID = re.compile(r"[A-Za-z0-9_-]{0,64}")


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
        """The record of ``d``, every field type-checked (:func:`check_fields`)."""
        if d.get("format") != FORMAT or d.get("format_version") != FORMAT_VERSION:
            raise StorageError(f"{where}: not a {FORMAT} v{FORMAT_VERSION} record")
        body = {k: v for k, v in d.items() if k not in ("format", "format_version")}
        try:
            progress = cls(**body)
        except TypeError as exc:
            raise StorageError(f"{where}: bad progress record: {exc}") from None
        check_fields(progress, where)
        return progress

    @staticmethod
    def checkpoint_name(layer: str, step: int) -> str:
        """What the record stores for a checkpoint (:func:`checkpoint_name`)."""
        return checkpoint_name(layer, step)

    def checkpoint(self, layer: str, run_directory: str) -> str:
        """The path of ``layer``'s learner checkpoint, rebuilt from ``run_directory``
        and the step the record names ("" when it names none); see :func:`checkpoint_step`.

        Raises:
            StorageError: the record's value is not one of this run's checkpoints.
        """
        step = checkpoint_step(self, layer, run_directory)
        return "" if step == 0 else checkpoint_path(run_directory, layer, step)


def checkpoint_name(layer: str, step: int) -> str:
    """``checkpoints/<layer>-<step:06d>.pt``: what a record stores for ``layer``'s
    learner checkpoint after the step that moves the cursor to ``step`` (relative to
    the run directory, so a store that moves keeps its run)."""
    if layer not in LAYERS or type(step) is not int or step < 1:
        raise ValueError(f"no checkpoint for layer {layer!r} at step {step!r}")
    return f"checkpoints/{layer}-{step:06d}.pt"


def checkpoint_path(run_directory: str, layer: str, step: int) -> str:
    """``<run dir>/checkpoints/<layer>-<step:06d>.pt``: where the coordinator saves it."""
    return posixpath.join(run_directory, checkpoint_name(layer, step))


def checkpoint_step(progress: RunProgress, layer: str, run_directory: str) -> int:
    """The step of the ``layer`` checkpoint that ``progress`` names (0: none).

    A record is data, not a path to trust. Its value must be exactly
    :func:`checkpoint_name` of ``layer`` and a step from 1 to the cursor, or (as
    records before this check stored it) exactly :func:`checkpoint_path` of this run's
    directory, ``layer`` and such a step. Anything else (another directory, ``..``,
    another layer's file, a step the run has not reached) is refused, so no caller
    loads or removes it: callers use the path rebuilt from the step.

    Raises:
        StorageError: naming the run, the field, its value and the form it must have.
    """
    value = progress.upper_checkpoint if layer == "upper" else progress.lower_checkpoint
    if value == "":
        return 0
    found = re.fullmatch(rf"{re.escape(layer)}-(\d{{6}})\.pt", posixpath.basename(value))
    step = int(found.group(1)) if found else 0
    if not (
        1 <= step <= progress.cursor
        and value in (checkpoint_name(layer, step), checkpoint_path(run_directory, layer, step))
    ):
        raise StorageError(
            f"run {progress.run_id!r}: progress field '{layer}_checkpoint' is {value!r}, not "
            f"checkpoints/{layer}-NNNNNN.pt of this run ({run_directory}) with NNNNNN a step "
            f"from 000001 to the cursor {progress.cursor:06d}; the record is refused, and no "
            "file is loaded or removed"
        )
    return step


def _bad(where: str, name: str, value: Any, want: str) -> StorageError:
    shown = repr(value)
    shown = shown if len(shown) <= 60 else shown[:57] + "..."
    return StorageError(f"{where}: progress field {name!r} must be {want}, got {shown}")


def _json_objects(value: Any) -> bool:
    return isinstance(value, list) and all(
        isinstance(v, dict) and all(isinstance(k, str) for k in v) for v in value
    )


def check_fields(progress: RunProgress, where: str) -> None:
    """Refuse a record whose fields do not have their types (and ranges).

    Raises:
        StorageError: naming the field, what it must be and what it is.
    """
    p = progress
    sfs.check_name(p.run_id, f"{where}: progress field 'run_id'")
    for name in ("cursor", "total_steps", "upper_version"):
        value = getattr(p, name)
        if type(value) is not int or value < 0:
            raise _bad(where, name, value, "an integer >= 0")
    for name in ("upper_checkpoint", "lower_checkpoint", "tracking_run_id", "status"):
        if not isinstance(getattr(p, name), str):
            raise _bad(where, name, getattr(p, name), "a string")
    if not _TRACKING_ID.fullmatch(p.tracking_run_id):
        raise _bad(where, "tracking_run_id", p.tracking_run_id, "an MLflow run id")
    if p.status not in STATUSES:
        raise _bad(where, "status", p.status, f"one of {', '.join(STATUSES)}")
    wall = p.wall_s
    if isinstance(wall, bool) or not isinstance(wall, int | float) or not math.isfinite(wall):
        raise _bad(where, "wall_s", wall, "a finite number")
    if wall < 0:
        raise _bad(where, "wall_s", wall, "a number >= 0")
    for name in ("config", "instance_set"):
        value = getattr(p, name)
        if not isinstance(value, dict) or not all(isinstance(k, str) for k in value):
            raise _bad(where, name, value, "a JSON object")
    for name in ("history", "registered"):
        if not _json_objects(getattr(p, name)):
            raise _bad(where, name, getattr(p, name), "a list of JSON objects")
    if not isinstance(p.datasets, list):
        raise _bad(where, "datasets", p.datasets, "a list of dataset ids")
    for i, ds in enumerate(p.datasets):
        sfs.check_name(ds, f"{where}: progress field 'datasets[{i}]'")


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
    """The run's record, or None when the store has no run of that id.

    Every field is type-checked, the record must be this run's, and the checkpoints
    it names must be this run's own (:func:`checkpoint_step`).

    Raises:
        StorageError: for a record that is not valid JSON or fails a check.
    """
    store = resolve_root(root)
    directory = run_dir(store, run_id)
    path = posixpath.join(directory, PROGRESS_FILE)
    if not sfs.exists(store.fs, path):
        return None
    raw = sfs.read_bytes(store.fs, path)
    try:
        d = loads_json(raw, path)  # refuses nesting before json recurses
    except ValueError as exc:  # InputError, or bytes that are not UTF-8
        raise StorageError(f"{path}: progress record is not valid JSON: {exc}") from None
    if not isinstance(d, dict):
        raise StorageError(f"{path}: progress record is not a JSON object")
    progress = RunProgress.from_json(d, path)
    if progress.run_id != run_id:
        raise StorageError(f"{path}: the record is run {progress.run_id!r}'s, not {run_id!r}'s")
    for layer in LAYERS:
        checkpoint_step(progress, layer, directory)
    return progress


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
