"""Datasets of lower-layer subproblems for the REINFORCE trainer."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from models.lower.subproblems import (
    Layout,
    Subproblem,
    SubproblemBatch,
    pad_subproblems,
    uniform_batch,
)
from models.uniform_data import UniformCoords


class UniformOPDataset(UniformCoords):
    """Uniform OP-n instances with unit prizes, batched as lower-layer subproblems."""

    def batch(self, idx: np.ndarray) -> SubproblemBatch:
        return uniform_batch(self.coords[idx], self.max_distance).to(self.device)


class SubproblemDataset:
    """Ragged UAV subsets (the lower layer's DL-DRL training data), padded per batch."""

    def __init__(
        self, subs: Sequence[Subproblem], layout: Layout = "compact", n_slots: int | None = None
    ) -> None:
        self.subs = list(subs)
        self.layout = layout
        self.n_slots = n_slots

    def __len__(self) -> int:
        return len(self.subs)

    def batch(self, idx: np.ndarray) -> SubproblemBatch:
        return pad_subproblems([self.subs[i] for i in idx], self.layout, self.n_slots)


class OnDevice:
    """A dataset of subsets whose batches are moved to the training device."""

    def __init__(self, data: SubproblemDataset, device: str) -> None:
        self.data, self.device = data, device

    def __len__(self) -> int:
        return len(self.data)

    def batch(self, idx: np.ndarray) -> SubproblemBatch:
        return self.data.batch(idx).to(self.device)
