"""Atomic file writes: a reader sees the old file or the whole new one, never a part."""

from __future__ import annotations

import errno
import os
import secrets
from collections.abc import Callable
from pathlib import Path
from typing import BinaryIO


def atomic_write(path: str | Path, write: Callable[[BinaryIO], None]) -> Path:
    """Create or replace ``path`` with what ``write`` writes to the stream it is given.

    The bytes go to a temporary file beside ``path``, are fsync'd, and the file is
    renamed over ``path``; if ``write`` raises, the temporary file is removed and
    ``path`` is untouched. Missing parent folders are created. Not
    ``tempfile.mkstemp``: its 0600 mode would survive the rename. The random suffix
    keeps concurrent writers (processes or threads) apart.
    """
    p = Path(path)
    if p.is_dir():  # else the rename would blame the temporary file
        raise IsADirectoryError(errno.EISDIR, os.strerror(errno.EISDIR), str(p))
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = p.with_name(f".{p.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp")
    try:
        with tmp.open("xb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, p)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return p


def atomic_write_text(path: str | Path, text: str) -> Path:
    """:func:`atomic_write` of ``text`` as UTF-8."""
    data = text.encode("utf-8")

    def write(f: BinaryIO) -> None:
        f.write(data)

    return atomic_write(path, write)
