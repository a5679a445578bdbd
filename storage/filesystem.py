"""Store roots on any pyarrow filesystem, atomic writes and content digests.

A store root is a local path (``/abs/path``, ``relative/path``, ``file:///abs/path``)
or any URI that :meth:`pyarrow.fs.FileSystem.from_uri` understands (``s3://``,
``gs://``, ``hdfs://``, ``mock://``). When fsspec is installed, URIs only fsspec
knows (``memory://``, ``abfs://``, ...) are served through
``PyFileSystem(FSSpecHandler(...))``; nothing here requires fsspec.

Every write in :mod:`storage` goes to a temporary name in the destination's own
directory and is then renamed into place. On a local filesystem the rename is atomic
and the data is fsync'd first, so a reader sees either the old file or the whole new
one, even after a crash. Object stores (S3, GCS) have no atomic rename: there ``move``
is a copy then a delete, and the guarantee comes from the manifest instead (a reader
trusts only shards that a manifest or sidecar lists, with their sha256).

Temporary names start with a dot and end in ``.tmp`` so that listings skip them; a
writer that dies leaves one behind, which is harmless and never read.
"""

from __future__ import annotations

import hashlib
import os
import posixpath
import re
import secrets
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import pyarrow as pa
import pyarrow.fs as pafs

from models.errors import InputError

__all__ = [
    "StorageError",
    "StoreRoot",
    "atomic_output",
    "atomic_write_bytes",
    "check_name",
    "digest_path",
    "exists",
    "move_into_place",
    "read_bytes",
    "remove",
    "resolve_root",
    "sha256_file",
    "temp_path",
]

# Read in 1 MiB blocks: large enough to amortise the call cost on object stores.
_BLOCK = 1 << 20
# Shard and dataset names: one path component, no leading dot (dots mark temp files).
# Matched with fullmatch: ``$`` alone also matches before a final newline ("run1\n").
_NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9._-]*")


class StorageError(InputError):
    """A store path, dataset or shard is missing, malformed or corrupt.

    An :class:`~models.errors.InputError` (so a ``ValueError``), so the
    command line reports it with exit code 2 like a bad checkpoint."""


@dataclass(frozen=True)
class StoreRoot:
    """A directory on a pyarrow filesystem.

    Attributes:
        fs: the filesystem.
        path: the root directory inside ``fs``, without a trailing slash.
        uri: what the caller gave, for messages and for re-resolving in another
            process (pass ``uri`` across process boundaries: a local or remote
            filesystem pickles, but an in-memory one would arrive empty).
    """

    fs: pafs.FileSystem
    path: str
    uri: str

    def join(self, *parts: str) -> str:
        """The path of ``parts`` under the root (``/``-separated, as pyarrow wants)."""
        return posixpath.join(self.path, *parts) if parts else self.path

    @property
    def is_local(self) -> bool:
        return isinstance(self.fs, pafs.LocalFileSystem)


def default_store() -> str:
    """The project's store when none is given: ``$DLDRL_STORE``, else the ``store``
    folder under ``$DLDRL_HOME`` (``~/.dldrl``)."""
    home = Path(os.environ.get("DLDRL_HOME", "~/.dldrl")).expanduser().resolve()
    return os.environ.get("DLDRL_STORE") or str(home / "store")


def resolve_root(root: str | os.PathLike[str] | StoreRoot) -> StoreRoot:
    """Resolve a local path or filesystem URI to a :class:`StoreRoot`.

    A string without ``://`` is a local path and is made absolute. A URI goes to
    pyarrow first, then, if pyarrow does not know its scheme and fsspec is
    installed, to fsspec.

    Raises:
        StorageError: the URI's scheme is unknown to pyarrow (and to fsspec).
    """
    if isinstance(root, StoreRoot):
        return root
    text = os.fspath(root)
    if "://" not in text:
        # Not pyarrow's from_uri: it rejects relative paths.
        return StoreRoot(pafs.LocalFileSystem(), Path(text).absolute().as_posix(), text)
    try:
        fs, path = pafs.FileSystem.from_uri(text)
    except (pa.ArrowInvalid, pa.ArrowNotImplementedError) as exc:
        fsspec_fs = _fsspec_filesystem(text)
        if fsspec_fs is None:
            raise StorageError(f"store URI {text!r} is not understood by pyarrow: {exc}") from None
        fs, path = fsspec_fs
    return StoreRoot(fs, path.rstrip("/") or "/", text)


def _fsspec_filesystem(uri: str) -> tuple[pafs.FileSystem, str] | None:
    try:
        import fsspec.core
    except ImportError:
        return None
    try:
        fs, path = fsspec.core.url_to_fs(uri)
    except (ValueError, ImportError):  # unknown protocol, or its driver is missing
        return None
    return pafs.PyFileSystem(pafs.FSSpecHandler(fs)), str(path)


def check_name(name: str, what: str) -> str:
    """Return ``name`` if it is a safe single path component, else raise StorageError."""
    if not isinstance(name, str) or not _NAME.fullmatch(name):
        raise StorageError(
            f"{what} {name!r} must be one path component of letters, digits, '.', '_' "
            "or '-', not starting with '.' or '-'"
        )
    return name


def exists(fs: pafs.FileSystem, path: str) -> bool:
    return bool(fs.get_file_info(path).type != pafs.FileType.NotFound)


def temp_path(path: str) -> str:
    """A fresh temporary name next to ``path`` (same directory, so rename is local).

    The pid and a random token keep concurrent writers of the same target apart.
    """
    head, tail = posixpath.split(path)
    return posixpath.join(head, f".{tail}.{os.getpid()}.{secrets.token_hex(4)}.tmp")


def remove(fs: pafs.FileSystem, path: str) -> None:
    """Delete a file or a directory tree; a missing path is not an error."""
    kind = fs.get_file_info(path).type
    if kind == pafs.FileType.Directory:
        fs.delete_dir(path)
    elif kind != pafs.FileType.NotFound:
        fs.delete_file(path)


def fsync_local(fs: pafs.FileSystem, path: str) -> None:
    """fsync a local file, or every file of a local directory tree, and the directory.

    Without it a rename can reach the disk before the data it names, and a power cut
    then leaves a complete-looking but empty file. A no-op on other filesystems.
    """
    if not isinstance(fs, pafs.LocalFileSystem):
        return
    p = Path(path)
    files = [p] if p.is_file() else [f for f in p.rglob("*") if f.is_file()]
    for f in files:
        fd = os.open(f, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
    if p.is_dir():
        _fsync_dir(p)


def _fsync_dir(p: Path) -> None:
    fd = os.open(p, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def move_into_place(fs: pafs.FileSystem, tmp: str, final: str) -> None:
    """Rename ``tmp`` (a file or directory) to ``final``.

    A file replaces an existing ``final`` atomically on a local filesystem. A
    directory cannot replace a non-empty one, so an existing ``final`` directory is
    deleted first: callers only do this for targets that no record lists as
    complete yet.
    """
    fsync_local(fs, tmp)
    if fs.get_file_info(tmp).type == pafs.FileType.Directory:
        remove(fs, final)
    fs.move(tmp, final)
    if isinstance(fs, pafs.LocalFileSystem):
        # Persist the directory entry of the rename itself.
        _fsync_dir(Path(final).parent)


@contextmanager
def atomic_output(fs: pafs.FileSystem, path: str) -> Iterator[pa.NativeFile]:
    """A stream to a temporary file that is renamed to ``path`` when the block exits.

    If the block raises, the temporary file is deleted and ``path`` is untouched.
    """
    fs.create_dir(posixpath.dirname(path), recursive=True)
    tmp = temp_path(path)
    try:
        with fs.open_output_stream(tmp) as out:
            yield out
        move_into_place(fs, tmp, path)
    except BaseException:
        remove(fs, tmp)
        raise


def atomic_write_bytes(fs: pafs.FileSystem, path: str, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file and a rename."""
    with atomic_output(fs, path) as out:
        out.write(data)


def read_bytes(fs: pafs.FileSystem, path: str) -> bytes:
    with fs.open_input_stream(path) as f:
        return bytes(f.readall())


def sha256_file(fs: pafs.FileSystem, path: str) -> tuple[str, int]:
    """The sha256 (hex) and the size in bytes of one file, read in blocks."""
    h = hashlib.sha256()
    size = 0
    with fs.open_input_stream(path) as f:
        while block := f.read(_BLOCK):
            h.update(block)
            size += len(block)
    return h.hexdigest(), size


def digest_path(fs: pafs.FileSystem, path: str) -> tuple[str, int]:
    """sha256 and size of a file, or of a directory tree (such as a Zarr store).

    A directory's digest is the sha256 of its sorted listing of
    ``relative path, size, sha256`` lines, so it changes when any file is
    added, removed, renamed, truncated or altered; its size is the total.

    Raises:
        FileNotFoundError: ``path`` does not exist.
    """
    info = fs.get_file_info(path)
    if info.type == pafs.FileType.NotFound:
        raise FileNotFoundError(path)
    if info.type != pafs.FileType.Directory:
        return sha256_file(fs, path)
    # Filesystems disagree on a leading "/" (fsspec adds one), so compare without it.
    base = info.path.strip("/") + "/"
    entries = fs.get_file_info(pafs.FileSelector(path, recursive=True))
    lines = []
    total = 0
    for e in sorted(entries, key=lambda e: e.path):
        if e.type != pafs.FileType.File:
            continue
        digest, size = sha256_file(fs, e.path)
        rel = e.path.lstrip("/").removeprefix(base)
        lines.append(f"{rel}\t{size}\t{digest}\n")
        total += size
    return hashlib.sha256("".join(lines).encode()).hexdigest(), total
