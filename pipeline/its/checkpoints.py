"""What an ITS run's checkpoints hold for ``dldrl solve``, in both executors."""

from __future__ import annotations

from typing import Any

import torch

from models.configs import to_dict
from pipeline.config import ITSRunConfig


def solver_payload(
    config: ITSRunConfig, upper: dict[str, torch.Tensor], lower: dict[str, torch.Tensor]
) -> dict[str, Any]:
    """The part of a checkpoint that ``dldrl solve`` (``load_dldrl_models``) reads."""
    return {
        "layer": "dldrl",
        "run_config": to_dict(config),
        "upper_config": to_dict(config.upper_model),
        "lower_config": to_dict(config.lower_model),
        "upper": upper,
        "lower": lower,
    }
