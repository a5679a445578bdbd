"""Datasets of lower-layer subproblems for the REINFORCE trainer."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

from models.lower.subproblems import (
    Layout,
    Subproblem,
    SubproblemBatch,
    pad_subproblems,
    uniform_batch,
)
from models.problem.generate import uniform_coords
from models.problem.instance import FloatArray


class UniformOPDataset:
    """Uniform OP-n instances with unit prizes: coords [M, n+1, 2], depot at node 0.

    Batches are built on the CPU and moved to ``device``, the policy's device.
    """

    def __init__(
        self, coords: FloatArray, max_distance: float, device: str | torch.device = "cpu"
    ) -> None:
        self.coords = coords
        self.max_distance = max_distance
        self.device = torch.device(device)

    @classmethod
    def generate(
        cls,
        n_tasks: int,
        count: int,
        seed: int,
        max_distance: float = 2.0,
        device: str | torch.device = "cpu",
    ) -> UniformOPDataset:
        return cls(uniform_coords(seed, 0, count, n_tasks), max_distance, device)

    def __len__(self) -> int:
        return int(self.coords.shape[0])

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
