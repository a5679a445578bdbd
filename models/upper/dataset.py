"""Datasets of whole instances for the upper layer."""

from __future__ import annotations

import numpy as np

from models.dldrl import InstanceBatch, uniform_instance_batch
from models.uniform_data import UniformCoords


class UniformInstanceDataset(UniformCoords):
    """Uniform U{V}-N{N} instances with unit prizes, batched for the upper layer."""

    def batch(self, idx: np.ndarray) -> InstanceBatch:
        return uniform_instance_batch(self.coords[idx], self.max_distance).to(self.device)
