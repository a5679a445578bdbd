"""The writer and the reader of shard datasets, following :mod:`storage.manifest`.

:class:`DatasetWriter` writes shards (temp name, rename, then the sidecar) and
finalises the manifest; :class:`DatasetReader` reads a complete dataset and checks
every shard against its record before decoding it. The protocol and why each
step is ordered as it is are in :mod:`storage.manifest`.
"""

from __future__ import annotations

import os
import posixpath
from collections.abc import Iterable, Iterator
from typing import Generic

from storage import filesystem as sfs
from storage.filesystem import StorageError, StoreRoot, resolve_root
from storage.manifest import (
    DATASET_FILE,
    FORMAT_VERSION,
    MANIFEST_FILE,
    SIDECAR_FORMAT,
    SIDECAR_SUFFIX,
    CorruptShard,
    DatasetIncompleteError,
    DatasetInfo,
    Manifest,
    ShardCorruptError,
    ShardFormat,
    ShardRecord,
    T,
    check_shard,
    completed_shards,
    default_worker_id,
    dumps_json,
    load_json,
    load_manifest,
    now_iso,
    read_sidecar,
    shard_name,
)

__all__ = ["DatasetReader", "DatasetWriter"]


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
        self.worker_id = worker_id if worker_id is not None else default_worker_id()
        self.path = self.root.join(dataset_id)
        fs = self.root.fs
        fs.create_dir(self.path, recursive=True)
        info_path = posixpath.join(self.path, DATASET_FILE)
        existing = load_json(fs, info_path)
        if existing is None:
            new = DatasetInfo(dataset_id, fmt.kind, planned_shards, now_iso())
            sfs.atomic_write_bytes(fs, info_path, dumps_json(new.to_json()))
            # Re-read: a concurrent first writer may have won the rename.
            existing = load_json(fs, info_path)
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
        m = load_manifest(self.root, self.dataset_id, self.fmt.suffix)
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
            written_at=now_iso(),
        )
        side = {
            "format": SIDECAR_FORMAT,
            "format_version": FORMAT_VERSION,
            "dataset_id": self.dataset_id,
            "kind": self.fmt.kind,
            **rec.to_json(),
        }
        sfs.atomic_write_bytes(fs, self._sidecar_path(index), dumps_json(side))
        return rec

    def _sidecar(self, index: int) -> ShardRecord | None:
        return read_sidecar(self.root.fs, self.path, self.dataset_id, self.fmt, index)

    def completed_shards(self, *, verify: bool = False) -> list[ShardRecord]:
        """Records of the shards that are done, in index order.

        A shard is done when its sidecar exists and its file is there with the
        recorded size (a file) or at all (a directory). ``verify=True`` also
        re-hashes each one. Readers can stream these before the manifest exists
        (or use ``DatasetReader(..., allow_incomplete=True)``).
        """
        return completed_shards(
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
        m = load_manifest(self.root, self.dataset_id, self.fmt.suffix)
        if m is not None and m.complete:
            keep = tuple(s for s in m.shards if s.index not in idx)
            demoted = Manifest(m.info, keep, complete=False, finalized_at=None)
            sfs.atomic_write_bytes(
                fs, posixpath.join(self.path, MANIFEST_FILE), dumps_json(demoted.to_json())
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
            why = check_shard(fs, self.shard_path(i), rec)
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
        m = Manifest(self.info, tuple(records), complete=True, finalized_at=now_iso())
        sfs.atomic_write_bytes(
            fs, posixpath.join(self.path, MANIFEST_FILE), dumps_json(m.to_json())
        )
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
        info_json = load_json(fs, info_path)
        if info_json is None:
            raise StorageError(f"no dataset {dataset_id!r} under {self.root.uri!r}")
        info = DatasetInfo.from_json(info_json, info_path)
        if info.kind != fmt.kind:
            raise StorageError(
                f"dataset {dataset_id!r} holds {info.kind!r} shards, not {fmt.kind!r}"
            )
        self.info = info
        self.manifest = load_manifest(self.root, dataset_id, fmt.suffix)  # files checked
        if self.manifest is not None and self.manifest.complete:
            self.shards: tuple[ShardRecord, ...] = self.manifest.shards
        elif allow_incomplete:
            self.shards = tuple(
                completed_shards(fs, self.path, dataset_id, fmt, info.planned_shards, False)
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
            why = check_shard(self.root.fs, path, rec)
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
            why = check_shard(self.root.fs, posixpath.join(self.path, rec.file), rec)
            if why is not None:
                out.append(CorruptShard(rec.index, rec.file, why))
        return out
