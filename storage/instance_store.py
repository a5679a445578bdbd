"""Upper-layer instance sets in Zarr v3: dense, fixed N, sharded, crc32c-checked.

An instance set is a Zarr v3 group with one array::

    coords   [M, N+1, 2] float64, node 0 the depot (as models.problem.generate returns)

and group attributes ``format``, ``seed``, ``start``, ``count``, ``n_tasks`` and
``max_distance``. The array is chunked over instances (``chunk_instances`` per chunk)
and the chunks are packed into shard objects (``shard_instances`` per shard) by the
sharding codec, so a large set is a few large files rather than many small ones.
Every inner chunk carries a crc32c checksum and so does every shard's index: a flipped
byte raises on read. The fill value is NaN and coordinates must be finite, so a
missing shard file (which Zarr would silently read as fill) is caught as well.

A set is written under a temporary directory name and renamed into place, so a
reader never sees half a set. Prizes are not stored: instance sets use unit prizes.

The same layout serves as a :class:`~storage.manifest.ShardFormat`
(:data:`INSTANCES`), each shard of a dataset being one small Zarr store.

Zarr reaches a local root directly and any other pyarrow filesystem through fsspec
(which must then be installed).
"""

from __future__ import annotations

import functools
import math
import os
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import pyarrow.fs as pafs
import zarr
from zarr.codecs import Crc32cCodec, ZstdCodec
from zarr.storage import FsspecStore, LocalStore

from models.problem.generate import DEFAULT_MAX_DISTANCE, uniform_coords
from models.problem.instance import FloatArray
from storage import filesystem as sfs
from storage.filesystem import StorageError, StoreRoot, resolve_root
from storage.manifest import ShardFormat

__all__ = [
    "DEFAULT_CHUNK_INSTANCES",
    "DEFAULT_SHARD_INSTANCES",
    "FORMAT",
    "INSTANCES",
    "InstanceCorruptError",
    "InstanceSetMeta",
    "InstanceShards",
    "generate_instance_set",
    "read_instances",
    "read_zarr",
    "write_instances",
    "write_zarr",
]

FORMAT = "dldrl-instances/1"
# 64 instances of N = 500 are a 0.5 MB chunk: small enough to read a slice, large
# enough that the per-chunk crc32c and index entry cost nothing. 1024 per shard
# keeps the object count low (8 MB objects at N = 500).
DEFAULT_CHUNK_INSTANCES = 64
DEFAULT_SHARD_INSTANCES = 1024
_ARRAY = "coords"


class InstanceCorruptError(StorageError):
    """An instance set fails its checksums, is missing data or is not one at all."""


@dataclass(frozen=True)
class InstanceSetMeta:
    """What an instance set holds and how it was made.

    Attributes:
        n_tasks: N, tasks per instance (the array has N + 1 nodes).
        count: M, the number of instances.
        max_distance: D of every instance.
        seed: generator seed, or None for sets that do not come from
            :func:`models.problem.generate.uniform_coords`.
        start: index of the first instance under ``seed``.
    """

    n_tasks: int
    count: int
    max_distance: float
    seed: int | None = None
    start: int = 0

    def __post_init__(self) -> None:
        for name in ("n_tasks", "count", "start"):
            v = getattr(self, name)
            if type(v) is not int or v < 0:
                raise ValueError(f"InstanceSetMeta.{name} must be an int >= 0, got {v!r}")
        if self.seed is not None and (type(self.seed) is not int or self.seed < 0):
            raise ValueError(f"InstanceSetMeta.seed must be None or an int >= 0, got {self.seed!r}")
        if not (math.isfinite(self.max_distance) and self.max_distance > 0):
            raise ValueError(f"InstanceSetMeta.max_distance must be > 0, got {self.max_distance!r}")

    def to_attrs(self) -> dict[str, Any]:
        return {
            "format": FORMAT,
            "seed": self.seed,
            "start": self.start,
            "count": self.count,
            "n_tasks": self.n_tasks,
            "max_distance": float(self.max_distance),
        }

    @classmethod
    def from_attrs(cls, attrs: dict[str, Any], where: str) -> InstanceSetMeta:
        if attrs.get("format") != FORMAT:
            raise InstanceCorruptError(f"{where}: not a {FORMAT} instance set")
        try:
            return cls(
                n_tasks=attrs["n_tasks"],
                count=attrs["count"],
                max_distance=float(attrs["max_distance"]),
                seed=attrs["seed"],
                start=attrs["start"],
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise InstanceCorruptError(f"{where}: bad attributes ({exc})") from None


def _zarr_store(fs: pafs.FileSystem, path: str, read_only: bool) -> LocalStore | FsspecStore:
    """A Zarr store at ``path`` of ``fs``."""
    if isinstance(fs, pafs.LocalFileSystem):
        return LocalStore(path, read_only=read_only)
    try:
        from fsspec.implementations.asyn_wrapper import AsyncFileSystemWrapper
    except ImportError:
        raise StorageError(
            f"Zarr instance sets on a {fs.type_name!r} filesystem need fsspec installed"
        ) from None
    handler = fs.handler if isinstance(fs, pafs.PyFileSystem) else None
    # An fsspec filesystem behind pyarrow is used directly; anything else is wrapped.
    base = handler.fs if isinstance(handler, pafs.FSSpecHandler) else _arrow_fsspec()(fs)
    # Zarr's FsspecStore needs the async fsspec interface.
    afs = base if base.async_impl else AsyncFileSystemWrapper(base, asynchronous=True)
    return FsspecStore(afs, path=path, read_only=read_only)


@functools.cache
def _arrow_fsspec() -> type[Any]:
    """fsspec's ArrowFSWrapper with an ``fsid`` that works for any pyarrow filesystem.

    fsspec's own ``fsid`` reads ``host`` and ``port`` (it assumes HDFS), and the async
    wrapper that Zarr needs evaluates it, so e.g. S3 or mock filesystems would fail.
    Writes also create their parent directory: Zarr assumes an object store, where
    directories need not exist, but hierarchical filesystems require them.
    """
    from fsspec.implementations.arrow import ArrowFSWrapper

    class _ArrowFS(ArrowFSWrapper):  # type: ignore[misc]
        @property
        def fsid(self) -> str:
            return f"pyarrow_{self.fs.type_name}_{id(self.fs)}"

        def _open(self, path: str, mode: str = "rb", *args: Any, **kwargs: Any) -> Any:
            if mode != "rb":
                parent = self._parent(self._strip_protocol(path))
                if parent:
                    self.fs.create_dir(parent, recursive=True)
            return super()._open(path, mode, *args, **kwargs)

    return _ArrowFS


def _layout(count: int, chunk_instances: int, shard_instances: int) -> tuple[int, int]:
    """Chunk and shard lengths along the instance axis (a shard is whole chunks)."""
    if chunk_instances < 1 or shard_instances < 1:
        raise ValueError("chunk_instances and shard_instances must be >= 1")
    chunk = max(1, min(chunk_instances, count))
    # Round the shard up to whole chunks; a set smaller than a shard is one shard.
    target = max(1, min(shard_instances, count))
    return chunk, chunk * math.ceil(target / chunk)


def _check_coords(coords: FloatArray, meta: InstanceSetMeta) -> FloatArray:
    c = np.asarray(coords)
    if c.ndim != 3 or c.shape[2] != 2:
        raise ValueError(f"coords must be [M, N+1, 2], got shape {c.shape}")
    if c.shape[0] != meta.count or c.shape[1] != meta.n_tasks + 1:
        raise ValueError(
            f"coords {c.shape} disagree with meta (count={meta.count}, n_tasks={meta.n_tasks})"
        )
    if not np.issubdtype(c.dtype, np.floating) and not np.issubdtype(c.dtype, np.integer):
        raise ValueError(f"coords must be numeric, got {c.dtype}")
    c64 = c.astype(np.float64, copy=False)
    # NaN is the fill value that marks missing chunks, so real data must be finite.
    if not np.isfinite(c64).all():
        raise ValueError("coords must be finite")
    return c64


def write_zarr(
    fs: pafs.FileSystem,
    path: str,
    coords: FloatArray,
    meta: InstanceSetMeta,
    *,
    chunk_instances: int = DEFAULT_CHUNK_INSTANCES,
    shard_instances: int = DEFAULT_SHARD_INSTANCES,
) -> None:
    """Write a Zarr v3 instance set at ``path``, which must not exist (no rename).

    coords: [M, N+1, 2] float64 (depot at node 0), M = meta.count, N = meta.n_tasks.
    """
    c = _check_coords(coords, meta)
    if sfs.exists(fs, path):
        raise StorageError(f"{path}: already exists")
    chunk, shard = _layout(meta.count, chunk_instances, shard_instances)
    n1 = meta.n_tasks + 1
    store = _zarr_store(fs, path, False)
    group = zarr.create_group(store, zarr_format=3, attributes=meta.to_attrs())
    arr = group.create_array(
        _ARRAY,
        shape=c.shape,
        dtype="float64",
        chunks=(chunk, n1, 2),
        shards=(shard, n1, 2),
        # crc32c last, so that it is checked first on read, before zstd sees the bytes.
        compressors=[ZstdCodec(level=1), Crc32cCodec()],
        fill_value=np.nan,
    )
    if c.size:
        arr[...] = c


def read_zarr(fs: pafs.FileSystem, path: str) -> tuple[FloatArray, InstanceSetMeta]:
    """Read and verify the instance set at ``path``.

    Returns:
        coords: [M, N+1, 2] float64; meta.

    Raises:
        StorageError: there is no instance set at ``path``.
        InstanceCorruptError: a checksum fails, data is missing or metadata is bad.
    """
    if fs.get_file_info(path).type != pafs.FileType.Directory:
        raise StorageError(f"no instance set at {path}")
    try:
        group = zarr.open_group(_zarr_store(fs, path, True), mode="r", zarr_format=3)
        meta = InstanceSetMeta.from_attrs(dict(group.attrs), path)
        arr = group.get(_ARRAY)
        if not isinstance(arr, zarr.Array):
            raise InstanceCorruptError(f"{path}: no {_ARRAY!r} array")
        coords = np.asarray(arr[...], dtype=np.float64)
    except InstanceCorruptError:
        raise
    except Exception as exc:
        # Zarr's crc32c codec raises a bare ValueError ("Stored and computed checksum
        # do not match"); decoders and JSON parsing raise others. All mean the same
        # to a caller: this set cannot be trusted.
        raise InstanceCorruptError(
            f"instance set {path} is corrupt: {type(exc).__name__}: {exc}"
        ) from exc
    if coords.shape != (meta.count, meta.n_tasks + 1, 2):
        raise InstanceCorruptError(
            f"instance set {path}: array shape {coords.shape} disagrees with its attributes"
        )
    if not np.isfinite(coords).all():
        raise InstanceCorruptError(
            f"instance set {path}: some chunks are missing (they read as the NaN fill value)"
        )
    return coords, meta


def write_instances(
    root: str | os.PathLike[str] | StoreRoot,
    name: str,
    coords: FloatArray,
    meta: InstanceSetMeta,
    *,
    chunk_instances: int = DEFAULT_CHUNK_INSTANCES,
    shard_instances: int = DEFAULT_SHARD_INSTANCES,
    overwrite: bool = False,
) -> str:
    """Write an instance set as ``<root>/<name>`` via a temporary directory and a rename.

    Args:
        coords: [M, N+1, 2] float64, depot at node 0.
        meta: its description; ``count`` and ``n_tasks`` must match ``coords``.
        overwrite: replace an existing set (not atomic: the old one is deleted first).

    Returns:
        The set's path on the root's filesystem.
    """
    r = resolve_root(root)
    final = r.join(sfs.check_name(name, "instance set name"))
    if sfs.exists(r.fs, final) and not overwrite:
        raise StorageError(f"instance set {final} already exists (pass overwrite=True)")
    r.fs.create_dir(r.path, recursive=True)
    tmp = sfs.temp_path(final)
    try:
        write_zarr(
            r.fs,
            tmp,
            coords,
            meta,
            chunk_instances=chunk_instances,
            shard_instances=shard_instances,
        )
        sfs.move_into_place(r.fs, tmp, final)
    except BaseException:
        sfs.remove(r.fs, tmp)
        raise
    return final


def read_instances(
    root: str | os.PathLike[str] | StoreRoot, name: str
) -> tuple[FloatArray, InstanceSetMeta]:
    """Read and verify ``<root>/<name>``; see :func:`read_zarr`."""
    r = resolve_root(root)
    return read_zarr(r.fs, r.join(sfs.check_name(name, "instance set name")))


def generate_instance_set(
    root: str | os.PathLike[str] | StoreRoot,
    name: str,
    n_tasks: int,
    count: int,
    seed: int,
    max_distance: float = DEFAULT_MAX_DISTANCE,
    *,
    start: int = 0,
    overwrite: bool = False,
) -> str:
    """Generate instances ``start .. start+count-1`` of ``seed`` and store them.

    The coordinates are exactly :func:`~models.problem.generate.uniform_coords`'s.
    """
    coords = uniform_coords(seed, start, count, n_tasks)
    meta = InstanceSetMeta(
        n_tasks=n_tasks, count=count, max_distance=float(max_distance), seed=seed, start=start
    )
    return write_instances(root, name, coords, meta, overwrite=overwrite)


@dataclass(frozen=True)
class InstanceShards(ShardFormat[tuple[FloatArray, InstanceSetMeta]]):
    """Dataset shards that are each a small Zarr instance set (a directory).

    Data is ``(coords [M, N+1, 2] float64, meta)``; rows are instances.
    """

    kind: ClassVar[str] = "instances"
    suffix: ClassVar[str] = ".zarr"
    chunk_instances: int = DEFAULT_CHUNK_INSTANCES
    shard_instances: int = DEFAULT_SHARD_INSTANCES

    def write(
        self, fs: pafs.FileSystem, path: str, data: tuple[FloatArray, InstanceSetMeta]
    ) -> int:
        coords, meta = data
        write_zarr(
            fs,
            path,
            coords,
            meta,
            chunk_instances=self.chunk_instances,
            shard_instances=self.shard_instances,
        )
        return meta.count

    def read(self, fs: pafs.FileSystem, path: str) -> tuple[FloatArray, InstanceSetMeta]:
        return read_zarr(fs, path)


INSTANCES = InstanceShards()
