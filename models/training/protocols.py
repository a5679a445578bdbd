"""What the REINFORCE trainer needs from a policy and its data (both layers fit)."""

from __future__ import annotations

from typing import Any, Protocol, TypeVar

import numpy as np
import torch
from torch import Tensor

BatchT = TypeVar("BatchT")
BatchT_co = TypeVar("BatchT_co", covariant=True)
BatchT_contra = TypeVar("BatchT_contra", contravariant=True)


class RolloutLike(Protocol):
    @property
    def cost(self) -> Tensor:  # [B, S]
        ...

    @property
    def log_likelihood(self) -> Tensor:  # [B, S]
        ...


class Policy(Protocol[BatchT_contra]):
    """A policy decodes S solutions per instance and reports their costs."""

    training: bool

    def __call__(
        self,
        batch: BatchT_contra,
        decode: str = ...,
        samples: int = ...,
        generator: torch.Generator | None = ...,
    ) -> RolloutLike: ...

    def train(self, mode: bool = ...) -> Any: ...

    def eval(self) -> Any: ...

    def parameters(self) -> Any: ...

    def state_dict(self) -> dict[str, Any]: ...

    def load_state_dict(self, state: dict[str, Any]) -> Any: ...


class Dataset(Protocol[BatchT_co]):
    """A fixed set of instances that can be sliced into batches."""

    def __len__(self) -> int: ...

    def batch(self, idx: np.ndarray) -> BatchT_co:
        """The batch of the instances at ``idx`` ([k] int64)."""
        ...
