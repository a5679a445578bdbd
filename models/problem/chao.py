"""Chao, Golden and Wasil's team orienteering files (the TOP benchmark) as instances.

The format (plain text, whitespace-separated)::

    n 100        # nodes, start and end included
    m 3          # vehicles
    tmax 50.0    # each route's maximum length
    x y score    # n lines: the first node is the start, the last the end

Task k (0-based) is file node k + 1, so the tasks are the n - 2 middle lines in
file order; their scores are the prizes. The start and end nodes' scores must be
0 (a score there could never be collected by a route that only passes through).
Every problem raises :class:`~models.errors.InputError` naming the file and line.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

from models.errors import InputError
from models.input_limits import read_input_text
from models.problem.instance import Instance

_HEADER = ("n", "m", "tmax")


def _header(lines: list[tuple[int, str]], path: Path) -> tuple[int, int, float, int]:
    """``(n, m, tmax, index of the first node line)`` from the three header lines."""
    values: dict[str, str] = {}
    for pos, key in enumerate(_HEADER):
        if pos >= len(lines):
            raise InputError(f"{path}: missing header line '{key} <value>' (line {pos + 1})")
        lineno, text = lines[pos]
        parts = text.split()
        if len(parts) != 2 or parts[0].lower() != key:
            raise InputError(f"{path}, line {lineno}: expected '{key} <value>', got {text!r}")
        values[key] = parts[1]
    try:
        n = int(values["n"])
        m = int(values["m"])
    except ValueError:
        raise InputError(f"{path}: header 'n' and 'm' must be integers") from None
    try:
        tmax = float(values["tmax"])
    except ValueError:
        raise InputError(
            f"{path}: header 'tmax' must be a number, got {values['tmax']!r}"
        ) from None
    if n < 2:
        raise InputError(f"{path}: header 'n' must be >= 2 (a start and an end node), got {n}")
    if m < 1:
        raise InputError(f"{path}: header 'm' (vehicles) must be >= 1, got {m}")
    if not (math.isfinite(tmax) and tmax > 0):
        raise InputError(f"{path}: header 'tmax' must be finite and > 0, got {values['tmax']}")
    return n, m, tmax, len(_HEADER)


def load_chao(path: str | os.PathLike[str]) -> Instance:
    """The instance of one Chao TOP file, named after the file's stem (``p4.2.a``).

    Raises:
        InputError: for a malformed file, naming the file and line.
        FileNotFoundError, IsADirectoryError, PermissionError: from opening ``path``.
    """
    p = Path(path)
    text = read_input_text(p)  # within the byte cap (models/input_limits.py), UTF-8
    lines = [(i, line.strip()) for i, line in enumerate(text.splitlines(), 1) if line.strip()]
    n, m, tmax, first = _header(lines, p)
    nodes = lines[first:]
    if len(nodes) != n:
        raise InputError(f"{p}: header says n = {n} nodes but the file has {len(nodes)} node lines")
    rows = np.empty((n, 3))
    for k, (lineno, line) in enumerate(nodes):
        parts = line.split()
        try:
            row = [float(v) for v in parts]
        except ValueError:
            row = []
        if len(row) != 3 or not all(math.isfinite(v) for v in row):
            raise InputError(f"{p}, line {lineno}: expected 'x y score' numbers, got {line!r}")
        if row[2] < 0:
            raise InputError(f"{p}, line {lineno}: score must be >= 0, got {parts[2]}")
        rows[k] = row
    for k, label in ((0, "start"), (n - 1, "end")):
        if rows[k, 2] != 0:
            raise InputError(
                f"{p}, line {nodes[k][0]}: the {label} node's score must be 0, got {rows[k, 2]:g}"
            )
    return Instance(
        depot=rows[0, :2],
        tasks=rows[1:-1, :2],
        n_uavs=m,
        max_distance=tmax,
        prizes=rows[1:-1, 2],
        name=p.stem,
        end_depot=rows[-1, :2],
    )


def is_chao_path(path: str | os.PathLike[str]) -> bool:
    """Whether ``path`` names a Chao TOP file (by its ``.txt`` suffix)."""
    return Path(path).suffix.lower() == ".txt"
