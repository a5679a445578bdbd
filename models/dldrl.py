"""The two-layer DL-DRL policy and solver.

:class:`DLDRLPolicy` pairs the upper allocation policy with a frozen lower model.
As a REINFORCE policy its cost is minus the tasks the lower layer executes and its
log-likelihood is the upper allocation's only; the lower model stays in eval mode
and gets no gradient. The solver normalises instances, samples K allocations (or
one greedy), routes all B*K*V subsets at once and keeps the best per instance.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, cast

import numpy as np
import torch
from torch import Tensor, nn

from models.adapter import (
    GREEDY_ROUTES,
    LowerDecode,
    route_allocation,
    subproblems_from_allocation,
)
from models.augment import (
    N_SYMMETRIES,
    augment_coords,
    augment_points,
    permute_tasks,
    task_orders,
)
from models.errors import InputError
from models.lower.attention_model import AttentionModel, routes_from_actions
from models.lower.subproblems import Layout, SubproblemBatch
from models.precision import autocast, resolve_precision
from models.problem.batching import decode_plan, same_size_chunks
from models.problem.checker import evaluate_routes, length_limit
from models.problem.instance import Instance, Solution
from models.problem.normalise import normalise
from models.upper.allocation_model import (
    Allocation,
    AllocationPolicy,
    Decode,
    check_temperature,
)
from models.upper.fleet_model import FleetAllocationPolicy

#: Either upper policy: the paper's fixed-V one or the V-agnostic one.
UpperPolicy = AllocationPolicy | FleetAllocationPolicy

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class InstanceBatch:
    """B instances of equal N for the upper layer.

    coords: [B, N+1, 2] float64 (depot at 0); prizes: [B, N] float32 as the lower
    model sees them; max_length: [B] float64 (the longest range); end: [B, 2]
    float64 end depots, or None when routes return to the depot; ranges: [B, V]
    float64 each UAV's range, or None when every UAV flies ``max_length``.
    """

    coords: Tensor
    prizes: Tensor
    max_length: Tensor
    end: Tensor | None = None
    ranges: Tensor | None = None

    @property
    def size(self) -> int:
        return int(self.coords.shape[0])

    def to(self, device: torch.device | str) -> InstanceBatch:
        return self._map(lambda t: t.to(device))

    def repeat(self, samples: int) -> InstanceBatch:
        return self._map(lambda t: t.repeat_interleave(samples, 0))

    def index(self, rows: Tensor) -> InstanceBatch:
        return self._map(lambda t: t[rows])

    def _map(self, f: Callable[[Tensor], Tensor]) -> InstanceBatch:
        return InstanceBatch(
            f(self.coords),
            f(self.prizes),
            f(self.max_length),
            None if self.end is None else f(self.end),
            None if self.ranges is None else f(self.ranges),
        )

    def route_lengths(self) -> Tensor:
        """What bounds each route: [B, V] ranges, or [B] one D per instance."""
        return self.max_length if self.ranges is None else self.ranges


def fleet_size(upper: UpperPolicy, batch: InstanceBatch) -> int:
    """V of ``batch`` for ``upper``: the model's own, or the batch's (V-agnostic)."""
    if isinstance(upper, FleetAllocationPolicy):
        if batch.ranges is None:
            raise ValueError("the V-agnostic model needs each UAV's range (InstanceBatch.ranges)")
        return int(batch.ranges.shape[1])
    return upper.n_uavs


def encode_tasks(upper: UpperPolicy, batch: InstanceBatch) -> Tensor:
    """[B, N, d] task embeddings of ``batch`` (the depot row dropped)."""
    if isinstance(upper, FleetAllocationPolicy):
        return upper.encode(batch.coords, batch.prizes, batch.end)[:, 1:]
    return upper.encode(batch.coords)[:, 1:]


def allocate_tasks(
    upper: UpperPolicy,
    tasks: Tensor,
    batch: InstanceBatch,
    decode: str,
    samples: int,
    generator: torch.Generator | None,
    temperature: float = 1.0,
) -> Allocation:
    """``upper.allocate`` on encoded tasks; the V-agnostic model takes the batch's ranges."""
    if decode not in ("greedy", "sample"):
        raise ValueError(f"decode must be 'greedy' or 'sample', got {decode!r}")
    mode = cast(Decode, decode)
    if isinstance(upper, FleetAllocationPolicy):
        fleet_size(upper, batch)  # a clear error without ranges
        assert batch.ranges is not None
        return upper.allocate(tasks, batch.ranges, mode, samples, generator, temperature)
    return upper.allocate(tasks, mode, samples, generator, temperature)


def uniform_instance_batch(coords: np.ndarray, max_distance: float) -> InstanceBatch:
    c = torch.as_tensor(coords, dtype=torch.float64)
    return InstanceBatch(
        c,
        torch.ones(c.shape[0], c.shape[1] - 1),
        torch.full((c.shape[0],), float(max_distance), dtype=torch.float64),
    )


def allocated_subsets(
    upper: UpperPolicy,
    batch: InstanceBatch,
    decode: str,
    generator: torch.Generator | None,
    layout: Layout = "compact",
) -> SubproblemBatch:
    """One allocation of every instance of ``batch`` (``greedy`` or ``sample``), cut
    into its B*V UAV subsets, each with its UAV's range and the end depot."""
    alloc = allocate_tasks(upper, encode_tasks(upper, batch), batch, decode, 1, generator)
    return subproblems_from_allocation(
        batch.coords,
        batch.prizes,
        batch.route_lengths(),
        alloc.uav[:, 0],
        fleet_size(upper, batch),
        layout,
        batch.end,
    )


@dataclass(frozen=True)
class DLDRLRollout:
    """cost, log_likelihood: [B, S]; uav: [B, S, N] allocations; entropy: [B, S]
    summed over the allocation's steps, in the re-scoring pass only (see
    :class:`~models.upper.allocation_model.Allocation`)."""

    cost: Tensor
    log_likelihood: Tensor
    uav: Tensor
    entropy: Tensor | None = None


class DLDRLPolicy(nn.Module):
    """Upper policy + frozen lower model, as one REINFORCE policy of the upper layer.

    ``temperature``: sampled allocations (the training rollouts) are drawn from, and
    scored by, the policy at this temperature; greedy decodes are unchanged.
    """

    def __init__(
        self,
        upper: UpperPolicy,
        lower: AttentionModel,
        layout: Layout = "compact",
        temperature: float = 1.0,
    ) -> None:
        super().__init__()
        check_temperature(temperature)
        self.upper = upper
        self.lower = lower
        self.layout = layout
        self.temperature = temperature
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
        alloc = allocate_tasks(
            self.upper,
            encode_tasks(self.upper, batch),
            batch,
            decode,
            samples,
            generator,
            self.temperature if decode == "sample" else 1.0,
        )
        b, s, n = alloc.uav.shape
        rep = batch.repeat(s) if s > 1 else batch
        routing = route_allocation(
            self.lower,
            rep.coords,
            rep.prizes,
            rep.route_lengths(),
            alloc.uav.view(b * s, n),
            fleet_size(self.upper, batch),
            self.layout,
            rep.end,
        )
        return DLDRLRollout(
            cost=-routing.reward.view(b, s).to(alloc.log_likelihood.dtype),
            log_likelihood=alloc.log_likelihood,
            uav=alloc.uav,
            entropy=alloc.entropy,
        )

    def load_lower(self, state: dict[str, Any]) -> None:
        self.lower.load_state_dict(state)
        self.lower.eval()


def normalised_batch(instances: Sequence[Instance], ranges: bool = False) -> InstanceBatch:
    """Instances of equal N and V, normalised (:mod:`models.problem.normalise`), with
    prizes scaled to at most 1. End depots are in the batch when any instance has
    one (the others end where they start); each UAV's range when any instance has
    per-UAV ranges, or when ``ranges`` asks for them (the V-agnostic model)."""
    coords, prizes, lengths, ends, fleet = [], [], [], [], []
    for inst in instances:
        norm, _ = normalise(inst)
        coords.append(np.vstack([norm.depot[None], norm.tasks]))
        top = float(norm.prizes.max()) if norm.n_tasks else 1.0
        prizes.append(norm.prizes / (top if top > 0 else 1.0))
        lengths.append(norm.max_distance)
        ends.append(norm.end)
        fleet.append(norm.ranges)
    with_end = any(i.end_depot is not None for i in instances)
    with_ranges = ranges or any(i.uav_ranges is not None for i in instances)
    return InstanceBatch(
        torch.as_tensor(np.stack(coords)),
        torch.as_tensor(np.stack(prizes), dtype=torch.float32),
        torch.as_tensor(lengths, dtype=torch.float64),
        torch.as_tensor(np.stack(ends)) if with_end else None,
        torch.as_tensor(np.stack(fleet)) if with_ranges else None,
    )


def _augmented(batch: InstanceBatch, copies: int, order: Tensor | None) -> InstanceBatch:
    """``copies`` copies of each instance (instance-major), see :mod:`models.augment`."""
    if copies == 1:
        return batch
    prizes = batch.prizes.repeat_interleave(copies, 0)
    return InstanceBatch(
        augment_coords(batch.coords, copies, order),
        prizes if order is None else permute_tasks(prizes, order),
        batch.max_length.repeat_interleave(copies, 0),
        None if batch.end is None else augment_points(batch.end, copies),
        None if batch.ranges is None else batch.ranges.repeat_interleave(copies, 0),
    )


@dataclass(frozen=True)
class _Routed:
    """Routes of R allocation rows, of which only the distinct ones were decoded.

    reward: [R] per allocation row; unique: [R] the decoded row holding row r's
    routes; actions, task_ids: [U*V, T] and [U*V, W] of the decoded rows (CPU).
    """

    reward: Tensor
    unique: Tensor
    actions: Tensor
    task_ids: Tensor


def _route_rows(
    lower: AttentionModel,
    batch: InstanceBatch,
    copy_of_row: Tensor,
    uav: Tensor,
    n_uavs: int,
    layout: Layout,
    dedupe: bool,
    lower_decode: LowerDecode = GREEDY_ROUTES,
    generator: torch.Generator | None = None,
) -> _Routed:
    """Route allocation rows ``uav`` [R, N] of instances ``batch[copy_of_row]``.

    Identical rows of the same instance give identical greedy routes (the lower model
    decodes each subset on its own), so with ``dedupe`` each distinct row is routed
    once. The results do not depend on ``dedupe`` unless ``lower_decode`` samples, when
    identical rows share one draw instead of getting one each.
    """
    r = uav.shape[0]
    rows = torch.arange(r, device=uav.device)
    if dedupe and r > 1:
        key = torch.cat([copy_of_row[:, None], uav], dim=1)
        distinct, inverse = torch.unique(key, dim=0, return_inverse=True)
        if distinct.shape[0] < r:
            copy_of_row, uav, rows = distinct[:, 0], distinct[:, 1:], inverse
    rows_batch = batch.index(copy_of_row)
    routing = route_allocation(
        lower,
        rows_batch.coords,
        rows_batch.prizes,
        rows_batch.route_lengths(),
        uav,
        n_uavs,
        layout,
        rows_batch.end,
        lower_decode,
        generator,
    )
    return _Routed(
        reward=routing.reward[rows].cpu(),
        unique=rows.cpu(),
        actions=routing.actions.cpu(),
        task_ids=routing.subproblems.task_ids.cpu(),
    )


def solve_dldrl(
    upper: UpperPolicy,
    lower: AttentionModel,
    instances: Sequence[Instance],
    decode: str = "greedy",
    samples: int = 128,
    batch_size: int = 64,
    generator: torch.Generator | None = None,
    layout: Layout = "compact",
    method: str = "dl-drl",
    augment: int = 1,
    precision: str = "auto",
    dedupe: bool = True,
    lower_decode: LowerDecode = GREEDY_ROUTES,
) -> list[Solution]:
    """Allocate with the upper policy (greedy, or best of K samples), route each UAV's
    subset greedily (the paper), or keep the best of several routes per subset.

    Args:
        augment: copies of each instance decoded together (:mod:`models.augment`):
            copy k is symmetry ``k % 8`` of the unit square, and copies ``k >= 8``
            also get a random task order from ``generator``. With sampling every copy
            gets K samples, so the best of ``augment * K`` is kept. 1 (default): the
            instance alone. The batch of instances shrinks by ``augment``.
        precision: ``auto`` (bf16 autocast where the hardware supports it, see
            :mod:`models.precision`), ``fp32`` or ``bf16``. Lengths and the
            feasibility mask are float64 in every precision.
        dedupe: route each distinct allocation of an instance once (same result).
        lower_decode: the lower layer's routes per subset (:class:`~models.adapter.LowerDecode`):
            ``augment`` symmetric copies of every subset and ``samples`` sampled
            routes on each, the best route of every UAV kept. Each allocation is then
            ranked by the sum of its UAVs' best routes. The lower model decodes them in
            passes of bounded size (:data:`~models.adapter.ROUTES_PER_PASS`). With
            ``lower_decode.top = M`` every candidate is first routed greedily and only
            the M best get these routes (a two-stage decode).

    The candidates of an instance are ranked by the lower layer's reward; the first
    whose routes are within D on the *original* instance is kept (copy 0 is the
    untouched instance, so one always is, up to the checker's own tolerance). The
    time of a batch is shared equally by its instances.
    """
    agnostic = isinstance(upper, FleetAllocationPolicy)
    for inst in instances:
        if not agnostic and inst.n_uavs != upper.n_uavs:
            v = upper.n_uavs
            raise InputError(
                f"instance {inst.name!r}: n_uavs is {inst.n_uavs} but the model allocates to "
                f"{v} UAVs; use a model trained for V={inst.n_uavs}"
            )
    if isinstance(augment, bool) or not isinstance(augment, int) or augment < 1:
        raise ValueError(f"augment must be an integer >= 1, got {augment!r}")
    k, per_batch = decode_plan(decode, samples, batch_size)
    per_batch = max(1, per_batch // augment)
    upper.eval()
    lower.eval()
    device = next(upper.parameters()).device
    prec = resolve_precision(precision, device)
    out: list[Solution | None] = [None] * len(instances)
    name = method if k == 1 else f"{method}-sampling{k}"
    if augment > 1:
        name = f"{name}-aug{augment}"
    name += lower_decode.suffix
    a = augment
    for chunk in same_size_chunks(instances, per_batch):
        t0 = time.perf_counter()
        batch = normalised_batch([instances[i] for i in chunk], agnostic).to(device)
        b, n = batch.size, batch.coords.shape[1] - 1
        v = instances[chunk[0]].n_uavs
        order = task_orders(b, a, n, generator) if a > N_SYMMETRIES else None
        aug = _augmented(batch, a, None if order is None else order.to(device))
        with torch.inference_mode():
            with autocast(prec, device):
                tasks = encode_tasks(upper, aug)
            # allocate() decodes in fp32 whatever precision the encoder ran in.
            alloc = allocate_tasks(upper, tasks, aug, "sample" if k > 1 else "greedy", k, generator)
            rows = alloc.uav.reshape(b * a * k, n)
            copy_of_row = torch.arange(b * a, device=device).repeat_interleave(k)
            top = lower_decode.top if 0 < lower_decode.top < a * k else a * k
            # Candidates of instance j that get lower_decode's routes: all, or the top
            # best by their greedy routes ([b, top], as candidate numbers c < a*k).
            chosen = torch.arange(a * k).expand(b, a * k)
            with autocast(prec, device):
                if top < a * k:
                    greedy = _route_rows(lower, aug, copy_of_row, rows, v, layout, dedupe)
                    by_greedy = torch.sort(
                        greedy.reward.view(b, a * k), dim=1, descending=True, stable=True
                    )
                    chosen = by_greedy.indices[:, :top]
                    picked = (chosen + a * k * torch.arange(b)[:, None]).reshape(-1).to(device)
                    rows, copy_of_row = rows[picked], copy_of_row[picked]
                routed = _route_rows(
                    lower, aug, copy_of_row, rows, v, layout, dedupe, lower_decode, generator
                )
        # Candidates of each instance, best reward first (ties: lowest copy, sample;
        # with lower_decode.top, the better greedy rank).
        ranked = torch.sort(routed.reward.view(b, top), dim=1, descending=True, stable=True)
        found = [
            _first_feasible(
                instances[i],
                routed,
                j,
                ranked.indices[j].tolist(),
                top,
                None if order is None else [order[j * a + int(c) // k] for c in chosen[j]],
            )
            for j, i in enumerate(chunk)
        ]
        per_instance = (time.perf_counter() - t0) / len(chunk)
        for (routes, objective, lengths), i in zip(found, chunk, strict=True):
            out[i] = Solution(instances[i].name, name, routes, objective, lengths, per_instance)
    return [s for s in out if s is not None]


def _first_feasible(
    instance: Instance,
    routed: _Routed,
    j: int,
    candidates: list[int],
    per_instance: int,
    orders: list[Tensor] | None,
) -> tuple[tuple[tuple[int, ...], ...], float, tuple[float, ...]]:
    """(routes, objective, lengths) of the first candidate of instance ``j`` of the
    chunk within D on ``instance`` (original coordinates). ``orders``: the task order
    of each of the instance's ``per_instance`` candidates' copy, beyond 8 copies.

    A transformed copy can make a route a hair longer in original coordinates than
    the decoder measured; such a candidate is skipped. If none fits (it cannot for
    copy 0 beyond the checker's tolerance), every UAV stays home.
    """
    v = instance.n_uavs
    limits = [length_limit(instance.range_of(u)) for u in range(v)]
    for c in candidates:
        u = int(routed.unique[j * per_instance + c])
        rows = slice(u * v, (u + 1) * v)
        routes = routes_from_actions(routed.actions[rows], routed.task_ids[rows])
        if orders is not None:
            copy_order = orders[c].tolist()
            routes = [[copy_order[t] for t in route] for route in routes]
        objective, lengths = evaluate_routes(instance, routes)
        if all(length <= limit for length, limit in zip(lengths, limits, strict=True)):
            return tuple(tuple(r) for r in routes), objective, lengths
    logger.warning("instance %r: no candidate fits the ranges; every UAV stays home", instance.name)
    empty: tuple[tuple[int, ...], ...] = tuple(() for _ in range(v))
    objective, lengths = evaluate_routes(instance, empty)
    return empty, objective, lengths
