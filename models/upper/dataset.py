"""Datasets of whole instances for the upper layer."""

from __future__ import annotations

import numpy as np
import torch

from models.dldrl import InstanceBatch, uniform_instance_batch
from models.problem.generate import uniform_coords
from models.problem.instance import FloatArray


class UniformInstanceDataset:
    """Uniform U{V}-N{N} instances with unit prizes: coords [M, N+1, 2], depot at 0."""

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
    ) -> UniformInstanceDataset:
        return cls(uniform_coords(seed, 0, count, n_tasks), max_distance, device)

    def __len__(self) -> int:
        return int(self.coords.shape[0])

    def batch(self, idx: np.ndarray) -> InstanceBatch:
        return uniform_instance_batch(self.coords[idx], self.max_distance).to(self.device)
