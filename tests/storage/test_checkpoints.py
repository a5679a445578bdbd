"""Checkpoint files: round trip, atomic replacement, and clear errors for damaged files."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import pytest
import torch

from models.errors import InputError
from storage.checkpoints import FORMAT, CheckpointError, load_checkpoint, save_checkpoint

# A tensor whose bytes are easy to find in the file, so a test can damage exactly them.
MARKER = torch.arange(1000, 2000, dtype=torch.float32)


def payload() -> dict[str, Any]:
    return {
        "layer": "lower",
        "weights": {"w": MARKER.clone(), "b": torch.tensor([True, False]), "i": torch.arange(3)},
        "epoch": 7,
        "lr": 1e-4,
        "history": [{"lower/objective": -3.5, "epoch": 0}, {"lower/objective": -4.25, "epoch": 1}],
        "rng": (1, 2, 3),
        "note": None,
        "done": False,
        "name": "op20",
    }


def assert_same(got: dict[str, Any], want: dict[str, Any]) -> None:
    assert set(got) == set(want) | {"format"}
    assert got["format"] == FORMAT
    for key, value in want.items():
        if key == "weights":
            assert set(got[key]) == set(value)
            for name, tensor in value.items():
                assert got[key][name].dtype == tensor.dtype
                assert torch.equal(got[key][name], tensor), name
        else:
            assert got[key] == value, key
            assert type(got[key]) is type(value), key


@pytest.fixture
def saved(tmp_path: Path) -> Path:
    return save_checkpoint(tmp_path / "run" / "model.pt", payload())


def listing(directory: Path) -> list[str]:
    return sorted(p.name for p in directory.iterdir())


# ---------------------------------------------------------------- round trip


def test_round_trip_of_tensors_and_builtins(saved: Path) -> None:
    assert saved.name == "model.pt"  # the parent directory was created
    assert_same(load_checkpoint(saved), payload())


def test_load_maps_tensors_to_the_requested_device(saved: Path) -> None:
    data = load_checkpoint(saved, map_location=torch.device("cpu"))
    assert data["weights"]["w"].device.type == "cpu"


def test_the_file_gets_ordinary_permissions(saved: Path) -> None:
    # tempfile.mkstemp would leave 0600 on the checkpoint after the rename.
    reference = saved.parent / "reference"
    reference.touch()
    assert saved.stat().st_mode & 0o777 == reference.stat().st_mode & 0o777


# ---------------------------------------------------------------- atomic write


def test_no_temporary_file_is_left_behind(saved: Path) -> None:
    assert listing(saved.parent) == ["model.pt"]


def test_an_existing_checkpoint_is_replaced_whole(saved: Path) -> None:
    second = {"layer": "upper", "epoch": 8}
    save_checkpoint(saved, second)
    assert load_checkpoint(saved) == {"format": FORMAT, **second}
    assert listing(saved.parent) == ["model.pt"]


@pytest.mark.parametrize("error", [RuntimeError("disk full"), KeyboardInterrupt()])
def test_a_failure_during_the_write_keeps_the_old_file(
    saved: Path, monkeypatch: pytest.MonkeyPatch, error: BaseException
) -> None:
    before = saved.read_bytes()
    real_save = torch.save

    def save_then_fail(obj: Any, f: Any, *args: Any, **kwargs: Any) -> None:
        real_save(obj, f, *args, **kwargs)  # the whole new file is written ...
        f.write(b"garbage")
        raise error  # ... but it never gets renamed into place

    monkeypatch.setattr(torch, "save", save_then_fail)
    with pytest.raises(type(error)):
        save_checkpoint(saved, {"layer": "lower", "epoch": 99})
    monkeypatch.undo()
    assert saved.read_bytes() == before
    assert listing(saved.parent) == ["model.pt"]
    assert load_checkpoint(saved)["epoch"] == 7


def test_a_failed_first_write_leaves_no_file(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    def fail(obj: Any, f: Any, *args: Any, **kwargs: Any) -> None:
        f.write(b"PK\x03\x04 half a zip")
        raise OSError("no space left")

    monkeypatch.setattr(torch, "save", fail)
    with pytest.raises(OSError, match="no space"):
        save_checkpoint(tmp_path / "new.pt", payload())
    assert listing(tmp_path) == []


# ---------------------------------------------------------------- damaged files


def assert_checkpoint_error(path: Path, *needles: str) -> str:
    with pytest.raises(CheckpointError) as info:
        load_checkpoint(path)
    message = str(info.value)
    assert str(path) in message
    for needle in needles:
        assert needle in message, message
    return message


@pytest.mark.parametrize("keep", [0, 10, 0.5, -1])
def test_a_truncated_file_is_an_error(saved: Path, keep: float) -> None:
    raw = saved.read_bytes()
    n = int(len(raw) * keep) if isinstance(keep, float) else keep % len(raw)
    saved.write_bytes(raw[:n])
    assert_checkpoint_error(saved)


def flip(path: Path, offset: int) -> None:
    raw = bytearray(path.read_bytes())
    raw[offset] ^= 0xFF
    path.write_bytes(bytes(raw))


def test_a_flipped_byte_in_a_tensor_is_an_error(saved: Path) -> None:
    raw = saved.read_bytes()
    start = raw.find(MARKER.numpy().tobytes())
    assert start > 0
    flip(saved, start + 2001)
    # torch.load alone would return a different tensor without complaint
    assert_checkpoint_error(saved, "corrupt")


def test_a_flipped_byte_in_the_pickled_metadata_is_an_error(saved: Path) -> None:
    start = saved.read_bytes().find(b"op20")
    assert start > 0
    flip(saved, start + 1)
    assert_checkpoint_error(saved, "corrupt")


def test_every_flipped_byte_of_the_stored_records_is_caught(saved: Path) -> None:
    """Sweep the tensor bytes and the pickle: each flip is an error, never wrong data."""
    raw = saved.read_bytes()
    data_at = raw.find(MARKER.numpy().tobytes())
    pickle_at = raw.find(b"archive/data.pkl") + len("archive/data.pkl")
    offsets = [*range(data_at, data_at + 4000, 37), *range(pickle_at + 64, pickle_at + 300, 5)]
    for offset in offsets:
        saved.write_bytes(raw)
        flip(saved, offset)
        with pytest.raises(CheckpointError):
            load_checkpoint(saved)


def test_a_torch_file_that_is_not_a_checkpoint(tmp_path: Path) -> None:
    plain = tmp_path / "plain.pt"
    torch.save({"state_dict": {"w": torch.ones(2)}}, plain)
    assert_checkpoint_error(plain, FORMAT)
    tensor = tmp_path / "tensor.pt"
    torch.save(torch.ones(3), tensor)
    assert_checkpoint_error(tensor, FORMAT)


def test_a_file_holding_arbitrary_objects_is_refused_unread(tmp_path: Path) -> None:
    # weights_only=True: a pickled object is never reconstructed
    path = tmp_path / "object.pt"
    torch.save({"format": FORMAT, "args": argparse.Namespace(lr=1.0)}, path)
    assert_checkpoint_error(path, "cannot be read")


def test_a_json_file_is_an_error(tmp_path: Path) -> None:
    path = tmp_path / "instances.json"
    path.write_text(json.dumps([{"depot": [0, 0]}]))
    assert_checkpoint_error(path, "cannot be read")


def test_a_missing_file_is_an_error(tmp_path: Path) -> None:
    assert_checkpoint_error(tmp_path / "absent.pt", "does not exist")


def test_a_directory_is_an_error(tmp_path: Path) -> None:
    assert_checkpoint_error(tmp_path, "does not exist")


def test_checkpoint_error_is_an_input_error() -> None:
    assert issubclass(CheckpointError, InputError)
    assert isinstance(CheckpointError("x"), ValueError)
