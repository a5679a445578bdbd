"""Solve single-UAV instances (orienteering) with the lower attention model alone.

Instances are normalised (one scale factor for coordinates and D: with
``train_distance``, D becomes the model's training D where the tasks then fit the
unit square, :func:`~models.problem.normalise.normalise_to_range`; without, the
bounding box becomes the unit square), grouped into
batches of equal task count, decoded greedily or best-of-K by sampling (and, with
``augment``, on up to 8 symmetric copies of each instance), and mapped back to the
user's task indices; objective and lengths are recomputed in the
original units by the checker's :func:`evaluate_routes`. The time of a batch is
shared equally by its instances.
"""

from __future__ import annotations

import time
from collections.abc import Sequence

import numpy as np
import torch

from models.augment import N_SYMMETRIES
from models.errors import InputError
from models.lower.attention_model import AttentionModel, routes_from_actions
from models.lower.subproblems import Subproblem, pad_subproblems, symmetric_copies
from models.problem.batching import decode_plan, same_size_chunks
from models.problem.checker import evaluate_routes, length_limit
from models.problem.instance import Instance, Solution
from models.problem.normalise import normalise, normalise_to_range


def to_subproblem(instance: Instance, train_distance: float | None = None) -> Subproblem:
    """The normalised single-UAV subproblem of ``instance`` (prizes scaled to <= 1),
    at range ``train_distance`` where it fits (None: scaled by its extent).

    The model was trained on unit prizes; dividing by the largest prize keeps the
    prize feature in range and does not change which route collects most.
    """
    if train_distance is None:
        norm, _ = normalise(instance)
    else:
        norm, _ = normalise_to_range(instance, train_distance)
    top = float(norm.prizes.max()) if norm.n_tasks else 1.0
    return Subproblem(
        depot=norm.depot,
        tasks=norm.tasks,
        prizes=norm.prizes / (top if top > 0 else 1.0),
        max_distance=norm.max_distance,
        task_ids=np.arange(norm.n_tasks),
    )


def solve_single_uav(
    model: AttentionModel,
    instances: Sequence[Instance],
    decode: str = "greedy",
    samples: int = 1,
    batch_size: int = 256,
    generator: torch.Generator | None = None,
    method: str = "am",
    augment: int = 1,
    train_distance: float | None = None,
) -> list[Solution]:
    """Route each single-UAV instance with ``model``.

    Args:
        decode: ``greedy`` or ``sampling`` (best of ``samples`` sampled routes).
        batch_size: instances per forward pass; with sampling it is divided by
            ``samples`` (and by ``augment``) so memory stays bounded.
        augment: 1-8 symmetric copies of every instance decoded in one batch
            (:mod:`models.augment`); the best route within D on the original
            instance is kept, copy 0 being the instance itself. The attention model
            does not depend on the task order, so task orders add nothing here.
        train_distance: the D ``model`` was trained at; each instance is shown at
            that D where its tasks then fit the unit square (what ``--method am``
            does). None scales each by its bounding box, which shows a subset
            spanning half the square at twice its training D.
    """
    if isinstance(augment, bool) or not isinstance(augment, int):
        raise ValueError(f"augment must be an integer, got {augment!r}")
    if not 1 <= augment <= N_SYMMETRIES:
        raise InputError(
            f"augment for {method} must be 1..{N_SYMMETRIES} (the symmetries of the square; "
            f"the model does not depend on the task order), got {augment}"
        )
    for inst in instances:
        if inst.n_uavs != 1:
            raise InputError(
                f"instance {inst.name!r}: method {method!r} routes one UAV, but n_uavs is "
                f"{inst.n_uavs}; use --method dl-drl for several UAVs"
            )
    k, per_batch = decode_plan(decode, samples, batch_size)
    per_batch = max(1, per_batch // augment)
    name = method if k == 1 else f"{method}-sampling{k}"
    if augment > 1:
        name += f"-aug{augment}"
    out: list[Solution | None] = [None] * len(instances)
    model.eval()
    device = next(model.parameters()).device
    for chunk in same_size_chunks(instances, per_batch):
        t0 = time.perf_counter()
        subs = [to_subproblem(instances[i], train_distance) for i in chunk]
        batch = pad_subproblems(subs).to(device)
        if augment > 1:
            batch = symmetric_copies(batch, augment)
        with torch.no_grad():
            roll = model(batch, "sample" if k > 1 else "greedy", k, generator).best()
        routes = routes_from_actions(roll.actions[:, 0], batch.task_ids)
        prize = (-roll.cost[:, 0]).view(len(chunk), augment).cpu()
        per_instance = (time.perf_counter() - t0) / len(chunk)
        for j, i in enumerate(chunk):
            # Best collected prize first (ties: lowest copy); a copy's route may be a
            # hair longer in original coordinates, so the first that fits D is kept.
            ranked = torch.sort(prize[j], descending=True, stable=True).indices.tolist()
            limit = length_limit(instances[i].max_distance)
            route: list[int] = []
            for c in ranked:
                route = routes[j * augment + c]
                if evaluate_routes(instances[i], [route])[1][0] <= limit:
                    break
            else:
                route = []  # cannot happen for copy 0 beyond the checker's tolerance
            objective, lengths = evaluate_routes(instances[i], [route])
            out[i] = Solution(
                name=instances[i].name,
                method=name,
                routes=(tuple(route),),
                objective=objective,
                route_lengths=lengths,
                time_s=per_instance,
            )
    return [s for s in out if s is not None]
