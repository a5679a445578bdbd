"""Immutable decoding state of the single-UAV orienteering problem (Kool's StateOP).

Observation: the UAV's current node, the length flown so far, and which tasks are
already visited. Constraint: a task may be chosen only if it is unvisited and the
UAV can still fly to it *and on to the end* within D; the end is the depot (node 0)
or, for missions, the subproblem's end depot. The depot is always allowed;
choosing it ends the route, flying to the end (and at step 0 it means "stay
home": the UAV does not fly). The episode ends when every route in the batch has
finished. Reward: the total prize of
visited tasks; we expose it as ``cost = -prize``.
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import Tensor

from models.lower.subproblems import SubproblemBatch


class OPState(NamedTuple):
    """All tensors are batched over B routes; n+1 nodes with the depot at 0.

    coords: [B, n+1, 2] float64; to_depot: [B, n+1] float64 distance of each node to
    the end of the route (the depot, or the end depot); max_length: [B] float64;
    visited: [B, n+1] bool (padding and N-slot repeats start visited); prev: [B]
    int64 current node; length: [B] float64 flown so far; prize: [B] float32
    collected so far; finished: [B] bool route ended; step: decoding steps taken;
    has_end: whether routes end at an end depot instead of node 0.
    """

    coords: Tensor
    to_depot: Tensor
    max_length: Tensor
    prizes: Tensor
    visited: Tensor
    prev: Tensor
    length: Tensor
    prize: Tensor
    finished: Tensor
    step: int
    has_end: bool = False

    @staticmethod
    def initialize(batch: SubproblemBatch) -> OPState:
        coords = batch.coords
        end = coords[:, :1] if batch.end is None else batch.end[:, None, :]
        to_depot = (coords - end).norm(dim=-1)
        b = coords.shape[0]
        return OPState(
            coords=coords,
            to_depot=to_depot,
            max_length=batch.max_length,
            prizes=batch.prizes,
            visited=~batch.choosable,
            prev=torch.zeros(b, dtype=torch.long, device=coords.device),
            length=torch.zeros(b, dtype=torch.float64, device=coords.device),
            prize=torch.zeros(b, dtype=batch.prizes.dtype, device=coords.device),
            finished=torch.zeros(b, dtype=torch.bool, device=coords.device),
            step=0,
            has_end=batch.end is not None,
        )

    def _from_prev(self) -> Tensor:
        """[B, n+1] float64 distance from the current node to every node."""
        cur = self.coords.gather(1, self.prev[:, None, None].expand(-1, 1, 2))
        dist: Tensor = (self.coords - cur).norm(dim=-1)
        return dist

    def mask(self) -> Tensor:
        """[B, n+1] bool, True where the node may NOT be chosen now."""
        # A task is reachable only if we can go there and still return within D;
        # computed in float64 so the decoder never disagrees with the checker.
        too_far = (
            self.length[:, None] + self._from_prev() + self.to_depot > self.max_length[:, None]
        )
        infeasible = self.visited | too_far | self.finished[:, None]
        # The depot is always allowed (Kool): we do not hard-code that returning early
        # is suboptimal, and it is the only move once the route is finished.
        infeasible[:, 0] = False
        return infeasible

    def update(self, action: Tensor) -> OPState:
        """Move to ``action`` ([B] int64 node index); returns a new state."""
        step_len = self._from_prev().gather(1, action[:, None]).squeeze(1)
        if self.has_end:
            # Finishing flies to the end depot, not back to node 0; finishing at the
            # start (an empty route) flies nothing.
            to_end = self.to_depot.gather(1, self.prev[:, None]).squeeze(1)
            finish = torch.where(self.prev == 0, torch.zeros_like(to_end), to_end)
            step_len = torch.where(action == 0, finish, step_len)
        gained = self.prizes.gather(1, action[:, None]).squeeze(1)
        active = ~self.finished
        visited = self.visited.scatter(1, action[:, None], True)
        visited[:, 0] = True  # depot never counts as a task
        return self._replace(
            visited=visited,
            prev=action,
            length=self.length + torch.where(active, step_len, torch.zeros_like(step_len)),
            prize=self.prize + torch.where(active, gained, torch.zeros_like(gained)),
            finished=self.finished | (action == 0),
            step=self.step + 1,
        )

    def select(self, rows: Tensor) -> OPState:
        """The same state restricted to ``rows`` ([R] int64): every per-route tensor."""
        return self._replace(
            coords=self.coords[rows],
            to_depot=self.to_depot[rows],
            max_length=self.max_length[rows],
            prizes=self.prizes[rows],
            visited=self.visited[rows],
            prev=self.prev[rows],
            length=self.length[rows],
            prize=self.prize[rows],
            finished=self.finished[rows],
        )

    def done(self) -> bool:
        return bool(self.finished.all())

    def remaining(self) -> Tensor:
        """[B] float64 distance budget left."""
        return self.max_length - self.length
