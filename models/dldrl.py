"""The two-layer DL-DRL policy and solver.

:class:`DLDRLPolicy` pairs the upper allocation policy with a frozen lower model.
As a REINFORCE policy its cost is minus the tasks the lower layer executes and its
log-likelihood is the upper allocation's only; the lower model stays in eval mode
and gets no gradient. The solver normalises instances, samples K allocations (or
one greedy), routes all B*K*V subsets at once and keeps the best per instance.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn

from models.adapter import route_allocation
from models.lower.attention_model import AttentionModel, routes_from_actions
from models.lower.subproblems import Layout
from models.problem.batching import decode_plan, same_size_chunks
from models.problem.checker import evaluate_routes
from models.problem.instance import InputError, Instance, Solution
from models.problem.normalise import normalise
from models.upper.allocation_model import AllocationPolicy


@dataclass(frozen=True)
class InstanceBatch:
    """B instances of equal N for the upper layer.

    coords: [B, N+1, 2] float64 (depot at 0); prizes: [B, N] float32 as the lower
    model sees them; max_length: [B] float64.
    """

    coords: Tensor
    prizes: Tensor
    max_length: Tensor

    @property
    def size(self) -> int:
        return int(self.coords.shape[0])

    def to(self, device: torch.device | str) -> InstanceBatch:
        return InstanceBatch(
            self.coords.to(device), self.prizes.to(device), self.max_length.to(device)
        )

    def repeat(self, samples: int) -> InstanceBatch:
        return InstanceBatch(
            self.coords.repeat_interleave(samples, 0),
            self.prizes.repeat_interleave(samples, 0),
            self.max_length.repeat_interleave(samples, 0),
        )


def uniform_instance_batch(coords: np.ndarray, max_distance: float) -> InstanceBatch:
    c = torch.as_tensor(coords, dtype=torch.float64)
    return InstanceBatch(
        c,
        torch.ones(c.shape[0], c.shape[1] - 1),
        torch.full((c.shape[0],), float(max_distance), dtype=torch.float64),
    )


@dataclass(frozen=True)
class DLDRLRollout:
    """cost, log_likelihood: [B, S]; uav: [B, S, N] allocations."""

    cost: Tensor
    log_likelihood: Tensor
    uav: Tensor


class DLDRLPolicy(nn.Module):
    """Upper policy + frozen lower model, as one REINFORCE policy of the upper layer."""

    def __init__(
        self, upper: AllocationPolicy, lower: AttentionModel, layout: Layout = "compact"
    ) -> None:
        super().__init__()
        self.upper = upper
        self.lower = lower
        self.layout = layout
        # Not frozen with requires_grad=False: in ITS the lower trainer trains this
        # same module in its own phases. Here it only ever runs under no_grad.
        self.lower.eval()

    def train(self, mode: bool = True) -> DLDRLPolicy:
        self.training = mode
        self.upper.train(mode)
        self.lower.eval()  # the lower layer is frozen while the upper one learns
        return self

    def trainable_parameters(self) -> list[nn.Parameter]:
        return list(self.upper.parameters())

    def forward(
        self,
        batch: InstanceBatch,
        decode: str = "greedy",
        samples: int = 1,
        generator: torch.Generator | None = None,
    ) -> DLDRLRollout:
        alloc = self.upper(batch.coords, decode, samples, generator)
        b, s, n = alloc.uav.shape
        rep = batch.repeat(s) if s > 1 else batch
        routing = route_allocation(
            self.lower,
            rep.coords,
            rep.prizes,
            rep.max_length,
            alloc.uav.view(b * s, n),
            self.upper.n_uavs,
            self.layout,
        )
        return DLDRLRollout(
            cost=-routing.reward.view(b, s).to(alloc.log_likelihood.dtype),
            log_likelihood=alloc.log_likelihood,
            uav=alloc.uav,
        )

    def load_lower(self, state: dict[str, Any]) -> None:
        self.lower.load_state_dict(state)
        self.lower.eval()


def _normalised_batch(instances: Sequence[Instance]) -> InstanceBatch:
    coords, prizes, lengths = [], [], []
    for inst in instances:
        norm, _ = normalise(inst)
        coords.append(np.vstack([norm.depot[None], norm.tasks]))
        top = float(norm.prizes.max()) if norm.n_tasks else 1.0
        prizes.append(norm.prizes / (top if top > 0 else 1.0))
        lengths.append(norm.max_distance)
    return InstanceBatch(
        torch.as_tensor(np.stack(coords)),
        torch.as_tensor(np.stack(prizes), dtype=torch.float32),
        torch.as_tensor(lengths, dtype=torch.float64),
    )


def solve_dldrl(
    upper: AllocationPolicy,
    lower: AttentionModel,
    instances: Sequence[Instance],
    decode: str = "greedy",
    samples: int = 128,
    batch_size: int = 64,
    generator: torch.Generator | None = None,
    layout: Layout = "compact",
    method: str = "dl-drl",
) -> list[Solution]:
    """Allocate with the upper policy (greedy, or best of K samples), route greedily.

    The best of the K complete solutions is kept per instance; the time of a batch
    is shared equally by its instances.
    """
    v = upper.n_uavs
    for inst in instances:
        if inst.n_uavs != v:
            raise InputError(
                f"instance {inst.name!r}: n_uavs is {inst.n_uavs} but the model allocates to "
                f"{v} UAVs; use a model trained for V={inst.n_uavs}"
            )
    k, per_batch = decode_plan(decode, samples, batch_size)
    upper.eval()
    lower.eval()
    device = next(upper.parameters()).device
    out: list[Solution | None] = [None] * len(instances)
    name = method if k == 1 else f"{method}-sampling{k}"
    for chunk in same_size_chunks(instances, per_batch):
        t0 = time.perf_counter()
        batch = _normalised_batch([instances[i] for i in chunk]).to(device)
        b, n = batch.size, batch.coords.shape[1] - 1
        with torch.no_grad():
            alloc = upper(batch.coords, "sample" if k > 1 else "greedy", k, generator)
            rep = batch.repeat(k) if k > 1 else batch
            routing = route_allocation(
                lower,
                rep.coords,
                rep.prizes,
                rep.max_length,
                alloc.uav.view(b * k, n),
                v,
                layout,
            )
        best = routing.reward.view(b, k).argmax(dim=1).cpu()  # [B]
        rows = (torch.arange(b) * k + best)[:, None] * v + torch.arange(v)[None, :]
        rows = rows.reshape(-1)
        rows = rows.to(routing.actions.device)
        routes = routes_from_actions(routing.actions[rows], routing.subproblems.task_ids[rows])
        per_instance = (time.perf_counter() - t0) / len(chunk)
        for j, i in enumerate(chunk):
            inst_routes = routes[j * v : (j + 1) * v]
            objective, lengths = evaluate_routes(instances[i], inst_routes)
            out[i] = Solution(
                instances[i].name,
                name,
                tuple(tuple(r) for r in inst_routes),
                objective,
                lengths,
                per_instance,
            )
    return [s for s in out if s is not None]


def random_allocation_solve(
    lower: AttentionModel, instances: Sequence[Instance], seed: int = 0, layout: Layout = "compact"
) -> list[Solution]:
    """A uniformly random allocation routed by the same lower model (a test baseline)."""
    gen = torch.Generator().manual_seed(seed)
    out = []
    for inst in instances:
        batch = _normalised_batch([inst])
        uav = torch.randint(0, inst.n_uavs, (1, inst.n_tasks), generator=gen)
        routing = route_allocation(
            lower, batch.coords, batch.prizes, batch.max_length, uav, inst.n_uavs, layout
        )
        routes = routes_from_actions(routing.actions, routing.subproblems.task_ids)
        objective, lengths = evaluate_routes(inst, routes)
        out.append(
            Solution(
                inst.name,
                "random-allocation",
                tuple(tuple(r) for r in routes),
                objective,
                lengths,
                0.0,
            )
        )
    return out
