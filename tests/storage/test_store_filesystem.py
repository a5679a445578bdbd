"""Store roots and atomic writes: local paths, file:// and mock:// URIs, digests."""

from __future__ import annotations

import hashlib
import pickle
from pathlib import Path

import pyarrow.fs as pafs
import pytest

from storage import filesystem as sfs
from storage.filesystem import StorageError, default_store, resolve_root


def test_local_path_and_file_uri_resolve_to_the_same_directory(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    rel = resolve_root("store")
    uri = resolve_root(f"file://{tmp_path}/store")
    plain = resolve_root(tmp_path / "store")
    assert rel.is_local
    assert uri.is_local
    assert plain.is_local
    assert rel.path == uri.path == plain.path == f"{tmp_path}/store"
    assert uri.uri == f"file://{tmp_path}/store"
    assert rel.join("a", "b.json") == f"{tmp_path}/store/a/b.json"


def test_other_pyarrow_filesystems_and_unknown_schemes() -> None:
    mock = resolve_root("mock:///bucket/x")
    assert not mock.is_local
    assert mock.fs.type_name == "mock"
    assert mock.path == "bucket/x"
    with pytest.raises(StorageError, match="nosuchscheme"):
        resolve_root("nosuchscheme://host/path")


def test_fsspec_uri_is_served_through_pyfilesystem() -> None:
    pytest.importorskip("fsspec")
    r = resolve_root("memory://dldrl-test-fs/root")
    assert isinstance(r.fs, pafs.PyFileSystem)
    sfs.atomic_write_bytes(r.fs, r.join("x.bin"), b"abc")
    assert sfs.read_bytes(r.fs, r.join("x.bin")) == b"abc"


def test_atomic_write_replaces_and_leaves_no_temp_file(tmp_path: Path) -> None:
    r = resolve_root(tmp_path)
    target = r.join("sub", "f.bin")
    sfs.atomic_write_bytes(r.fs, target, b"first")
    sfs.atomic_write_bytes(r.fs, target, b"second")
    assert (tmp_path / "sub" / "f.bin").read_bytes() == b"second"
    assert [p.name for p in (tmp_path / "sub").iterdir()] == ["f.bin"]


def test_failed_atomic_write_keeps_the_old_file(tmp_path: Path) -> None:
    r = resolve_root(tmp_path)
    target = r.join("f.bin")
    sfs.atomic_write_bytes(r.fs, target, b"old")

    def half_write() -> None:
        with sfs.atomic_output(r.fs, target) as out:
            out.write(b"half of the new")
            raise RuntimeError("boom")

    with pytest.raises(RuntimeError, match="boom"):
        half_write()
    assert (tmp_path / "f.bin").read_bytes() == b"old"
    assert [p.name for p in tmp_path.iterdir()] == ["f.bin"]


def test_temp_names_are_hidden_unique_and_beside_the_target() -> None:
    a, b = sfs.temp_path("/d/shard-00001.parquet"), sfs.temp_path("/d/shard-00001.parquet")
    assert a != b
    for t in (a, b):
        assert t.startswith("/d/.shard-00001.parquet.")
        assert t.endswith(".tmp")


def test_sha256_and_directory_digest(tmp_path: Path) -> None:
    r = resolve_root(tmp_path)
    (tmp_path / "f").write_bytes(b"hello world")
    digest, size = sfs.sha256_file(r.fs, r.join("f"))
    assert digest == hashlib.sha256(b"hello world").hexdigest()
    assert size == 11
    tree = tmp_path / "tree"
    (tree / "a").mkdir(parents=True)
    (tree / "a" / "x").write_bytes(b"12345")
    (tree / "y").write_bytes(b"678")
    d1, s1 = sfs.digest_path(r.fs, r.join("tree"))
    assert s1 == 8
    # The digest names paths relative to the tree, so a renamed tree keeps it.
    (tmp_path / "tree").rename(tmp_path / "moved")
    assert sfs.digest_path(r.fs, r.join("moved")) == (d1, s1)
    (tmp_path / "moved" / "y").write_bytes(b"679")
    assert sfs.digest_path(r.fs, r.join("moved"))[0] != d1
    with pytest.raises(FileNotFoundError):
        sfs.digest_path(r.fs, r.join("nope"))


@pytest.mark.parametrize("bad", ["", ".hidden", "-x", "a/b", "..", "a b", "x\\y"])
def test_names_must_be_one_safe_component(bad: str) -> None:
    with pytest.raises(StorageError, match="path component"):
        sfs.check_name(bad, "dataset id")
    assert sfs.check_name("lower-e3_v2.zarr", "dataset id") == "lower-e3_v2.zarr"


def test_store_root_pickles(tmp_path: Path) -> None:
    r = resolve_root(f"file://{tmp_path}")
    back = pickle.loads(pickle.dumps(r))
    assert (back.path, back.uri, back.is_local) == (r.path, r.uri, True)


def test_default_store_follows_the_environment(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    monkeypatch.delenv("DLDRL_STORE", raising=False)
    monkeypatch.setenv("DLDRL_HOME", str(tmp_path))
    assert default_store() == str(tmp_path.resolve() / "store")
    monkeypatch.setenv("DLDRL_STORE", "/elsewhere/store")
    assert default_store() == "/elsewhere/store"
