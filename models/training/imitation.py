"""Imitation of a teacher's solutions: teacher-forced cross-entropy for each layer.

REINFORCE on a CPU learns little per hour: one gradient step needs sampled rollouts
of both layers, a reward and a baseline rollout. A teacher's solution says directly
what each decision should have been, so a step is one teacher-forced pass and the
signal is dense (one target per task, or per route step).

- **Upper layer** (:func:`upper_imitation_loss`): the cross-entropy of each task's
  teacher UAV under the allocation policy, all N steps at once
  (:meth:`AllocationPolicy.step_log_probs`: step t's context is the teacher's own
  allocation of tasks < t). UAV names are aligned first (:mod:`models.training.labels`):
  ``policy`` renames the teacher's UAVs to match the policy's own greedy allocation
  (one Hungarian assignment per instance); ``permutation`` scores every one of the
  V! renamings and keeps the cheapest per instance. Tasks no route visits are either
  left out of the loss (``mask``: in the contexts they keep the policy's own greedy
  UAV, so no fake label shapes the other steps) or labelled with the UAV of their
  nearest visited task (``nearest``).
- **Lower layer** (:func:`lower_imitation_loss`): the cross-entropy of the route's
  node sequence, including the final return to the depot (a route must also learn
  when to stop). A route and its reverse are equally long, so ``better`` trains on
  whichever direction the model already finds likelier and ``both`` on the two;
  with an end depot only the given direction is valid. Each row is shown under a
  random one of the unit square's 8 symmetries (augmentation), which keep every
  distance and so every route's feasibility.

:class:`~models.training.imitation_trainer.ImitationTrainer` (re-exported here)
trains either loss; :func:`upper_loss_fn` and :func:`lower_loss_fn` are its loss
functions over stored labels.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import torch
from torch import Tensor

from models.augment import N_SYMMETRIES, symmetry
from models.lower.attention_model import AttentionModel
from models.lower.subproblems import Subproblem, SubproblemBatch, pad_subproblems
from models.training.imitation_trainer import ImitationStats, ImitationTrainer, LossFn
from models.training.labels import (
    align_to_reference,
    allocation_from_routes,
    fill_unvisited,
    relabelings,
    route_slots,
)
from models.training.reinforce import OptimConfig
from models.upper.allocation_model import AllocationPolicy

__all__ = [
    "ALIGNS",
    "DIRECTIONS",
    "UNVISITED",
    "ImitationSettings",
    "ImitationStats",
    "ImitationTrainer",
    "LowerImitation",
    "LowerLabels",
    "UpperImitation",
    "UpperLabels",
    "lower_imitation_loss",
    "lower_loss_fn",
    "reversed_routes",
    "teacher_subsets",
    "upper_imitation_loss",
    "upper_loss_fn",
]

Align = Literal["policy", "permutation"]
Unvisited = Literal["mask", "nearest"]
Direction = Literal["better", "both", "given"]
ALIGNS: tuple[Align, ...] = ("policy", "permutation")
UNVISITED: tuple[Unvisited, ...] = ("mask", "nearest")
DIRECTIONS: tuple[Direction, ...] = ("better", "both", "given")


@dataclass(frozen=True)
class UpperImitation:
    """How the upper layer imitates: UAV alignment and what unvisited tasks get."""

    align: Align = "policy"
    unvisited: Unvisited = "mask"

    def __post_init__(self) -> None:
        if self.align not in ALIGNS:
            raise ValueError(f"imitate: align must be one of {ALIGNS}, got {self.align!r}")
        if self.unvisited not in UNVISITED:
            raise ValueError(
                f"imitate: unvisited must be one of {UNVISITED}, got {self.unvisited!r}"
            )


@dataclass(frozen=True)
class LowerImitation:
    """How the lower layer imitates: route direction and symmetry augmentation."""

    direction: Direction = "better"
    augment: bool = True

    def __post_init__(self) -> None:
        if self.direction not in DIRECTIONS:
            raise ValueError(
                f"imitate: direction must be one of {DIRECTIONS}, got {self.direction!r}"
            )


@dataclass(frozen=True)
class ImitationSettings:
    """How both layers imitate: the losses' options, each layer's Adam and batch size.

    Defaults: the paper's Adam at 1e-4 and its clipping for each layer, without the
    upper layer's decay (imitation epochs are few).
    """

    upper: UpperImitation = field(default_factory=UpperImitation)
    lower: LowerImitation = field(default_factory=LowerImitation)
    upper_optim: OptimConfig = field(default_factory=lambda: OptimConfig(1e-4, 1.0, 3.0))
    lower_optim: OptimConfig = field(default_factory=lambda: OptimConfig(1e-4, 1.0, 1.0))
    upper_batch_size: int = 64
    lower_batch_size: int = 256
    #: Also train the lower layer on the subsets of the teacher's own allocation, with
    #: the teacher's routes (:func:`teacher_subsets`: labels that cost no solving).
    lower_teacher_subsets: bool = False

    def __post_init__(self) -> None:
        if self.upper_batch_size < 1 or self.lower_batch_size < 1:
            raise ValueError("imitate: batch sizes must be >= 1")


@dataclass(frozen=True)
class UpperLabels:
    """M labelled instances of one N: coords [M, N+1, 2] (normalised, depot at 0) and
    each task's teacher UAV [M, N] (-1 where no route visits it)."""

    coords: np.ndarray
    uav: np.ndarray

    def __post_init__(self) -> None:
        c, u = np.asarray(self.coords), np.asarray(self.uav)
        if c.ndim != 3 or c.shape[2] != 2 or u.shape != (c.shape[0], c.shape[1] - 1):
            raise ValueError(
                f"upper labels: coords must be [M, N+1, 2] and uav [M, N], got "
                f"{c.shape} and {u.shape}"
            )

    def __len__(self) -> int:
        return int(self.coords.shape[0])


@dataclass(frozen=True)
class LowerLabels:
    """R labelled single-UAV subsets and the teacher's route of each (task ids of
    the subset's source instance, in visiting order)."""

    subsets: Sequence[Subproblem]
    routes: Sequence[Sequence[int]]

    def __post_init__(self) -> None:
        if len(self.subsets) != len(self.routes):
            raise ValueError(
                f"lower labels: {len(self.subsets)} subsets but {len(self.routes)} routes"
            )

    def __len__(self) -> int:
        return len(self.subsets)

    def batch(self, rows: Sequence[int]) -> tuple[SubproblemBatch, Tensor]:
        """The padded subsets at ``rows`` and their routes as slot actions [R, T]."""
        subs = [self.subsets[i] for i in rows]
        batch = pad_subproblems(subs, "compact")
        steps = max([len(self.routes[i]) for i in rows] + [1])
        ids = batch.task_ids.numpy()
        actions = np.stack([route_slots(ids[k], self.routes[i], steps) for k, i in enumerate(rows)])
        return batch, torch.from_numpy(actions)


def teacher_subsets(
    coords: np.ndarray,
    max_distance: np.ndarray,
    routes: Sequence[Sequence[Sequence[int]]],
    fill: bool = True,
) -> LowerLabels:
    """Lower labels that cost no solving: each UAV's subset of the teacher's own
    allocation, labelled with the teacher's route of that UAV.

    coords: [M, N+1, 2] (depot first); max_distance: [M]; routes[m][v]: the teacher's
    route of UAV v in instance m. With ``fill`` every unvisited task joins the subset
    of its nearest visited task's UAV (as the upper layer's labels may place it), so
    the subset is a whole allocation's; the route is still the teacher's, a feasible
    one that leaves those tasks out. Without, a subset is the route's tasks alone.
    """
    subs: list[Subproblem] = []
    out: list[tuple[int, ...]] = []
    for m, inst_routes in enumerate(routes):
        n = coords.shape[1] - 1
        uav = allocation_from_routes(n, inst_routes)
        if fill:
            uav = fill_unvisited(coords[m, 1:], uav)
        for v, route in enumerate(inst_routes):
            ids = np.flatnonzero(uav == v)
            subs.append(
                Subproblem(
                    coords[m, 0],
                    coords[m, 1:][ids],
                    np.ones(len(ids), dtype=np.float32),
                    float(max_distance[m]),
                    ids,
                )
            )
            out.append(tuple(int(t) for t in route))
    return LowerLabels(subs, out)


# --- the upper layer ------------------------------------------------------------


def upper_imitation_loss(
    policy: AllocationPolicy, coords: Tensor, label: Tensor, options: UpperImitation
) -> tuple[Tensor, dict[str, float]]:
    """Mean cross-entropy (nats per labelled task) of the teacher's allocation.

    coords: [B, N+1, 2] normalised instances; label: [B, N] teacher UAVs, -1 unvisited.
    Returns the loss and its statistics (``accuracy``: the share of labelled tasks
    whose most likely UAV, given the teacher's earlier choices, is the teacher's).
    """
    if not isinstance(policy, AllocationPolicy):
        raise TypeError(
            "upper imitation trains the paper's allocation policy; the V-agnostic "
            f"fleet model is not supported (got {type(policy).__name__})"
        )
    v = policy.n_uavs
    lab = label.detach().cpu().numpy().astype(np.int64)
    if lab.size and lab.max() >= v:
        raise ValueError(f"upper labels name UAV {int(lab.max())} but the policy has V = {v}")
    if options.unvisited == "nearest":
        xy = coords.detach().cpu().numpy()[:, 1:]
        lab = np.stack([fill_unvisited(xy[b], lab[b]) for b in range(lab.shape[0])])
    tasks = policy.encode(coords)[:, 1:]
    with torch.no_grad():
        greedy = policy.allocate(tasks.detach(), "greedy").uav[:, 0]  # [B, N]
    ref = greedy.cpu().numpy()
    seen = torch.from_numpy(lab >= 0).to(tasks.device)
    if options.align == "policy":
        aligned = torch.from_numpy(align_to_reference(lab, ref, v)).to(tasks.device)
        target = torch.where(seen, aligned, greedy)
        logp = policy.step_log_probs(tasks, target)  # [B, N, V]
        nll = -logp.gather(2, target[..., None]).squeeze(2)
        per = (nll * seen).sum(1)  # [B]
        hits = ((logp.argmax(2) == target) & seen).sum()
    else:
        perms = torch.from_numpy(relabelings(v)).to(tasks.device)  # [P, V]
        p = perms.shape[0]
        lab_t = torch.from_numpy(lab).to(tasks.device).clamp(min=0)
        renamed = perms[:, lab_t].permute(1, 0, 2)  # [B, P, N]: perm p applied to label b
        target = torch.where(seen[:, None, :], renamed, greedy[:, None, :]).reshape(
            -1, lab.shape[1]
        )
        logp = policy.step_log_probs(tasks.repeat_interleave(p, 0), target)  # [B*P, N, V]
        nll = -logp.gather(2, target[..., None]).squeeze(2).view(-1, p, lab.shape[1])
        totals = (nll * seen[:, None, :]).sum(2)  # [B, P]
        best = totals.detach().argmin(1)
        per = totals.gather(1, best[:, None]).squeeze(1)
        chosen = logp.argmax(2).view(-1, p, lab.shape[1]) == target.view(-1, p, lab.shape[1])
        hits = (
            chosen.gather(1, best[:, None, None].expand(-1, 1, lab.shape[1])).squeeze(1) & seen
        ).sum()
    count = seen.sum().clamp(min=1)
    loss = per.sum() / count
    return loss, {"accuracy": float(hits) / float(count), "labelled": float(seen.sum())}


# --- the lower layer ------------------------------------------------------------


def reversed_routes(actions: Tensor) -> Tensor:
    """[B, T] each route of ``actions`` (slots, 0-padded) flown the other way round."""
    lengths = (actions > 0).sum(1, keepdim=True)  # [B, 1]
    t = torch.arange(actions.shape[1], device=actions.device)[None, :]
    src = (lengths - 1 - t).clamp(min=0)
    return torch.where(t < lengths, actions.gather(1, src), torch.zeros_like(actions))


def random_symmetries(batch: SubproblemBatch, generator: torch.Generator) -> SubproblemBatch:
    """``batch`` with each row under a random one of the 8 symmetries of the square."""
    ks = torch.randint(0, N_SYMMETRIES, (batch.size,), generator=generator)
    coords = batch.coords.clone()
    end = None if batch.end is None else batch.end.clone()
    for k in range(1, N_SYMMETRIES):
        rows = torch.nonzero(ks == k).squeeze(1).to(coords.device)
        if rows.numel():
            coords[rows] = symmetry(batch.coords[rows], k)
            if end is not None and batch.end is not None:
                end[rows] = symmetry(batch.end[rows], k)
    return SubproblemBatch(
        coords,
        batch.prizes,
        batch.node_valid,
        batch.choosable,
        batch.max_length,
        batch.task_ids,
        end,
    )


def lower_imitation_loss(
    model: AttentionModel,
    batch: SubproblemBatch,
    actions: Tensor,
    options: LowerImitation,
    generator: torch.Generator | None = None,
) -> tuple[Tensor, dict[str, float]]:
    """Mean cross-entropy (nats per route step, the return included) of teacher routes.

    batch: B subsets; actions: [B, T] each one's route as 1-based slots, 0-padded.
    A route the model's mask forbids (a label that is infeasible in the subset's
    float32 coordinates by a rounding's width) is left out and counted as
    ``skipped``; it would otherwise make the loss infinite.
    """
    if options.augment:
        if generator is None:
            raise ValueError("lower imitation with augmentation needs a generator")
        batch = random_symmetries(batch, generator)
    b = batch.size
    two_ways = options.direction != "given" and batch.end is None
    if two_ways:
        both = batch.index(torch.arange(b, device=batch.coords.device).repeat(2))
        ll = model.route_log_likelihood(both, torch.cat([actions, reversed_routes(actions)]))
        fwd, rev = ll[:b].sum(1), ll[b:].sum(1)
        if options.direction == "better":
            pick = rev.detach() > fwd.detach()
            routes_ll = torch.where(pick, rev, fwd)
            ok = torch.isfinite(routes_ll)
        else:
            ok = torch.isfinite(fwd) & torch.isfinite(rev)
            routes_ll = (fwd + rev) / 2
    else:
        routes_ll = model.route_log_likelihood(batch, actions).sum(1)
        ok = torch.isfinite(routes_ll)
    steps = ((actions > 0).sum(1) + 1).to(routes_ll.dtype)  # the return step too
    kept = ok.sum().clamp(min=1)
    loss = -routes_ll.masked_fill(~ok, 0.0).sum() / (steps * ok).sum().clamp(min=1.0)
    return loss, {"skipped": float(b - int(ok.sum())), "routes": float(kept)}


# --- the loss functions of the trainer -----------------------------------------


def upper_loss_fn(policy: AllocationPolicy, labels: UpperLabels, options: UpperImitation) -> LossFn:
    """The :class:`ImitationTrainer` loss of the upper layer on ``labels``."""
    device = next(policy.parameters()).device

    def loss(rows: Sequence[int]) -> tuple[Tensor, dict[str, float]]:
        idx = np.asarray(rows)
        coords = torch.as_tensor(labels.coords[idx], dtype=torch.float64, device=device)
        uav = torch.as_tensor(labels.uav[idx], dtype=torch.long, device=device)
        return upper_imitation_loss(policy, coords, uav, options)

    return loss


def lower_loss_fn(
    model: AttentionModel, labels: LowerLabels, options: LowerImitation, generator: torch.Generator
) -> LossFn:
    """The :class:`ImitationTrainer` loss of the lower layer on ``labels``."""
    device = next(model.parameters()).device

    def loss(rows: Sequence[int]) -> tuple[Tensor, dict[str, float]]:
        batch, actions = labels.batch(rows)
        return lower_imitation_loss(model, batch.to(device), actions.to(device), options, generator)

    return loss
