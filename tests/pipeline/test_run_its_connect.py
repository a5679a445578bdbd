"""``pipeline/run_its.py`` finds a live cluster and ignores the file a dead one left."""

from __future__ import annotations

import socket
from pathlib import Path

from pipeline.run_its import cluster_file_is_live


def _cluster_file(root: Path, address: str) -> None:
    (root / "ray").mkdir(parents=True, exist_ok=True)
    (root / "ray" / "ray_current_cluster").write_text(address, encoding="utf-8")


def test_no_file_means_no_cluster(tmp_path: Path) -> None:
    assert not cluster_file_is_live(str(tmp_path))


def test_a_file_left_by_a_dead_head_is_not_a_cluster(tmp_path: Path) -> None:
    with socket.socket() as s:  # a port that nothing listens on once closed
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    _cluster_file(tmp_path, f"127.0.0.1:{port}")
    assert not cluster_file_is_live(str(tmp_path))


def test_a_listening_head_is_a_cluster(tmp_path: Path) -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        _cluster_file(tmp_path, f"127.0.0.1:{s.getsockname()[1]}\n")
        assert cluster_file_is_live(str(tmp_path))


def test_a_garbled_file_is_not_a_cluster(tmp_path: Path) -> None:
    _cluster_file(tmp_path, "not an address")
    assert not cluster_file_is_live(str(tmp_path))
