"""Typed TOML configs: shipped files load, bad files fail naming the key, configs are values."""

from __future__ import annotations

import dataclasses
import math
import pickle
import tomllib
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from models.configs import ConfigError, flatten, from_dict, load_config, to_dict
from models.errors import InputError
from models.lower.attention_model import LowerModelConfig
from models.training.config import BaselineConfig, PretrainConfig, ProblemConfig, TrainConfig
from models.training.reinforce import OptimConfig

CONFIGS = Path(__file__).resolve().parents[2] / "configs"
# The pretraining configs; other files (ITS runs) load into other config classes.
SHIPPED = sorted(CONFIGS.glob("pretrain_*.toml"))


def write(tmp_path: Path, text: str, name: str = "run.toml") -> Path:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def config_error(tmp_path: Path, text: str) -> str:
    with pytest.raises(ConfigError) as info:
        load_config(write(tmp_path, text), PretrainConfig)
    return str(info.value)


# ---------------------------------------------------------------- shipped files


def test_the_shipped_configs_are_found() -> None:
    assert {p.name for p in SHIPPED} >= {
        "pretrain_op20.toml",
        "pretrain_op20_shared.toml",
        "pretrain_op20_tiny.toml",
    }


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.name)
def test_every_shipped_config_loads_with_every_value_it_sets(path: Path) -> None:
    cfg = load_config(path, PretrainConfig)
    assert isinstance(cfg, PretrainConfig)
    raw = tomllib.loads(path.read_text(encoding="utf-8"))
    assert raw, "an empty config file tests nothing"
    for section, values in raw.items():
        for key, value in values.items():
            assert getattr(getattr(cfg, section), key) == value, (section, key)


def test_shipped_shared_config_values() -> None:
    cfg = load_config(CONFIGS / "pretrain_op20_shared.toml", PretrainConfig)
    assert cfg.baseline.kind == "shared"
    assert cfg.baseline.samples == 8
    assert cfg.train.batch_size == 512
    assert cfg.train.threads == 2
    assert cfg.optim == OptimConfig(lr=1e-4, lr_decay=1.0, max_grad_norm=1.0)
    # unset sections keep the paper's architecture
    assert cfg.lower_model == LowerModelConfig()


def test_an_empty_file_is_the_default_config(tmp_path: Path) -> None:
    assert load_config(write(tmp_path, ""), PretrainConfig) == PretrainConfig()


def test_an_integer_for_a_float_field_becomes_a_float(tmp_path: Path) -> None:
    cfg = load_config(write(tmp_path, "[optim]\nlr = 1\n"), PretrainConfig)
    assert cfg.optim.lr == 1.0
    assert type(cfg.optim.lr) is float


def test_flatten_names_every_field() -> None:
    flat = flatten(PretrainConfig())
    assert flat["train.epochs"] == 100
    assert flat["baseline.kind"] == "rollout"
    assert flat["lower_model.embed_dim"] == 128
    cfg = PretrainConfig()
    sections = [getattr(cfg, f.name) for f in dataclasses.fields(cfg)]
    assert len(flat) == sum(len(dataclasses.fields(s)) for s in sections)


# ---------------------------------------------------------------- unknown keys and types


def test_unknown_top_level_section_is_an_error(tmp_path: Path) -> None:
    msg = config_error(tmp_path, "[trian]\nepochs = 3\n")
    assert "run.toml" in msg
    assert "trian" in msg


def test_unknown_key_inside_a_section_names_section_and_key(tmp_path: Path) -> None:
    msg = config_error(tmp_path, "[train]\nepoch = 3\n")
    assert "run.toml.train" in msg
    assert "'epoch'" in msg
    assert "epochs" in msg  # the allowed keys are listed


def test_from_dict_rejects_unknown_keys_with_the_given_location() -> None:
    with pytest.raises(ConfigError, match=r"here\.optim: unknown key\(s\) \['momentum'\]"):
        from_dict(PretrainConfig, {"optim": {"momentum": 0.9}}, "here")


@pytest.mark.parametrize(
    ("text", "where"),
    [
        ('[train]\nepochs = "3"\n', "run.toml.train.epochs"),
        ("[train]\nepochs = true\n", "run.toml.train.epochs"),
        ("[train]\nepochs = 3.0\n", "run.toml.train.epochs"),
        ('[optim]\nlr = "1e-3"\n', "run.toml.optim.lr"),
        ("[optim]\nlr = false\n", "run.toml.optim.lr"),
        ("[baseline]\nkind = 3\n", "run.toml.baseline.kind"),
        ("[train]\ndevice = 0\n", "run.toml.train.device"),
        ("train = 3\n", "run.toml.train"),
    ],
)
def test_wrong_types_name_the_key(tmp_path: Path, text: str, where: str) -> None:
    assert config_error(tmp_path, text).startswith(f"{where}:")


# ---------------------------------------------------------------- invalid values


@pytest.mark.parametrize(
    ("text", "field"),
    [
        ("[optim]\nlr = 0\n", "lr"),
        ("[optim]\nlr = -1e-4\n", "lr"),
        ("[optim]\nlr = nan\n", "lr"),
        ("[optim]\nlr_decay = 1.5\n", "lr_decay"),
        ("[optim]\nmax_grad_norm = 0\n", "max_grad_norm"),
        ("[optim]\nmax_grad_norm = nan\n", "max_grad_norm"),
        ("[train]\nepochs = 0\n", "epochs"),
        ("[train]\nbatch_size = -1\n", "batch_size"),
        ("[train]\nthreads = -1\n", "threads"),
        ('[train]\nlayout = "dense"\n', "layout"),
        ('[train]\ndevice = "tpu"\n', "device"),
        ('[train]\ndevice = "cudax"\n', "device"),
        ('[train]\ndevice = "cuda:"\n', "device"),
        ('[baseline]\nkind = "greedy"\n', "kind"),
        ("[baseline]\nalpha = 1.0\n", "alpha"),
        ("[baseline]\neval_size = 1\n", "eval_size"),
        ('[baseline]\nkind = "shared"\nsamples = 1\n', "samples"),
        ("[problem]\nn_tasks = 0\n", "n_tasks"),
        ("[problem]\nmax_distance = inf\n", "max_distance"),
        ("[lower_model]\nembed_dim = 30\nn_heads = 4\n", "n_heads"),
        ("[lower_model]\ntanh_clip = nan\n", "tanh_clip"),
        ("[lower_model]\ntanh_clip = inf\n", "tanh_clip"),
    ],
)
def test_invalid_values_name_the_field(tmp_path: Path, text: str, field: str) -> None:
    msg = config_error(tmp_path, text)
    assert msg.startswith("run.toml."), msg
    assert field in msg, msg


def test_valid_device_names_parse(tmp_path: Path) -> None:
    # Only the syntax is checked here; availability is checked when a run starts.
    for device in ("cpu", "cuda", "cuda:1"):
        cfg = load_config(write(tmp_path, f'[train]\ndevice = "{device}"\n'), PretrainConfig)
        assert cfg.train.device == device


def test_the_dataclasses_validate_without_the_loader() -> None:
    with pytest.raises(ValueError, match="epochs"):
        TrainConfig(epochs=0)
    with pytest.raises(ValueError, match="lr"):
        OptimConfig(lr=0.0)
    with pytest.raises(ValueError, match="max_grad_norm"):
        OptimConfig(max_grad_norm=math.nan)


# ---------------------------------------------------------------- unreadable files


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="does not exist") as info:
        load_config(tmp_path / "nope.toml", PretrainConfig)
    assert "nope.toml" in str(info.value)


def test_invalid_toml(tmp_path: Path) -> None:
    path = write(tmp_path, "[train\nepochs = 3\n", "broken.toml")
    with pytest.raises(ConfigError, match="not valid TOML") as info:
        load_config(path, PretrainConfig)
    assert "broken.toml" in str(info.value)


def test_duplicate_key_is_invalid_toml(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config(write(tmp_path, "[train]\nepochs = 3\nepochs = 4\n"), PretrainConfig)


@pytest.mark.parametrize("make", ["directory", "under_a_file", "not_utf8"])
def test_unreadable_paths(tmp_path: Path, make: str) -> None:
    if make == "directory":
        path = tmp_path / "dir.toml"
        path.mkdir()
    elif make == "under_a_file":
        path = write(tmp_path, "") / "x.toml"  # NotADirectoryError
    else:
        path = tmp_path / "latin1.toml"
        path.write_bytes(b"# caf\xe9\n")
    with pytest.raises(ConfigError, match="cannot be read"):
        load_config(path, PretrainConfig)


def test_config_error_is_an_input_error() -> None:
    assert issubclass(ConfigError, InputError)
    assert issubclass(ConfigError, ValueError)


# ---------------------------------------------------------------- configs are values


def test_configs_are_frozen() -> None:
    cfg = PretrainConfig()
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.train.epochs = 3  # type: ignore[misc]
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.train = TrainConfig()  # type: ignore[misc]
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.lower_model.embed_dim = 64  # type: ignore[misc]
    assert cfg.train.epochs == 100


configs = st.builds(
    PretrainConfig,
    problem=st.builds(
        ProblemConfig,
        n_tasks=st.integers(1, 200),
        max_distance=st.floats(0.1, 10.0),
    ),
    lower_model=st.sampled_from([4, 8]).flatmap(
        lambda heads: st.builds(
            LowerModelConfig,
            embed_dim=st.integers(1, 32).map(lambda k: k * heads),
            n_heads=st.just(heads),
            n_layers=st.integers(1, 6),
            ff_hidden=st.integers(1, 1024),
            tanh_clip=st.floats(0.5, 50.0),
        )
    ),
    optim=st.builds(
        OptimConfig,
        lr=st.floats(1e-6, 1e-1),
        lr_decay=st.floats(0.5, 1.0),
        max_grad_norm=st.floats(0.1, 10.0),
    ),
    baseline=st.builds(
        BaselineConfig,
        kind=st.sampled_from(["rollout", "exponential", "shared"]),
        alpha=st.floats(0.001, 0.5),
        warmup_epochs=st.integers(1, 5),
        exp_beta=st.floats(0.0, 0.99),
        eval_size=st.integers(2, 20_000),
        samples=st.integers(2, 64),
    ),
    train=st.builds(
        TrainConfig,
        epochs=st.integers(1, 10_000),
        epoch_size=st.integers(1, 10**7),
        batch_size=st.integers(1, 4096),
        seed=st.integers(0, 2**31 - 1),
        device=st.sampled_from(["cpu", "cuda", "cuda:3"]),
        threads=st.integers(0, 64),
        layout=st.sampled_from(["compact", "nslot"]),
    ),
)


@settings(max_examples=30)
@given(cfg=configs)
def test_to_dict_from_dict_and_pickle_round_trips(cfg: PretrainConfig) -> None:
    assert from_dict(PretrainConfig, to_dict(cfg)) == cfg
    back = pickle.loads(pickle.dumps(cfg))
    assert back == cfg
    assert to_dict(back) == to_dict(cfg)
    assert type(back.train) is TrainConfig


def test_a_loaded_file_round_trips_through_to_dict(tmp_path: Path) -> None:
    cfg = load_config(CONFIGS / "pretrain_op20.toml", PretrainConfig)
    assert from_dict(PretrainConfig, to_dict(cfg), "checkpoint.train_config") == cfg
    assert cfg != PretrainConfig()  # the file changes something, so equality is not vacuous
