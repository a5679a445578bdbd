"""A uniformly random allocation routed by the DL-DRL lower model: the baseline a
learned allocation must beat (the tests check that a trained upper layer does)."""

from __future__ import annotations

from collections.abc import Sequence

import torch

from models.adapter import route_allocation
from models.dldrl import normalised_batch
from models.lower.attention_model import AttentionModel, routes_from_actions
from models.lower.subproblems import Layout
from models.problem.checker import evaluate_routes
from models.problem.instance import Instance, Solution


def random_allocation_solve(
    lower: AttentionModel, instances: Sequence[Instance], seed: int = 0, layout: Layout = "compact"
) -> list[Solution]:
    """Each task to a UAV drawn uniformly (``seed``), each UAV routed greedily by ``lower``."""
    gen = torch.Generator().manual_seed(seed)
    out = []
    for inst in instances:
        batch = normalised_batch([inst])
        uav = torch.randint(0, inst.n_uavs, (1, inst.n_tasks), generator=gen)
        routing = route_allocation(
            lower,
            batch.coords,
            batch.prizes,
            batch.route_lengths(),
            uav,
            inst.n_uavs,
            layout,
            batch.end,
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
