"""Size and shape limits on the files a user hands the command line, checked before parsing.

Two caps, each refused with an :class:`~models.errors.InputError` that names the
file and the limit:

* **Bytes.** An input file (instances, solutions, configs, reference tables) may
  hold at most :func:`max_input_bytes` bytes: :data:`DEFAULT_MAX_INPUT_BYTES`
  (256 MiB), or ``$DLDRL_MAX_INPUT_BYTES``. The project's largest real inputs are
  far below it: 500 instances of N = 1000 (the paper's Table IV) are about 24 MB of
  JSON, and one instance of 60 000 tasks 2.5 MB. The size is read from the open
  file before any byte is read, and at most the cap plus one byte is ever read (a
  pipe or a device has no size).
* **Nesting depth.** A JSON text may nest arrays and objects at most
  :data:`MAX_JSON_DEPTH` (32) levels deep; the project's formats need 4 (a list of
  solutions, each with a list of routes, each a list of indices). Python's ``json``
  recurses once per level, so ``[[[[...]]]]`` 100 000 deep used to end in a
  ``RecursionError`` traceback. :func:`json_depth` measures the depth without
  recursing: it drops every string literal (a ``"`` up to the next unescaped
  ``"``), keeps the brackets, and takes the running maximum of ``+1`` per opening
  and ``-1`` per closing bracket. On valid JSON the count equals the parser's
  depth; on invalid JSON it may differ only after the point where the parser
  stops with its own error, so the parser never recurses deeper than measured.
"""

from __future__ import annotations

import json
import os
import re
from pathlib import Path
from typing import Any

import numpy as np

from models.errors import InputError

#: Default cap on an input file's size, bytes (see the module notes).
DEFAULT_MAX_INPUT_BYTES = 256 * 2**20

#: Environment variable that overrides :data:`DEFAULT_MAX_INPUT_BYTES`.
MAX_BYTES_ENV = "DLDRL_MAX_INPUT_BYTES"

#: Deepest nesting of arrays and objects a JSON input may have.
MAX_JSON_DEPTH = 32

# A JSON string literal: the quote, runs of plain characters or escapes, the quote.
_STRING = re.compile(r'"[^"\\]*(?:\\.[^"\\]*)*"', re.DOTALL)
_NOT_BRACKET = re.compile(r"[^\[\]{}]+")


def max_input_bytes() -> int:
    """The byte cap on input files: ``$DLDRL_MAX_INPUT_BYTES`` or the default."""
    raw = os.environ.get(MAX_BYTES_ENV, "").strip()
    if not raw:
        return DEFAULT_MAX_INPUT_BYTES
    try:
        value = int(raw)
    except ValueError:
        value = 0
    if value < 1:
        raise InputError(f"${MAX_BYTES_ENV} must be a whole number of bytes >= 1, got {raw!r}")
    return value


def _too_big(path: Path, size: str, limit: int) -> InputError:
    return InputError(
        f"{path}: the file is {size}, more than the {limit}-byte cap on input files "
        f"({limit / 2**20:.4g} MiB; set ${MAX_BYTES_ENV} to raise it)"
    )


def read_input_bytes(path: str | os.PathLike[str], limit: int | None = None) -> bytes:
    """The bytes of the file at ``path``, refused when it holds more than ``limit``.

    Raises:
        InputError: the file (its size, or what could be read of it) is over the cap.
        FileNotFoundError, IsADirectoryError, PermissionError: from opening ``path``.
    """
    p = Path(path)
    cap = max_input_bytes() if limit is None else limit
    with p.open("rb") as f:
        size = os.fstat(f.fileno()).st_size
        if size > cap:
            raise _too_big(p, f"{size} bytes", cap)
        data = f.read(cap + 1)  # a pipe or a device reports no size
    if len(data) > cap:
        raise _too_big(p, "longer than that", cap)
    return data


def read_input_text(path: str | os.PathLike[str], limit: int | None = None) -> str:
    """The UTF-8 text of an input file within the byte cap, with universal newlines
    (as :meth:`pathlib.Path.read_text` gives it).

    Raises:
        InputError: the file is over the cap or is not UTF-8.
    """
    p = Path(path)
    data = read_input_bytes(p, limit)
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise InputError(f"{p}: not UTF-8 text ({exc.reason} at byte {exc.start})") from exc
    return text.replace("\r\n", "\n").replace("\r", "\n")


def json_depth(text: str | bytes) -> int:
    """The deepest nesting of arrays and objects in ``text``, without recursing
    (0 for a bare number or string). See the module notes."""
    if isinstance(text, bytes):
        text = text.decode("utf-8", errors="replace")
    brackets = _NOT_BRACKET.sub("", _STRING.sub("", text))
    if not brackets:
        return 0
    codes = np.frombuffer(brackets.encode("ascii"), dtype=np.uint8)
    steps = np.where((codes == ord("[")) | (codes == ord("{")), 1, -1).astype(np.int64)
    return max(0, int(np.cumsum(steps).max()))


def check_json_depth(text: str | bytes, where: str, limit: int = MAX_JSON_DEPTH) -> None:
    """Refuse ``text`` when its arrays and objects nest deeper than ``limit``.

    Raises:
        InputError: ``"<where>: JSON nested N levels deep, more than the cap of 32"``.
    """
    depth = json_depth(text)
    if depth > limit:
        raise InputError(
            f"{where}: JSON nested {depth} levels deep, more than the cap of {limit} levels "
            "on input files (the project's formats need 4)"
        )


def loads_json(text: str | bytes, where: str, limit: int = MAX_JSON_DEPTH) -> Any:
    """``json.loads(text)`` after :func:`check_json_depth`.

    Raises:
        InputError: too deep, or not JSON (a ``ValueError``, as ``json``'s own is).
    """
    check_json_depth(text, where, limit)
    try:
        return json.loads(text)
    except ValueError as exc:  # JSONDecodeError, or bytes that are not UTF-8
        raise InputError(f"{where}: not valid JSON ({exc})") from None
