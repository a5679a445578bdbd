"""Model weights read from checkpoint files, checked against the architecture asked for.

The pure core builds models from weights it is given; this module is where those
weights come from when a config names a file: ``lower_init`` and ``upper_init`` of
an ITS run, the ``--model`` of ``dldrl solve``. Every mismatch is a
:class:`~storage.checkpoints.CheckpointError` naming the file.

A lower layer routes well only at the range it was trained at, so
:func:`load_lower_router` also gives that D (the problem's ``max_distance`` in the
checkpoint's run or training config), for ``dldrl solve --method am`` to show
every instance at it.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any

import torch

from models.configs import from_dict
from models.lower.attention_model import AttentionModel, LowerModelConfig
from models.problem.normalise import DEFAULT_TRAIN_DISTANCE
from models.training.config import TrainingSetup
from models.upper.allocation_model import UpperModelConfig
from storage.checkpoints import CheckpointError, load_checkpoint

Weights = dict[str, torch.Tensor]


def load_lower_model(path: str | Path, device: str = "cpu") -> AttentionModel:
    """The lower model of a (training or exported) checkpoint, in eval mode.

    A DL-DRL solver checkpoint (layer "dldrl") gives its lower layer: a lower model
    trained inside ITS routes the subsets an upper policy makes, which is a better
    start for another fleet size than one pretrained on uniform OP20.
    """
    return _lower_model(load_checkpoint(path, device), path, device)


def load_lower_router(path: str | Path, device: str = "cpu") -> tuple[AttentionModel, float]:
    """The lower model of checkpoint ``path`` (as :func:`load_lower_model`) and the
    range D of the instances it was trained on.

    D is the problem's ``max_distance``: ``run_config`` for a DL-DRL checkpoint,
    ``train_config`` for a pretrained lower layer; a file that records neither (an
    older or hand-made one) gets :data:`DEFAULT_TRAIN_DISTANCE`, the D of every
    shipped model. An ITS run on a stored instance set records the D of its
    pretraining only (its instances keep their own).
    """
    ckpt = load_checkpoint(path, device)
    return _lower_model(ckpt, path, device), _train_distance(ckpt, path)


def _train_distance(ckpt: dict[str, Any], path: str | Path) -> float:
    config = ckpt.get("run_config") or ckpt.get("train_config")
    problem = config.get("problem") if isinstance(config, dict) else None
    if not isinstance(problem, dict) or "max_distance" not in problem:
        return DEFAULT_TRAIN_DISTANCE
    d = problem["max_distance"]
    if isinstance(d, bool) or not isinstance(d, int | float) or not (math.isfinite(d) and d > 0):
        raise CheckpointError(f"{path}: problem.max_distance must be a number > 0, got {d!r}")
    return float(d)


def _lower_model(ckpt: dict[str, Any], path: str | Path, device: str) -> AttentionModel:
    if ckpt.get("layer") == "dldrl" and "lower_config" in ckpt and "lower" in ckpt:
        ckpt = {"layer": "lower", "model_config": ckpt["lower_config"], "model": ckpt["lower"]}
    if ckpt.get("layer") != "lower":
        raise CheckpointError(
            f"{path}: not a lower-layer or DL-DRL checkpoint (layer={ckpt.get('layer')!r})"
        )
    if "model_config" not in ckpt or "model" not in ckpt:
        raise CheckpointError(f"{path}: lower-layer checkpoint without 'model_config' or 'model'")
    cfg = from_dict(LowerModelConfig, ckpt["model_config"], "checkpoint.model_config")
    model = AttentionModel(cfg).to(device)
    try:
        model.load_state_dict(ckpt["model"])
    except RuntimeError as exc:  # missing, unexpected or mis-shaped weights
        # torch lists every key on its own line; the command line reports one line.
        detail = " ".join(str(exc).split())
        if len(detail) > 300:
            detail = detail[:300] + " ..."
        raise CheckpointError(f"{path}: weights do not fit its model_config: {detail}") from None
    return model.eval()


def load_upper_weights(path: str, model: UpperModelConfig) -> Weights:
    """The upper weights of DL-DRL checkpoint ``path``, which must fit ``model``; a
    V-agnostic ``model`` also starts from a paper model of the same encoder (any V:
    :func:`~models.training.layers.build_models` then takes its encoder only)."""
    ckpt = load_checkpoint(path)
    if ckpt.get("layer") != "dldrl" or "upper" not in ckpt or "upper_config" not in ckpt:
        raise CheckpointError(
            f"upper_init {path}: not a DL-DRL checkpoint (layer={ckpt.get('layer')!r})"
        )
    found = from_dict(UpperModelConfig, ckpt["upper_config"], f"upper_init {path}")
    if model.kind == "fleet" and found.kind == "paper":
        found = dataclasses.replace(found, kind="fleet", n_uavs=model.n_uavs)
    if found != model:
        raise CheckpointError(
            f"upper_init {path}: its architecture {found} differs from upper_model {model}"
        )
    weights: Weights = ckpt["upper"]
    return weights


def init_weights(setup: TrainingSetup) -> tuple[Weights | None, Weights | None]:
    """(lower, upper) starting weights that ``setup.lower_init``/``upper_init`` name,
    or None for a layer that starts from its seeded initialisation."""
    lower = upper = None
    if setup.lower_init:
        model = load_lower_model(setup.lower_init, setup.device)
        found = model.config
        if setup.lower_model.mission and not found.mission:  # build_models adds the end columns
            found = dataclasses.replace(found, mission=True)
        if found != setup.lower_model:
            raise CheckpointError(
                f"lower_init {setup.lower_init}: its architecture {model.config} differs "
                f"from lower_model {setup.lower_model}"
            )
        lower = model.state_dict()
    if setup.upper_init:
        upper = load_upper_weights(setup.upper_init, setup.upper_model)
    return lower, upper
