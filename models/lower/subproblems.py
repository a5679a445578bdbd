"""Batches of single-UAV orienteering subproblems for the lower layer.

A subproblem is one UAV's view: the depot (node 0) plus the tasks allocated to it,
each with a prize, the UAV's maximum flight distance D and, for missions with an
end depot, where its route ends (routes return to node 0 otherwise). Two padding layouts put
subsets of different sizes into one batch:

* ``compact`` (default): pad to the largest subset in the batch; padded slots are
  excluded from attention, from the mean graph embedding and from the choice.
* ``nslot``: the authors' layout. Every subset fills a fixed number of slots (N, the
  full instance size); the unused slots repeat the last allocated task (the paper's
  eq. 9 update) and take part in attention, but are pre-marked visited so that they
  can never be chosen. This is what makes the authors' lower model run on N+1 nodes.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
import torch
from torch import Tensor

from models.augment import N_SYMMETRIES, symmetry
from models.problem.instance import FloatArray

Layout = Literal["compact", "nslot"]
LAYOUTS: tuple[Layout, ...] = ("compact", "nslot")


@dataclass(frozen=True)
class Subproblem:
    """One UAV's subset in numpy form.

    depot: [2]; tasks: [m, 2]; prizes: [m]; task_ids: [m] ids into the source instance;
    end: [2] where the route ends, or None for back to the depot.
    """

    depot: FloatArray
    tasks: FloatArray
    prizes: FloatArray
    max_distance: float
    task_ids: np.ndarray
    end: FloatArray | None = None


@dataclass(frozen=True)
class SubproblemBatch:
    """A padded batch of B subproblems with n slots for tasks.

    Attributes:
        coords: [B, n+1, 2] float64; node 0 is the depot. float64 so that the route
            length the decoder tracks agrees with the float64 checker.
        prizes: [B, n+1] float32; 0 at the depot and at padding.
        node_valid: [B, n+1] bool; True where the node takes part in attention.
        choosable: [B, n+1] bool; True for real tasks (never the depot).
        max_length: [B] float64, D per subproblem.
        task_ids: [B, n] int64 ids of each slot's task in its source instance, -1 for pad.
        end: [B, 2] float64 where each route ends, or None when every route returns to
            node 0 (the paper's problem; the decoding then is exactly as before).
    """

    coords: Tensor
    prizes: Tensor
    node_valid: Tensor
    choosable: Tensor
    max_length: Tensor
    task_ids: Tensor
    end: Tensor | None = None

    @property
    def size(self) -> int:
        return int(self.coords.shape[0])

    @property
    def n_slots(self) -> int:
        return int(self.coords.shape[1] - 1)

    def to(self, device: torch.device | str) -> SubproblemBatch:
        return SubproblemBatch(
            coords=self.coords.to(device),
            prizes=self.prizes.to(device),
            node_valid=self.node_valid.to(device),
            choosable=self.choosable.to(device),
            max_length=self.max_length.to(device),
            task_ids=self.task_ids.to(device),
            end=None if self.end is None else self.end.to(device),
        )

    def index(self, idx: Tensor) -> SubproblemBatch:
        """The sub-batch at ``idx`` ([k] int64)."""
        return SubproblemBatch(
            self.coords[idx],
            self.prizes[idx],
            self.node_valid[idx],
            self.choosable[idx],
            self.max_length[idx],
            self.task_ids[idx],
            None if self.end is None else self.end[idx],
        )

    def ends(self) -> Tensor:
        """[B, 2] float64 where each route ends (node 0 when there is no end depot)."""
        return self.coords[:, 0] if self.end is None else self.end


def symmetric_copies(batch: SubproblemBatch, copies: int) -> SubproblemBatch:
    """``copies`` copies of every subproblem, instance-major (row ``i * copies + k`` is
    subproblem i under symmetry k of the unit square; copy 0 is the subproblem itself).

    A symmetry keeps every distance, so a route is as long on each copy; the end depot,
    when there is one, moves with the rest. Task ids are shared by all copies, so a
    route decoded on any copy maps back to the same tasks.
    """
    if isinstance(copies, bool) or not isinstance(copies, int) or not 1 <= copies <= N_SYMMETRIES:
        raise ValueError(f"copies must be an integer in 1..{N_SYMMETRIES}, got {copies!r}")
    rep = batch.index(
        torch.arange(batch.size, device=batch.coords.device).repeat_interleave(copies)
    )
    coords = rep.coords.clone()
    end = None if rep.end is None else rep.end.clone()
    for k in range(1, copies):
        coords[k::copies] = symmetry(rep.coords[k::copies], k)
        if end is not None:  # its rows of copy k still hold the untouched end depots
            end[k::copies] = symmetry(end[k::copies], k)
    return SubproblemBatch(
        coords, rep.prizes, rep.node_valid, rep.choosable, rep.max_length, rep.task_ids, end
    )


def uniform_batch(coords: FloatArray, max_distance: float) -> SubproblemBatch:
    """A batch of full OP instances with unit prizes (Kool's constant-prize OP).

    coords: [B, n+1, 2] with the depot at node 0.
    """
    c = torch.as_tensor(coords, dtype=torch.float64)
    b, n1, _ = c.shape
    prizes = torch.ones(b, n1)
    prizes[:, 0] = 0.0
    choosable = torch.ones(b, n1, dtype=torch.bool)
    choosable[:, 0] = False
    return SubproblemBatch(
        coords=c,
        prizes=prizes,
        node_valid=torch.ones(b, n1, dtype=torch.bool),
        choosable=choosable,
        max_length=torch.full((b,), float(max_distance), dtype=torch.float64),
        task_ids=torch.arange(n1 - 1).expand(b, n1 - 1).clone(),
    )


def pad_subproblems(
    subs: Sequence[Subproblem], layout: Layout = "compact", n_slots: int | None = None
) -> SubproblemBatch:
    """Pad ragged subsets into one batch.

    Args:
        subs: the subsets.
        layout: ``compact`` pads to the largest subset; ``nslot`` to ``n_slots``.
        n_slots: slot count for ``nslot`` (the full instance size N); must be at least
            the largest subset.
    """
    if layout not in LAYOUTS:
        raise ValueError(f"unknown layout {layout!r}; expected one of {LAYOUTS}")
    b = len(subs)
    largest = max((s.tasks.shape[0] for s in subs), default=0)
    if layout == "compact":
        n = largest
    else:
        if n_slots is None or n_slots < largest:
            raise ValueError(f"nslot layout needs n_slots >= {largest}, got {n_slots}")
        n = n_slots
    coords = np.zeros((b, n + 1, 2))
    prizes = np.zeros((b, n + 1), dtype=np.float32)
    node_valid = np.zeros((b, n + 1), dtype=bool)
    choosable = np.zeros((b, n + 1), dtype=bool)
    ids = np.full((b, n), -1, dtype=np.int64)
    max_length = np.empty(b)
    has_end = any(s.end is not None for s in subs)
    ends = np.zeros((b, 2))
    for k, s in enumerate(subs):
        ends[k] = s.depot if s.end is None else s.end
        m = s.tasks.shape[0]
        coords[k, 0] = s.depot
        coords[k, 1 : m + 1] = s.tasks
        prizes[k, 1 : m + 1] = s.prizes
        choosable[k, 1 : m + 1] = True
        ids[k, :m] = s.task_ids
        max_length[k] = s.max_distance
        if layout == "compact":
            node_valid[k, : m + 1] = True
        else:
            # Repeat the last allocated node (the depot if none) into the spare slots.
            coords[k, m + 1 :] = coords[k, m]
            node_valid[k] = True
    return SubproblemBatch(
        coords=torch.from_numpy(coords),
        prizes=torch.from_numpy(prizes),
        node_valid=torch.from_numpy(node_valid),
        choosable=torch.from_numpy(choosable),
        max_length=torch.from_numpy(max_length),
        task_ids=torch.from_numpy(ids),
        end=torch.from_numpy(ends) if has_end else None,
    )
