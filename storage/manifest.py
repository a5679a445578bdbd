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
   between rename and sidecar leaves a shard that :meth:`DatasetWriter.missing_shards`
   still lists, so a restarted writer produces it again.
2. Shard names are a function of the index, so two writers that own disjoint index
   sets never collide, a re-run replaces rather than duplicates, and "exactly the
   planned shards" reduces to "every index in ``range(planned_shards)`` has a
   verified sidecar".
3. :meth:`DatasetWriter.finalize` re-hashes every shard against its sidecar and then
   writes ``manifest.json`` with ``complete: true``. A dataset is complete only when
   its manifest says so; :class:`DatasetReader` refuses anything else.
4. Readers check each shard's size and sha256 against the manifest before decoding
   it, and the formats add their own checks (Parquet page CRCs, Zarr crc32c), so a
   flipped byte or a truncated file raises :class:`ShardCorruptError` instead of
   being read. :meth:`DatasetReader.verify` lists such shards and
   :meth:`DatasetWriter.invalidate` turns them back into missing shards to regenerate.

The shard format (Parquet subsets, Zarr instance sets) is a :class:`ShardFormat`;
see :mod:`storage.subset_store` and :mod:`storage.instance_store`.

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
import socket
from abc import ABC, abstractmethod
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass
from datetime import UTC, datetime
from typing import Any, ClassVar, Generic, TypeVar

import pyarrow.fs as pafs

from storage import filesystem as sfs
from storage.filesystem import StorageError, StoreRoot, resolve_root

__all__ = [
    "DATASET_FILE",
    "FORMAT_VERSION",
    "MANIFEST_FILE",
    "CorruptShard",
    "DatasetIncompleteError",
    "DatasetInfo",
    "DatasetReader",
    "DatasetWriter",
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
_SIDECAR_FORMAT = "dldrl-shard"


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


def _now() -> str:
    return datetime.now(UTC).isoformat(timespec="seconds")


def _default_worker_id() -> str:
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
    def from_json(cls, d: Mapping[str, Any], where: str) -> ShardRecord:
        rng = _field(d, "instance_range", (list, type(None)), where)
        if rng is not None and (len(rng) != 2 or not all(type(x) is int for x in rng)):
            raise StorageError(f"{where}: instance_range must be [start, stop]")
        return cls(
            index=_field(d, "index", int, where),
            file=_field(d, "file", str, where),
            rows=_field(d, "rows", int, where),
            sha256=_field(d, "sha256", str, where),
            size_bytes=_field(d, "size_bytes", int, where),
            seed=_field(d, "seed", (int, type(None)), where),
            instance_range=(rng[0], rng[1]) if rng is not None else None,
            policy_version=_field(d, "policy_version", (int, type(None)), where),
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
            dataset_id=_field(d, "dataset_id", str, where),
            kind=_field(d, "kind", str, where),
            planned_shards=_field(d, "planned_shards", int, where),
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
    def from_json(cls, d: Mapping[str, Any], where: str) -> Manifest:
        info = DatasetInfo.from_json(d, where)
        raw = _field(d, "shards", list, where)
        shards = tuple(
            ShardRecord.from_json(s, f"{where} shard {k}") if isinstance(s, dict) else _bad(where)
            for k, s in enumerate(raw)
        )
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


def _dumps(obj: Mapping[str, Any]) -> bytes:
    return (json.dumps(obj, indent=1, sort_keys=True) + "\n").encode()


def _load_json(fs: pafs.FileSystem, path: str) -> dict[str, Any] | None:
    """The JSON object at ``path``; None if the file does not exist."""
    # Check first: not every pyarrow filesystem raises FileNotFoundError itself.
    if not sfs.exists(fs, path):
        return None
    try:
        raw = sfs.read_bytes(fs, path)
    except FileNotFoundError:  # removed since the check (invalidate, or a rewrite)
        return None
    try:
        obj = json.loads(raw)
    except ValueError as exc:
        raise StorageError(f"{path}: not valid JSON ({exc})") from None
    if not isinstance(obj, dict):
        raise StorageError(f"{path}: expected a JSON object")
    return obj


def load_manifest(root: str | os.PathLike[str] | StoreRoot, dataset_id: str) -> Manifest | None:
    """The manifest of a dataset, or None if it has none yet (complete or not)."""
    r = resolve_root(root)
    path = r.join(sfs.check_name(dataset_id, "dataset id"), MANIFEST_FILE)
    d = _load_json(r.fs, path)
    return None if d is None else Manifest.from_json(d, path)


def _check_shard(fs: pafs.FileSystem, path: str, rec: ShardRecord) -> str | None:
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


def _read_sidecar(
    fs: pafs.FileSystem, path: str, dataset_id: str, fmt: ShardFormat[Any], index: int
) -> ShardRecord | None:
    """The record in shard ``index``'s sidecar; None if missing or not this shard's."""
    name = shard_name(index, fmt.suffix)
    side = posixpath.join(path, name + SIDECAR_SUFFIX)
    try:
        d = _load_json(fs, side)
        if d is None:
            return None
        rec = ShardRecord.from_json(d, side)
    except StorageError as exc:
        # Sidecars are written atomically, so this is outside damage; treat the
        # shard as missing so that it is regenerated.
        log.warning("ignoring unreadable sidecar: %s", exc)
        return None
    expected = (_SIDECAR_FORMAT, dataset_id, fmt.kind, index, name)
    found = (d.get("format"), d.get("dataset_id"), d.get("kind"), rec.index, rec.file)
    if found != expected:
        log.warning("ignoring sidecar %s: it describes %s, not %s", side, found, expected)
        return None
    return rec


def _completed_shards(
    fs: pafs.FileSystem,
    path: str,
    dataset_id: str,
    fmt: ShardFormat[Any],
    planned: int,
    verify: bool,
) -> list[ShardRecord]:
    out = []
    for i in range(planned):
        rec = _read_sidecar(fs, path, dataset_id, fmt, i)
        if rec is None:
            continue
        shard = posixpath.join(path, rec.file)
        if verify:
            ok = _check_shard(fs, shard, rec) is None
        else:
            info = fs.get_file_info(shard)
            ok = info.type == pafs.FileType.Directory or (
                info.type == pafs.FileType.File and info.size == rec.size_bytes
            )
        if ok:
            out.append(rec)
    return out


# --- writing -------------------------------------------------------------------


class DatasetWriter(Generic[T]):
    """Writes the shards of one dataset; any number of writers may share a dataset.

    Each writer opens the same ``(root, dataset_id, fmt, planned_shards)``; the
    first creates ``dataset.json`` and the others check that they agree with it.
    A restarted writer asks :meth:`missing_shards` and writes only those.

    Args:
        root: store root (local path or filesystem URI).
        dataset_id: the dataset's directory name.
        fmt: the shard format.
        planned_shards: how many shards make the dataset complete (>= 1).
        worker_id: recorded in each shard's record; default ``host:pid``.
    """

    def __init__(
        self,
        root: str | os.PathLike[str] | StoreRoot,
        dataset_id: str,
        fmt: ShardFormat[T],
        planned_shards: int,
        *,
        worker_id: str | None = None,
    ) -> None:
        if type(planned_shards) is not int or planned_shards < 1:
            raise ValueError(f"planned_shards must be an int >= 1, got {planned_shards!r}")
        self.root = resolve_root(root)
        self.dataset_id = sfs.check_name(dataset_id, "dataset id")
        self.fmt = fmt
        self.worker_id = worker_id if worker_id is not None else _default_worker_id()
        self.path = self.root.join(dataset_id)
        fs = self.root.fs
        fs.create_dir(self.path, recursive=True)
        info_path = posixpath.join(self.path, DATASET_FILE)
        existing = _load_json(fs, info_path)
        if existing is None:
            new = DatasetInfo(dataset_id, fmt.kind, planned_shards, _now())
            sfs.atomic_write_bytes(fs, info_path, _dumps(new.to_json()))
            # Re-read: a concurrent first writer may have won the rename.
            existing = _load_json(fs, info_path)
            if existing is None:
                raise StorageError(f"{info_path}: vanished right after it was written")
        info = DatasetInfo.from_json(existing, info_path)
        if (info.dataset_id, info.kind, info.planned_shards) != (
            dataset_id,
            fmt.kind,
            planned_shards,
        ):
            raise StorageError(
                f"dataset {dataset_id!r} at {self.path} was planned as kind {info.kind!r} with "
                f"{info.planned_shards} shards (id {info.dataset_id!r}); this writer asks for "
                f"kind {fmt.kind!r} with {planned_shards}"
            )
        self.info = info

    @property
    def planned_shards(self) -> int:
        return self.info.planned_shards

    def shard_path(self, index: int) -> str:
        return posixpath.join(self.path, shard_name(index, self.fmt.suffix))

    def _sidecar_path(self, index: int) -> str:
        return self.shard_path(index) + SIDECAR_SUFFIX

    def _check_index(self, index: int) -> None:
        if type(index) is not int or not 0 <= index < self.planned_shards:
            raise ValueError(
                f"dataset {self.dataset_id!r}: shard index {index!r} is outside "
                f"0..{self.planned_shards - 1}"
            )

    def is_complete(self) -> bool:
        """True once a manifest marks the dataset complete."""
        m = load_manifest(self.root, self.dataset_id)
        return m is not None and m.complete

    def write_shard(
        self,
        index: int,
        data: T,
        *,
        seed: int | None = None,
        instance_range: tuple[int, int] | None = None,
        policy_version: int | None = None,
    ) -> ShardRecord:
        """Write shard ``index`` (temp name, rename) and then its sidecar.

        Rewriting a shard that is already done replaces it; the shard counts as
        missing while that happens.

        Raises:
            ValueError: ``index`` is out of range.
            StorageError: the dataset is already complete (call :meth:`invalidate`
                first, so the manifest stops vouching for the old shard).
        """
        self._check_index(index)
        if self.is_complete():
            raise StorageError(
                f"dataset {self.dataset_id!r} is complete; invalidate shard {index} "
                "before rewriting it"
            )
        fs = self.root.fs
        final = self.shard_path(index)
        # Drop the old sidecar first: from here until the new sidecar exists the
        # shard must not be counted as done, since its file is being replaced.
        sfs.remove(fs, self._sidecar_path(index))
        tmp = sfs.temp_path(final)
        try:
            rows = self.fmt.write(fs, tmp, data)
            # Hash the temp copy: the same bytes are renamed, and the sidecar must
            # describe what this writer wrote, not what another one may rename later.
            digest, size = sfs.digest_path(fs, tmp)
            sfs.move_into_place(fs, tmp, final)
        except BaseException:
            sfs.remove(fs, tmp)
            raise
        rec = ShardRecord(
            index=index,
            file=shard_name(index, self.fmt.suffix),
            rows=rows,
            sha256=digest,
            size_bytes=size,
            seed=seed,
            instance_range=instance_range,
            policy_version=policy_version,
            worker_id=self.worker_id,
            written_at=_now(),
        )
        side = {
            "format": _SIDECAR_FORMAT,
            "format_version": FORMAT_VERSION,
            "dataset_id": self.dataset_id,
            "kind": self.fmt.kind,
            **rec.to_json(),
        }
        sfs.atomic_write_bytes(fs, self._sidecar_path(index), _dumps(side))
        return rec

    def _sidecar(self, index: int) -> ShardRecord | None:
        return _read_sidecar(self.root.fs, self.path, self.dataset_id, self.fmt, index)

    def completed_shards(self, *, verify: bool = False) -> list[ShardRecord]:
        """Records of the shards that are done, in index order.

        A shard is done when its sidecar exists and its file is there with the
        recorded size (a file) or at all (a directory). ``verify=True`` also
        re-hashes each one. Readers can stream these before the manifest exists
        (or use ``DatasetReader(..., allow_incomplete=True)``).
        """
        return _completed_shards(
            self.root.fs, self.path, self.dataset_id, self.fmt, self.planned_shards, verify
        )

    def missing_shards(self, *, verify: bool = False) -> list[int]:
        """Indices that still need writing (no sidecar, or a shard that fails the check)."""
        done = {r.index for r in self.completed_shards(verify=verify)}
        return [i for i in range(self.planned_shards) if i not in done]

    def invalidate(self, indices: Iterable[int]) -> None:
        """Turn shards back into missing ones, for example after :meth:`DatasetReader.verify`.

        A complete manifest is first rewritten as incomplete, so no reader trusts
        the dataset while its shards are regenerated; call :meth:`finalize` again after.
        """
        idx = sorted(set(indices))
        for i in idx:
            self._check_index(i)
        if not idx:
            return
        fs = self.root.fs
        m = load_manifest(self.root, self.dataset_id)
        if m is not None and m.complete:
            keep = tuple(s for s in m.shards if s.index not in idx)
            demoted = Manifest(m.info, keep, complete=False, finalized_at=None)
            sfs.atomic_write_bytes(
                fs, posixpath.join(self.path, MANIFEST_FILE), _dumps(demoted.to_json())
            )
        for i in idx:
            sfs.remove(fs, self._sidecar_path(i))
            sfs.remove(fs, self.shard_path(i))

    def finalize(self) -> Manifest:
        """Verify every planned shard against its sidecar, then write the manifest.

        Raises:
            DatasetIncompleteError: some planned shards have no sidecar yet.
            ShardCorruptError: a shard does not match its sidecar (the first one;
                the message counts the others).
        """
        fs = self.root.fs
        records: list[ShardRecord] = []
        missing: list[int] = []
        corrupt: list[CorruptShard] = []
        for i in range(self.planned_shards):
            rec = self._sidecar(i)
            if rec is None:
                missing.append(i)
                continue
            why = _check_shard(fs, self.shard_path(i), rec)
            if why is not None:
                corrupt.append(CorruptShard(i, rec.file, why))
            records.append(rec)
        if missing:
            raise DatasetIncompleteError(
                f"dataset {self.dataset_id!r} cannot be finalized: shards {missing} of "
                f"{self.planned_shards} are not written yet"
            )
        if corrupt:
            first = corrupt[0]
            more = f" (and {len(corrupt) - 1} more shards)" if len(corrupt) > 1 else ""
            raise ShardCorruptError(self.dataset_id, first.index, first.file, first.reason + more)
        m = Manifest(self.info, tuple(records), complete=True, finalized_at=_now())
        sfs.atomic_write_bytes(fs, posixpath.join(self.path, MANIFEST_FILE), _dumps(m.to_json()))
        return m


# --- reading -------------------------------------------------------------------


class DatasetReader(Generic[T]):
    """Reads a complete dataset, verifying each shard before decoding it.

    Args:
        root: store root (local path or filesystem URI).
        dataset_id: the dataset's directory name.
        fmt: the shard format; must match the manifest's kind.
        verify_checksums: check size and sha256 against the manifest before each read
            (default). Turning it off leaves only the format's own checks.
        allow_incomplete: read what the sidecars list as done instead of requiring a
            complete manifest, to start training on the first finished shards.

    Raises:
        StorageError: there is no such dataset, or it is of another kind.
        DatasetIncompleteError: it is not complete (and ``allow_incomplete`` is off).
    """

    def __init__(
        self,
        root: str | os.PathLike[str] | StoreRoot,
        dataset_id: str,
        fmt: ShardFormat[T],
        *,
        verify_checksums: bool = True,
        allow_incomplete: bool = False,
    ) -> None:
        self.root = resolve_root(root)
        self.dataset_id = sfs.check_name(dataset_id, "dataset id")
        self.fmt = fmt
        self.verify_checksums = verify_checksums
        self.path = self.root.join(dataset_id)
        fs = self.root.fs
        info_path = posixpath.join(self.path, DATASET_FILE)
        info_json = _load_json(fs, info_path)
        if info_json is None:
            raise StorageError(f"no dataset {dataset_id!r} under {self.root.uri!r}")
        info = DatasetInfo.from_json(info_json, info_path)
        if info.kind != fmt.kind:
            raise StorageError(
                f"dataset {dataset_id!r} holds {info.kind!r} shards, not {fmt.kind!r}"
            )
        self.info = info
        self.manifest = load_manifest(self.root, dataset_id)
        if self.manifest is not None and self.manifest.complete:
            self.shards: tuple[ShardRecord, ...] = self.manifest.shards
        elif allow_incomplete:
            self.shards = tuple(
                _completed_shards(fs, self.path, dataset_id, fmt, info.planned_shards, False)
            )
        else:
            why = "it has no manifest" if self.manifest is None else "its manifest is not complete"
            raise DatasetIncompleteError(
                f"dataset {dataset_id!r} at {self.path} is incomplete: {why}; finish its "
                "missing shards and call DatasetWriter.finalize(), or pass allow_incomplete=True "
                "to stream the finished shards"
            )

    @property
    def complete(self) -> bool:
        return self.manifest is not None and self.manifest.complete

    def record(self, index: int) -> ShardRecord:
        for r in self.shards:
            if r.index == index:
                return r
        raise StorageError(f"dataset {self.dataset_id!r} lists no shard {index}")

    def read_shard(self, shard: int | ShardRecord) -> T:
        """Verify (unless disabled) and decode one shard.

        Raises:
            ShardCorruptError: size or sha256 mismatch, or the format rejects the data.
        """
        rec = shard if isinstance(shard, ShardRecord) else self.record(shard)
        if rec.file != shard_name(rec.index, self.fmt.suffix):
            raise StorageError(
                f"dataset {self.dataset_id!r}: record names {rec.file!r}, not shard {rec.index}"
            )
        path = posixpath.join(self.path, rec.file)
        if self.verify_checksums:
            why = _check_shard(self.root.fs, path, rec)
            if why is not None:
                raise ShardCorruptError(self.dataset_id, rec.index, rec.file, why)
        try:
            return self.fmt.read(self.root.fs, path)
        except (StorageError, OSError) as exc:
            raise ShardCorruptError(self.dataset_id, rec.index, rec.file, str(exc)) from exc

    def iter_shards(self) -> Iterator[tuple[ShardRecord, T]]:
        """``(record, data)`` for every shard, in index order."""
        for rec in sorted(self.shards, key=lambda r: r.index):
            yield rec, self.read_shard(rec)

    def verify(self) -> list[CorruptShard]:
        """Every listed shard whose size or sha256 does not match (empty if all do)."""
        out = []
        for rec in self.shards:
            why = _check_shard(self.root.fs, posixpath.join(self.path, rec.file), rec)
            if why is not None:
                out.append(CorruptShard(rec.index, rec.file, why))
        return out
