"""The adapter between the layers: allocations -> per-UAV subproblems -> rewards.

Given B instances and an allocation of every task to one of V UAVs, build the B*V
single-UAV subproblems (depot plus the UAV's tasks, in task-index order) as one
padded :class:`~models.lower.subproblems.SubproblemBatch`, route all of them with the
lower model in one batched call, and sum the collected prizes per instance. No
Python loop runs over instances or UAVs.

Gradients: the lower model runs under ``torch.no_grad()`` here, so the upper loss
never reaches its weights; the upper layer's gradient comes only through the
log-likelihood of the allocation (REINFORCE treats the reward as a constant).

At inference each UAV's subset can get more than one route (:class:`LowerDecode`):
the subsets of an allocation are independent orienteering problems whose prizes
add up, so keeping the best route of every subset on its own is the best
combination, at the cost of one decode per candidate and no search.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from models.augment import N_SYMMETRIES
from models.lower.attention_model import AttentionModel
from models.lower.subproblems import Layout, SubproblemBatch, symmetric_copies

#: Routes decoded per forward pass of the lower model when it decodes several per
#: subset: bounds the attention's memory (rows x heads x nodes^2) on large fleets.
ROUTES_PER_PASS = 2048


@dataclass(frozen=True)
class LowerDecode:
    """How many routes the lower layer decodes for each UAV's subset; the best is kept.

    ``augment``: 1-8 copies of the subset under the symmetries of the unit square
    (copy 0 is the subset itself), each decoded greedily.
    ``samples``: routes sampled from the lower policy on every copy besides its
    greedy route. The greedy routes stay candidates because on large subsets a
    sampled route is mostly worse than the greedy one (U4 N = 500: the best of 8 x 4
    samples collected 3.5 % fewer tasks than the best of 8 greedy routes), so adding
    samples never loses a task.
    ``top``: with several upper candidates per instance (sampling, ``--augment``),
    give these routes only to the ``top`` best of them as ranked by their greedy
    routes; the others keep their greedy routes and are not re-ranked (0: all). The
    best candidate can only improve on the greedy ranking's best, since each
    re-routed one keeps its greedy route among its own.
    The default, one greedy route, is the paper's lower layer and what training uses.
    """

    augment: int = 1
    samples: int = 0
    top: int = 0

    def __post_init__(self) -> None:
        for name, low, high in (
            ("augment", 1, N_SYMMETRIES),
            ("samples", 0, None),
            ("top", 0, None),
        ):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                raise ValueError(f"lower {name} must be an integer >= {low}, got {value!r}")
            if high is not None and value > high:
                raise ValueError(
                    f"lower {name} must be at most {high} (the symmetries of the square), "
                    f"got {value}"
                )
        if self.top and self.routes == 1:
            raise ValueError("lower top needs more than one route per subset (augment or samples)")

    @property
    def routes(self) -> int:
        """Routes decoded per subset."""
        return self.augment * (1 + self.samples)

    @property
    def suffix(self) -> str:
        """What a solution's method name gains, e.g. ``-laug8``, ``-laug8-lsampling16``
        or ``-laug8-ltop4``."""
        out = f"-laug{self.augment}" if self.augment > 1 else ""
        out += f"-lsampling{self.samples}" if self.samples else ""
        return out + (f"-ltop{self.top}" if self.top else "")


GREEDY_ROUTES = LowerDecode()


def subproblems_from_allocation(
    coords: Tensor,
    prizes: Tensor,
    max_length: Tensor,
    uav: Tensor,
    n_uavs: int,
    layout: Layout = "compact",
    end: Tensor | None = None,
) -> SubproblemBatch:
    """The B*V subproblems of an allocation; row ``b*V + v`` is UAV v of instance b.

    Args:
        coords: [B, N+1, 2] float64, depot at node 0.
        prizes: [B, N] task prizes (as the lower model should see them).
        max_length: [B] float64, D of each instance, or [B, V], each UAV's range.
        uav: [B, N] int64, the UAV of each task.
        layout: ``compact`` pads to the largest subset; ``nslot`` uses N slots and
            repeats the last allocated node (depot if none) in the spare slots.
        end: [B, 2] float64 end depot of each instance, or None (routes return).
    """
    b, n1, _ = coords.shape
    n, v = n1 - 1, n_uavs
    dev = coords.device
    # Order tasks by (instance, uav, index): a stable sort of the UAV labels.
    order = torch.sort(uav, dim=1, stable=True).indices  # [B, N] task ids
    sorted_uav = uav.gather(1, order)
    counts = torch.zeros(b, v, dtype=torch.long, device=dev).scatter_add_(
        1, uav, torch.ones_like(uav)
    )  # [B, V]
    starts = torch.cumsum(counts, dim=1) - counts  # first sorted position of each UAV
    rank = torch.arange(n, device=dev)[None, :] - starts.gather(1, sorted_uav)  # slot in subset
    width = n if layout == "nslot" else max(int(counts.max()) if n else 0, 0)
    rows = (torch.arange(b, device=dev)[:, None] * v + sorted_uav).reshape(-1)
    slots = rank.reshape(-1)
    task_ids = torch.full((b * v, width), -1, dtype=torch.long, device=dev)
    task_ids[rows, slots] = order.reshape(-1)
    real = task_ids >= 0  # [BV, W]
    inst = torch.arange(b, device=dev).repeat_interleave(v)  # instance of each row
    safe = task_ids.clamp(min=0)
    task_xy = coords[inst[:, None], safe + 1]  # [BV, W, 2]
    depot = coords[inst, 0]  # [BV, 2]
    node_valid = torch.cat([torch.ones(b * v, 1, dtype=torch.bool, device=dev), real], dim=1)
    if layout == "nslot" and width > 0:
        # Repeat the last allocated node (the depot when the UAV has none), eq. (9).
        cnt = counts.reshape(-1)
        last = torch.where(
            cnt[:, None, None] > 0,
            task_xy.gather(1, (cnt - 1).clamp(min=0)[:, None, None].expand(-1, 1, 2)),
            depot[:, None, :],
        )
        task_xy = torch.where(real[..., None], task_xy, last)
        node_valid = torch.ones_like(node_valid)
    elif layout == "nslot":
        node_valid = torch.ones_like(node_valid)  # only the depot: nothing to repeat
    else:
        task_xy = torch.where(real[..., None], task_xy, torch.zeros_like(task_xy))
    task_prize = torch.where(
        real, prizes[inst[:, None], safe], torch.zeros_like(safe, dtype=prizes.dtype)
    )
    return SubproblemBatch(
        coords=torch.cat([depot[:, None, :], task_xy], dim=1),
        prizes=torch.cat([torch.zeros(b * v, 1, dtype=prizes.dtype, device=dev), task_prize], 1),
        node_valid=node_valid,
        choosable=torch.cat([torch.zeros(b * v, 1, dtype=torch.bool, device=dev), real], dim=1),
        max_length=max_length.reshape(-1)
        if max_length.dim() == 2
        else max_length.repeat_interleave(v),
        task_ids=task_ids,
        end=None if end is None else end.repeat_interleave(v, dim=0),
    )


@dataclass(frozen=True)
class Routing:
    """Lower-layer routes of B*V subproblems.

    prize: [B, V] collected per UAV; actions: [B*V, T] node indices;
    subproblems: the batch they were decoded on (for mapping back to task ids).
    """

    prize: Tensor
    actions: Tensor
    subproblems: SubproblemBatch

    @property
    def reward(self) -> Tensor:
        """[B] total prize collected per instance: the upper layer's reward."""
        return self.prize.sum(dim=1)


def route_allocation(
    lower: AttentionModel,
    coords: Tensor,
    prizes: Tensor,
    max_length: Tensor,
    uav: Tensor,
    n_uavs: int,
    layout: Layout = "compact",
    end: Tensor | None = None,
    decode: LowerDecode = GREEDY_ROUTES,
    generator: torch.Generator | None = None,
) -> Routing:
    """Route every UAV of every instance with ``lower``, in one batch (``max_length``
    and ``end`` as in :func:`subproblems_from_allocation`): one greedy route per
    subset, or with ``decode`` the best of several (``generator`` draws the samples)."""
    subs = subproblems_from_allocation(coords, prizes, max_length, uav, n_uavs, layout, end)
    # UAVs given no task (absent ones in a padded fleet, or unlucky samples) are not
    # routed: they stay home with nothing collected, which is what the decoder gives
    # them, and in eval mode no subset's route depends on the others in its batch.
    busy = subs.choosable.any(dim=1)
    rows = busy.nonzero().squeeze(1)
    everyone = bool(busy.all()) or rows.numel() == 0
    was_training = lower.training
    lower.eval()
    with torch.no_grad():
        busy_subs = subs if everyone else subs.index(rows)
        if decode == GREEDY_ROUTES:
            roll = lower(busy_subs, "greedy")
            prize, actions = -roll.cost[:, 0], roll.actions[:, 0]
        else:
            prize, actions = best_routes(lower, busy_subs, decode, generator)
    lower.train(was_training)
    b = coords.shape[0]
    if not everyone:
        prize = torch.zeros(b * n_uavs, dtype=prize.dtype, device=prize.device).index_copy(
            0, rows, prize
        )
        actions = torch.zeros(
            b * n_uavs, actions.shape[1], dtype=actions.dtype, device=actions.device
        ).index_copy(0, rows, actions)
    return Routing(prize=prize.view(b, n_uavs), actions=actions, subproblems=subs)


def best_routes(
    lower: AttentionModel,
    subs: SubproblemBatch,
    decode: LowerDecode,
    generator: torch.Generator | None = None,
) -> tuple[Tensor, Tensor]:
    """The best of ``decode.routes`` routes of every subset: ([R] prize, [R, T] actions).

    Every copy's greedy route comes first, then its samples; ties go to the lowest
    copy, greedy before samples, so the untouched subset's greedy route wins unless
    another route collects more. The lower model is in eval mode, where no route
    depends on the other rows of its batch, so the subsets are decoded in passes of
    at most :data:`ROUTES_PER_PASS` routes.
    """
    a, k = decode.augment, decode.samples
    per_pass = max(1, ROUTES_PER_PASS // decode.routes)
    dev = subs.coords.device
    prizes: list[Tensor] = []
    actions: list[Tensor] = []
    for start in range(0, subs.size, per_pass):
        part = subs.index(torch.arange(start, min(start + per_pass, subs.size), device=dev))
        copies = symmetric_copies(part, a) if a > 1 else part
        # Greedy and sampled routes decode from the same embeddings (eval mode: the
        # encoder is deterministic), so each copy is encoded once.
        emb = lower.encode(copies) if k else None
        greedy = lower(copies, "greedy", embeddings=emb)
        cost, acts = greedy.cost, greedy.actions  # [P*a, 1], [P*a, 1, T]
        if k:
            sampled = lower(copies, "sample", k, generator, embeddings=emb)
            steps = max(acts.shape[-1], sampled.actions.shape[-1])
            cost = torch.cat([cost, sampled.cost.to(cost.dtype)], dim=1)
            acts = torch.cat([_pad_steps(acts, steps), _pad_steps(sampled.actions, steps)], 1)
        prize = (-cost).reshape(part.size, decode.routes)  # [subset, (copy, route)]
        best = prize.argmax(dim=1)  # the first maximum
        rows = torch.arange(part.size, device=prize.device)
        prizes.append(prize[rows, best])
        actions.append(acts.reshape(part.size, decode.routes, -1)[rows, best])
    if not prizes:  # no subset: nothing decoded
        return torch.zeros(0, device=dev), torch.zeros(0, 0, dtype=torch.long, device=dev)
    width = max(x.shape[-1] for x in actions)
    return torch.cat(prizes), torch.cat([_pad_steps(x, width) for x in actions])


def _pad_steps(actions: Tensor, steps: int) -> Tensor:
    """``actions`` [..., T] padded to ``steps`` with the depot (node 0), where every
    route has ended: decodes of different batches run different numbers of steps."""
    return torch.nn.functional.pad(actions, (0, steps - actions.shape[-1]))
