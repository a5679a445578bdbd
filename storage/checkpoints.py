"""Checkpoint files: atomic writes, safe loads, and the shipped-model format.

A checkpoint is a plain dict of tensors and builtins (``format``, ``layer``, the
model config, the model ``state_dict`` and, for training checkpoints, the trainer's
full state: optimiser, baseline, RNG states, epoch). Whole modules are never pickled,
and files are loaded with ``weights_only=True``.

``torch.load`` does not verify the CRC-32 that the zip container stores for every
record, so a flipped bit in a tensor would load silently as a different weight;
:func:`load_checkpoint` checks those CRCs first.
"""

from __future__ import annotations

import zipfile
from pathlib import Path
from typing import Any

import torch

from models.errors import InputError
from models.files import atomic_write

FORMAT = "dldrl-checkpoint/1"


class CheckpointError(InputError):
    """A checkpoint file is missing, unreadable or not a dldrl checkpoint.

    An :class:`InputError`, so the command line reports it with exit code 2."""


def save_checkpoint(path: str | Path, payload: dict[str, Any]) -> Path:
    """Write ``payload`` to ``path`` atomically (temp file, fsync, rename)."""
    data = {"format": FORMAT, **payload}
    return atomic_write(path, lambda f: torch.save(data, f))


def load_checkpoint(path: str | Path, map_location: str | torch.device = "cpu") -> dict[str, Any]:
    """Load a checkpoint written by :func:`save_checkpoint`."""
    p = Path(path)
    if not p.is_file():
        raise CheckpointError(f"checkpoint {str(p)!r} does not exist")
    try:
        with zipfile.ZipFile(p) as zf:
            bad = zf.testzip()  # reads every record and checks its CRC-32
    except Exception as exc:  # zipfile raises several types for damaged headers
        raise CheckpointError(f"checkpoint {str(p)!r} cannot be read: {exc}") from None
    if bad is not None:
        raise CheckpointError(f"checkpoint {str(p)!r} is corrupt: record {bad!r} fails its CRC")
    try:
        data = torch.load(p, map_location=map_location, weights_only=True)
    except Exception as exc:  # torch raises several types for corrupt files
        raise CheckpointError(f"checkpoint {str(p)!r} cannot be read: {exc}") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise CheckpointError(f"{str(p)!r} is not a {FORMAT} file")
    return data
