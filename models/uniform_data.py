"""Base of the uniform training datasets of both layers: seeded coordinates in memory."""

from __future__ import annotations

from typing import Self

import torch

from models.problem.generate import uniform_coords
from models.problem.instance import FloatArray


class UniformCoords:
    """M uniform instances with unit prizes: coords [M, n+1, 2] float64, depot at 0.

    Subclasses turn a slice of them into their layer's batch type, built on the CPU
    and moved to ``device`` (the policy's device).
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
    ) -> Self:
        return cls(uniform_coords(seed, 0, count, n_tasks), max_distance, device)

    def __len__(self) -> int:
        return int(self.coords.shape[0])
