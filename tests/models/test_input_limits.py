"""The byte and depth caps on input files (models/input_limits.py), on real files.

The depth count is checked by hand on small texts and against the real nesting of
JSON values that ``json`` itself parses; the byte cap on a sparse file over the
default cap (nothing is read), on a small cap set through the environment, and on
``/dev/zero``, which reports no size.
"""

from __future__ import annotations

import json
import random
from pathlib import Path
from typing import Any

import pytest

from models.configs import ConfigError, load_config
from models.errors import InputError
from models.input_limits import (
    DEFAULT_MAX_INPUT_BYTES,
    MAX_BYTES_ENV,
    MAX_JSON_DEPTH,
    check_json_depth,
    json_depth,
    loads_json,
    max_input_bytes,
    read_input_bytes,
    read_input_text,
)
from models.training.config import PretrainConfig
from pipeline.evaluation.grid import load_grid


@pytest.mark.parametrize(
    ("text", "depth"),
    [
        ("1", 0),
        ('"[[[["', 0),  # brackets inside a string do not nest
        ("[]", 1),
        ("[[1], [2], {}]", 2),
        ('{"a": "]]]]", "b": [[{}]]}', 4),
        ('{"a\\"[[": [1]}', 2),  # an escaped quote does not end the string
        ('["\\\\", [[]]]', 3),  # an escaped backslash does end it
        ("[[[", 3),  # truncated: the parser fails at the end, after 3 levels
        ("]]][[", 0),  # the parser fails at the first ']'
    ],
)
def test_the_depth_by_hand(text: str, depth: int) -> None:
    assert json_depth(text) == depth
    assert json_depth(text.encode()) == depth


def _nested(rng: random.Random, depth: int) -> Any:
    """A random JSON value exactly ``depth`` levels deep, strings full of brackets."""
    if depth == 0:
        return rng.choice([1, 2.5, None, True, '"]]{[', 'a\\b"[', "]"])
    inner = [_nested(rng, rng.randrange(depth)) for _ in range(rng.randrange(3))]
    inner.insert(rng.randrange(len(inner) + 1), _nested(rng, depth - 1))
    if rng.random() < 0.5:
        return inner
    return {f"k{i}[": v for i, v in enumerate(inner)}


def _real_depth(value: Any) -> int:
    if isinstance(value, list):
        return 1 + max((_real_depth(v) for v in value), default=0)
    if isinstance(value, dict):
        return 1 + max((_real_depth(v) for v in value.values()), default=0)
    return 0


def test_the_depth_is_the_parsers_on_random_values() -> None:
    rng = random.Random(0)
    for _ in range(300):
        text = json.dumps(_nested(rng, rng.randrange(12)))
        assert json_depth(text) == _real_depth(json.loads(text)), text


def test_the_cap_is_inclusive_and_names_the_place() -> None:
    at_cap = "[" * MAX_JSON_DEPTH + "]" * MAX_JSON_DEPTH
    check_json_depth(at_cap, "x.json")
    assert loads_json(at_cap, "x.json") is not None
    over = "[" * (MAX_JSON_DEPTH + 1) + "]" * (MAX_JSON_DEPTH + 1)
    with pytest.raises(
        InputError, match=r"^x\.json, line 3: JSON nested 33 levels deep, more than"
    ):
        check_json_depth(over, "x.json, line 3")
    deep = "[" * 100_000 + "]" * 100_000
    with pytest.raises(InputError, match="100000 levels deep, more than the cap of 32"):
        loads_json(deep, "deep.json")  # no RecursionError: json never sees it
    with pytest.raises(InputError, match="not valid JSON"):
        loads_json('{"a": }', "bad.json")


def test_a_sparse_file_over_the_default_cap_is_refused_unread(tmp_path: Path) -> None:
    path = tmp_path / "huge.json"
    with path.open("wb") as f:
        f.truncate(DEFAULT_MAX_INPUT_BYTES + 1)  # a hole: no byte is written, none read
    assert max_input_bytes() == DEFAULT_MAX_INPUT_BYTES == 256 * 2**20
    with pytest.raises(InputError) as info:
        read_input_text(path)
    message = str(info.value)
    assert message.startswith(f"{path}: the file is {DEFAULT_MAX_INPUT_BYTES + 1} bytes")
    assert f"more than the {DEFAULT_MAX_INPUT_BYTES}-byte cap" in message
    assert MAX_BYTES_ENV in message


def test_the_cap_from_the_environment(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = tmp_path / "a.json"
    path.write_bytes(b'{"x": 1}')  # 8 bytes
    monkeypatch.setenv(MAX_BYTES_ENV, "8")
    assert read_input_text(path) == '{"x": 1}'  # exactly at the cap
    monkeypatch.setenv(MAX_BYTES_ENV, "7")
    with pytest.raises(InputError, match=r"the file is 8 bytes, more than the 7-byte cap"):
        read_input_text(path)
    for bad in ("-1", "0", "lots", "1e6"):
        monkeypatch.setenv(MAX_BYTES_ENV, bad)
        with pytest.raises(InputError, match=rf"\${MAX_BYTES_ENV} must be a whole number"):
            read_input_text(path)


def test_a_device_without_a_size_is_read_no_further_than_the_cap() -> None:
    with pytest.raises(InputError, match=r"^/dev/zero: the file is longer than that, more than"):
        read_input_bytes("/dev/zero", limit=4096)


def test_text_is_utf8_with_universal_newlines(tmp_path: Path) -> None:
    path = tmp_path / "t.jsonl"
    path.write_bytes(b'{"a": 1}\r\n{"b": 2}\r{"c": 3}\n')
    assert read_input_text(path) == path.read_text(encoding="utf-8")
    path.write_bytes(b'{"name": "caf\xe9"}')
    with pytest.raises(InputError, match=r"not UTF-8 text \(invalid continuation byte at byte"):
        read_input_text(path)


def test_deep_toml_configs_are_refused_by_name(tmp_path: Path) -> None:
    config = tmp_path / "deep.toml"
    config.write_text("x = " + "[" * 5000 + "]" * 5000 + "\n", encoding="utf-8")
    with pytest.raises(ConfigError, match=r"deep\.toml' nests arrays too deeply to parse"):
        load_config(config, PretrainConfig)
    with pytest.raises(ConfigError, match=r"deep\.toml' nests arrays too deeply to parse"):
        load_grid(config)


def test_oversized_toml_configs_are_refused_by_name(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    config = tmp_path / "big.toml"
    config.write_text("# " + "x" * 100 + "\n", encoding="utf-8")
    monkeypatch.setenv(MAX_BYTES_ENV, "50")
    with pytest.raises(ConfigError, match=r"cannot be read: .*big\.toml: the file is 103 bytes"):
        load_config(config, PretrainConfig)
    with pytest.raises(ConfigError, match=r"cannot be read: .*big\.toml: the file is 103 bytes"):
        load_grid(config)
