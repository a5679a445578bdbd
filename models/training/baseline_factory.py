"""Build the REINFORCE baseline a :class:`~models.training.config.BaselineConfig` names."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from models.training.baselines import (
    Baseline,
    ExponentialBaseline,
    RolloutBaseline,
    SharedSampleBaseline,
    WarmupBaseline,
)
from models.training.config import BaselineConfig
from models.training.protocols import Dataset


def build_baseline(
    cfg: BaselineConfig,
    policy: Any,
    make_eval_dataset: Callable[[int], Dataset[Any]],
    batch_size: int = 1024,
    restore_dataset: Callable[[dict[str, Any]], Dataset[Any]] | None = None,
) -> Baseline[Any]:
    """``rollout`` is wrapped in the exponential warm-up, as in Kool's code."""
    if cfg.kind == "exponential":
        return ExponentialBaseline(cfg.exp_beta)
    if cfg.kind == "shared":
        return SharedSampleBaseline(cfg.samples)
    return WarmupBaseline(
        RolloutBaseline(policy, make_eval_dataset, cfg.alpha, batch_size, restore_dataset),
        cfg.warmup_epochs,
        cfg.exp_beta,
    )
