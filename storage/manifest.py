"""Datasets of shards with per-shard sidecars and a manifest written last.

A dataset is a directory ``<root>/<dataset_id>/`` holding::

    dataset.json                 what is planned: kind, shard count, created time
    shard-00000.parquet          one shard (a file, or a directory for Zarr shards)
    shard-00000.parquet.json     its sidecar: rows, sha256, size, seed, policy, worker
    ...
    manifest.json                written LAST, by finalize(): every shard's record

The protocol, and why each step is ordered as it is:

1. A writer writes shard ``i`` under a temporary name, computes its sha256 and size,
   renames it to ``shard-0000i.<ext>`` and only then writes the sidecar (itself
   atomically). A shard without a sidecar is therefore never counted as done: a
   writer killed before the rename leaves only a hidden temp file, one killed
   between rename and sidecar leaves a shard that ``DatasetWriter.missing_shards``
   still lists, so a restarted writer produces it again.
2. Shard names are a function of the index, so two writers that own disjoint index
   sets never collide, a re-run replaces rather than duplicates, and "exactly the
   planned shards" reduces to "every index in ``range(planned_shards)`` has a
   verified sidecar".
3. ``DatasetWriter.finalize`` re-hashes every shard against its sidecar and then
   writes ``manifest.json`` with ``complete: true``. A dataset is complete only when
   its manifest says so; ``DatasetReader`` refuses anything else.
4. Readers check each shard's size and sha256 against the manifest before decoding
   it, and the formats add their own checks (Parquet page CRCs, Zarr crc32c), so a
   flipped byte or a truncated file raises :class:`ShardCorruptError` instead of
   being read. ``DatasetReader.verify`` lists such shards and
   ``DatasetWriter.invalidate`` turns them back into missing shards to regenerate.

The shard format (Parquet subsets, Zarr instance sets) is a :class:`ShardFormat`;
see :mod:`storage.subset_store` and :mod:`storage.instance_store`. This module
holds the records and their checks; :mod:`storage.datasets` the writer and the
reader that follow the protocol.

Concurrency: each shard index must have one writer at a time (the coordinator
assigns each shard to exactly one worker). If two writers do race on one index,
the sidecar may describe the other writer's file; finalize and the reader then see a
sha256 mismatch, never silently wrong data.
"""

from __future__ import annotations

import json
import logging
import os
import posixpath
import re
import socket
from abc import ABC, abstractmethod
from collections.abc import Mapping
from dataclasses import dataclass
from datetime import UTC, datetime
from typing import Any, ClassVar, Generic, TypeVar

import pyarrow.fs as pafs

from models.input_limits import loads_json
from storage import filesystem as sfs
from storage.filesystem import StorageError, StoreRoot, resolve_root

__all__ = [
    "DATASET_FILE",
    "FORMAT_VERSION",
    "MANIFEST_FILE",
    "CorruptShard",
    "DatasetIncompleteError",
    "DatasetInfo",
    "Manifest",
    "ShardCorruptError",
    "ShardFormat",
    "ShardRecord",
    "load_manifest",
    "shard_name",
]

log = logging.getLogger(__name__)

T = TypeVar("T")

FORMAT_VERSION = 1
DATASET_FILE = "dataset.json"
MANIFEST_FILE = "manifest.json"
SIDECAR_SUFFIX = ".json"
_MANIFEST_FORMAT = "dldrl-dataset"
SIDECAR_FORMAT = "dldrl-shard"


class DatasetIncompleteError(StorageError):
    """The dataset has no manifest, or its manifest does not say ``complete``."""


class ShardCorruptError(StorageError):
    """A shard does not match its record (missing, size, sha256) or fails to decode.

    Attributes name the dataset, the shard index and file, and what mismatched.
    """

    def __init__(self, dataset_id: str, index: int, file: str, reason: str) -> None:
        super().__init__(f"dataset {dataset_id!r}: shard {index} ({file}) is corrupt: {reason}")
        self.dataset_id = dataset_id
        self.index = index
        self.file = file
        self.reason = reason

    def __reduce__(self) -> tuple[Any, ...]:
        # The default would call cls(message) and fail: exceptions cross Ray's
        # process boundary by pickle.
        return (type(self), (self.dataset_id, self.index, self.file, self.reason))


class ShardFormat(ABC, Generic[T]):
    """How one kind of shard is written and read.

    Subclasses set ``kind`` (recorded in the manifest, so a Parquet dataset is never
    opened as a Zarr one) and ``suffix`` (the shard file name's extension).
    Instances must be stateless so that they pickle and can be module constants.
    """

    kind: ClassVar[str]
    suffix: ClassVar[str]

    @abstractmethod
    def write(self, fs: pafs.FileSystem, path: str, data: T) -> int:
        """Write ``data`` as a new file or directory at ``path``; return its row count."""

    @abstractmethod
    def read(self, fs: pafs.FileSystem, path: str) -> T:
        """Read the shard at ``path``; raise StorageError if it fails its own checks."""


def shard_name(index: int, suffix: str) -> str:
    """``shard-00003.parquet``: deterministic, and sorted names are index order."""
    return f"shard-{index:05d}{suffix}"


def now_iso() -> str:
    return datetime.now(UTC).isoformat(timespec="seconds")


def default_worker_id() -> str:
    return f"{socket.gethostname()}:{os.getpid()}"


# --- records -------------------------------------------------------------------


def _field(d: Mapping[str, Any], key: str, types: type | tuple[type, ...], where: str) -> Any:
    """``d[key]`` if present with one of ``types`` (bool is not an int here)."""
    if key not in d:
        raise StorageError(f"{where}: missing field {key!r}")
    v = d[key]
    ok = isinstance(v, types) and not (isinstance(v, bool) and bool not in _as_tuple(types))
    if not ok:
        raise StorageError(f"{where}: field {key!r} has the wrong type ({type(v).__name__})")
    return v


def _as_tuple(types: type | tuple[type, ...]) -> tuple[type, ...]:
    return types if isinstance(types, tuple) else (types,)


def _count(d: Mapping[str, Any], key: str, where: str, low: int = 0) -> int:
    """``d[key]``, an int >= ``low``."""
    v: int = _field(d, key, int, where)
    if v < low:
        raise StorageError(f"{where}: field {key!r} must be >= {low}, got {v}")
    return v


_SHA256 = re.compile(r"[0-9a-f]{64}")
_SUFFIX = re.compile(r"\.[A-Za-z0-9]+")


def _shard_file(d: Mapping[str, Any], index: int, suffix: str | None, where: str) -> str:
    """``d["file"]``, which must be ``shard_name(index, suffix)`` (any plain extension
    when ``suffix`` is None): it is joined into paths, so it is never trusted as one."""
    file: str = _field(d, "file", str, where)
    stem = shard_name(index, "")
    ok = (
        file == shard_name(index, suffix)
        if suffix is not None
        else (file.startswith(stem) and _SUFFIX.fullmatch(file[len(stem) :]) is not None)
    )
    if not ok:
        want = shard_name(index, suffix if suffix is not None else ".<ext>")
        raise StorageError(f"{where}: field 'file' is {file!r}, not shard {index}'s {want!r}")
    return file


@dataclass(frozen=True)
class ShardRecord:
    """What is known about one written shard.

    Attributes:
        index: position in the dataset, ``0 <= index < planned_shards``.
        file: the shard's name inside the dataset directory.
        rows: rows (subsets, or instances) in the shard.
        sha256: hex digest of the file (of the sorted listing, for a directory).
        size_bytes: its size (the total, for a directory).
        seed: the generator seed of the instances behind the shard, if any.
        instance_range: ``(start, stop)`` of the instance indices of ``seed`` the
            shard covers. Instance ``i`` of seed ``s`` depends only on ``(s, i)``
            (see :mod:`models.problem.generate`), so this pins the inputs exactly.
        policy_version: the upper-policy version that produced it (None for data that
            no policy produced, such as instance sets).
        worker_id: who wrote it.
        written_at: ISO-8601 UTC time of the write.
    """

    index: int
    file: str
    rows: int
    sha256: str
    size_bytes: int
    seed: int | None
    instance_range: tuple[int, int] | None
    policy_version: int | None
    worker_id: str
    written_at: str

    def to_json(self) -> dict[str, Any]:
        return {
            "index": self.index,
            "file": self.file,
            "rows": self.rows,
            "sha256": self.sha256,
            "size_bytes": self.size_bytes,
            "seed": self.seed,
            "instance_range": list(self.instance_range) if self.instance_range else None,
            "policy_version": self.policy_version,
            "worker_id": self.worker_id,
            "written_at": self.written_at,
        }

    @classmethod
    def from_json(cls, d: Mapping[str, Any], where: str, suffix: str | None = None) -> ShardRecord:
        """The record of ``d``, every field type-checked; ``file`` must be
        ``shard_name(index, suffix)`` (see :func:`_shard_file`)."""
        rng = _field(d, "instance_range", (list, type(None)), where)
        if rng is not None and (
            len(rng) != 2 or not all(type(x) is int for x in rng) or not 0 <= rng[0] <= rng[1]
        ):
            raise StorageError(f"{where}: instance_range must be [start, stop], 0 <= start <= stop")
        index = _count(d, "index", where)
        sha256 = _field(d, "sha256", str, where)
        if not _SHA256.fullmatch(sha256):
            raise StorageError(f"{where}: field 'sha256' must be 64 lowercase hex digits")
        version = _field(d, "policy_version", (int, type(None)), where)
        if version is not None and version < 0:
            raise StorageError(f"{where}: field 'policy_version' must be >= 0, got {version}")
        return cls(
            index=index,
            file=_shard_file(d, index, suffix, where),
            rows=_count(d, "rows", where),
            sha256=sha256,
            size_bytes=_count(d, "size_bytes", where),
            seed=_field(d, "seed", (int, type(None)), where),
            instance_range=(rng[0], rng[1]) if rng is not None else None,
            policy_version=version,
            worker_id=_field(d, "worker_id", str, where),
            written_at=_field(d, "written_at", str, where),
        )


@dataclass(frozen=True)
class DatasetInfo:
    """The plan of a dataset, fixed when its first writer opens it.

    Attributes:
        dataset_id: the directory name under the store root.
        kind: the :class:`ShardFormat` kind (``subsets``, ``instances``).
        planned_shards: how many shards make the dataset complete.
        created_at: ISO-8601 UTC time the dataset was first opened for writing.
        format_version: :data:`FORMAT_VERSION` of the layout.
    """

    dataset_id: str
    kind: str
    planned_shards: int
    created_at: str
    format_version: int = FORMAT_VERSION

    def to_json(self) -> dict[str, Any]:
        return {
            "format": _MANIFEST_FORMAT,
            "format_version": self.format_version,
            "dataset_id": self.dataset_id,
            "kind": self.kind,
            "planned_shards": self.planned_shards,
            "created_at": self.created_at,
        }

    @classmethod
    def from_json(cls, d: Mapping[str, Any], where: str) -> DatasetInfo:
        if d.get("format") != _MANIFEST_FORMAT:
            raise StorageError(f"{where}: not a {_MANIFEST_FORMAT} file")
        version = _field(d, "format_version", int, where)
        if version != FORMAT_VERSION:
            raise StorageError(
                f"{where}: format_version {version} is not supported (expected {FORMAT_VERSION})"
            )
        return cls(
            dataset_id=sfs.check_name(_field(d, "dataset_id", str, where), f"{where}: dataset_id"),
            kind=_field(d, "kind", str, where),
            planned_shards=_count(d, "planned_shards", where, low=1),
            created_at=_field(d, "created_at", str, where),
            format_version=version,
        )


@dataclass(frozen=True)
class Manifest:
    """A dataset's manifest: its plan, every shard's record, and whether it is complete.

    ``shards`` is in index order and, when ``complete``, holds exactly the indices
    ``0 .. planned_shards - 1``.
    """

    info: DatasetInfo
    shards: tuple[ShardRecord, ...]
    complete: bool
    finalized_at: str | None

    @property
    def total_rows(self) -> int:
        return sum(s.rows for s in self.shards)

    def to_json(self) -> dict[str, Any]:
        return {
            **self.info.to_json(),
            "complete": self.complete,
            "finalized_at": self.finalized_at,
            "total_rows": self.total_rows,
            "shards": [s.to_json() for s in self.shards],
        }

    @classmethod
    def from_json(cls, d: Mapping[str, Any], where: str, suffix: str | None = None) -> Manifest:
        """The manifest of ``d``, every field type-checked; each shard's ``file`` must
        be its ``shard_name(index, suffix)``."""
        info = DatasetInfo.from_json(d, where)
        raw = _field(d, "shards", list, where)
        shards = tuple(
            ShardRecord.from_json(s, f"{where} shard {k}", suffix)
            if isinstance(s, dict)
            else _bad(where)
            for k, s in enumerate(raw)
        )
        indices = [s.index for s in shards]
        if indices != sorted(set(indices)) or any(i >= info.planned_shards for i in indices):
            raise StorageError(
                f"{where}: shards must be listed once each, in index order, below "
                f"planned_shards = {info.planned_shards}; it lists {indices}"
            )
        if "total_rows" in d and _field(d, "total_rows", int, where) != sum(s.rows for s in shards):
            raise StorageError(f"{where}: field 'total_rows' is not the sum of the shards' rows")
        complete = _field(d, "complete", bool, where)
        if complete:
            indices = [s.index for s in shards]
            if indices != list(range(info.planned_shards)):
                raise StorageError(
                    f"{where}: a complete manifest must list shards 0..{info.planned_shards - 1} "
                    f"once each, in order; it lists {indices}"
                )
        return cls(
            info=info,
            shards=shards,
            complete=complete,
            finalized_at=_field(d, "finalized_at", (str, type(None)), where),
        )


def _bad(where: str) -> ShardRecord:
    raise StorageError(f"{where}: every shard entry must be an object")


@dataclass(frozen=True)
class CorruptShard:
    """One shard that failed verification, and why (for regeneration or a report)."""

    index: int
    file: str
    reason: str


def dumps_json(obj: Mapping[str, Any]) -> bytes:
    return (json.dumps(obj, indent=1, sort_keys=True) + "\n").encode()


def load_json(fs: pafs.FileSystem, path: str) -> dict[str, Any] | None:
    """The JSON object at ``path``; None if the file does not exist."""
    # Check first: not every pyarrow filesystem raises FileNotFoundError itself.
    if not sfs.exists(fs, path):
        return None
    try:
        raw = sfs.read_bytes(fs, path)
    except FileNotFoundError:  # removed since the check (invalidate, or a rewrite)
        return None
    try:
        obj = loads_json(raw, path)  # refuses nesting before json recurses
    except ValueError as exc:
        raise StorageError(f"{path}: not valid JSON ({exc})") from None
    if not isinstance(obj, dict):
        raise StorageError(f"{path}: expected a JSON object")
    return obj


def load_manifest(
    root: str | os.PathLike[str] | StoreRoot, dataset_id: str, suffix: str | None = None
) -> Manifest | None:
    """The manifest of a dataset, or None if it has none yet (complete or not).

    ``suffix``: the shard format's, which every record's ``file`` must end with.

    Raises:
        StorageError: a field fails its check, or the manifest is another dataset's.
    """
    r = resolve_root(root)
    path = r.join(sfs.check_name(dataset_id, "dataset id"), MANIFEST_FILE)
    d = load_json(r.fs, path)
    if d is None:
        return None
    m = Manifest.from_json(d, path, suffix)
    if m.info.dataset_id != dataset_id:
        raise StorageError(f"{path}: the manifest is dataset {m.info.dataset_id!r}'s")
    return m


def check_shard(fs: pafs.FileSystem, path: str, rec: ShardRecord) -> str | None:
    """Why the shard at ``path`` does not match ``rec``, or None if it does.

    Size first: it is free and names the usual failure (a truncated copy) exactly.
    """
    info = fs.get_file_info(path)
    if info.type == pafs.FileType.NotFound:
        return "the shard is missing"
    if info.type == pafs.FileType.File and info.size != rec.size_bytes:
        return f"size is {info.size} bytes, its record says {rec.size_bytes}"
    digest, size = sfs.digest_path(fs, path)
    if size != rec.size_bytes:
        return f"size is {size} bytes, its record says {rec.size_bytes}"
    if digest != rec.sha256:
        return f"sha256 is {digest}, its record says {rec.sha256}"
    return None


def read_sidecar(
    fs: pafs.FileSystem, path: str, dataset_id: str, fmt: ShardFormat[Any], index: int
) -> ShardRecord | None:
    """The record in shard ``index``'s sidecar; None if missing or not this shard's."""
    name = shard_name(index, fmt.suffix)
    side = posixpath.join(path, name + SIDECAR_SUFFIX)
    try:
        d = load_json(fs, side)
        if d is None:
            return None
        rec = ShardRecord.from_json(d, side, fmt.suffix)
    except StorageError as exc:
        # Sidecars are written atomically, so this is outside damage; treat the
        # shard as missing so that it is regenerated.
        log.warning("ignoring unreadable sidecar: %s", exc)
        return None
    expected = (SIDECAR_FORMAT, dataset_id, fmt.kind, index, name)
    found = (d.get("format"), d.get("dataset_id"), d.get("kind"), rec.index, rec.file)
    if found != expected:
        log.warning("ignoring sidecar %s: it describes %s, not %s", side, found, expected)
        return None
    return rec


def completed_shards(
    fs: pafs.FileSystem,
    path: str,
    dataset_id: str,
    fmt: ShardFormat[Any],
    planned: int,
    verify: bool,
) -> list[ShardRecord]:
    out = []
    for i in range(planned):
        rec = read_sidecar(fs, path, dataset_id, fmt, i)
        if rec is None:
            continue
        shard = posixpath.join(path, rec.file)
        if verify:
            ok = check_shard(fs, shard, rec) is None
        else:
            info = fs.get_file_info(shard)
            ok = info.type == pafs.FileType.Directory or (
                info.type == pafs.FileType.File and info.size == rec.size_bytes
            )
        if ok:
            out.append(rec)
    return out


# --- writing -------------------------------------------------------------------
