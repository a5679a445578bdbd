"""The orienteering decoding state on hand-checkable instances."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from models.lower.op_state import OPState
from models.lower.subproblems import Subproblem, pad_subproblems


def _line_batch(max_distance: float = 2.0):
    # depot (0,0); task 1 at (0.5,0) round trip 1.0; task 2 at (2,0) round trip 4.0.
    sub = Subproblem(
        depot=np.array([0.0, 0.0]),
        tasks=np.array([[0.5, 0.0], [2.0, 0.0]]),
        prizes=np.ones(2),
        max_distance=max_distance,
        task_ids=np.array([0, 1]),
    )
    return pad_subproblems([sub])


def test_mask_excludes_tasks_that_cannot_return():
    state = OPState.initialize(_line_batch())
    # depot always allowed, task 1 reachable, task 2 not (0 + 2 + 2 > 2)
    assert state.mask().tolist() == [[False, False, True]]


def test_update_tracks_length_prize_and_visits():
    state = OPState.initialize(_line_batch()).update(torch.tensor([1]))
    assert state.length.item() == pytest.approx(0.5)
    assert state.prize.item() == 1.0
    assert state.mask().tolist() == [[False, True, True]]
    assert not state.done()
    home = state.update(torch.tensor([0]))
    assert home.done()
    assert home.length.item() == pytest.approx(1.0)
    # the old state is unchanged: states are immutable values
    assert state.prize.item() == 1.0
    assert not state.finished.item()


def test_exact_budget_is_feasible():
    # Round trip to task 1 is exactly 1.0 = D.
    state = OPState.initialize(_line_batch(max_distance=1.0))
    assert state.mask().tolist() == [[False, False, True]]


def test_finished_route_only_allows_depot():
    state = OPState.initialize(_line_batch()).update(torch.tensor([0]))
    assert state.done()
    assert state.mask().tolist() == [[False, True, True]]
    again = state.update(torch.tensor([0]))
    assert again.prize.item() == 0.0
    assert again.length.item() == 0.0


def test_padding_and_nslot_repeats_are_never_choosable():
    a = Subproblem(np.zeros(2), np.array([[0.1, 0.1]]), np.ones(1), 2.0, np.array([7]))
    b = Subproblem(
        np.zeros(2),
        np.array([[0.2, 0.0], [0.0, 0.2], [0.1, 0.3]]),
        np.ones(3),
        2.0,
        np.array([1, 2, 3]),
    )
    compact = pad_subproblems([a, b])
    assert compact.n_slots == 3
    assert compact.node_valid.tolist() == [[True, True, False, False], [True] * 4]
    nslot = pad_subproblems([a, b], "nslot", n_slots=5)
    assert nslot.n_slots == 5
    assert bool(nslot.node_valid.all())
    # the repeats copy the last allocated task, as in the paper's eq. (9)
    assert nslot.coords[0, 2:].tolist() == [[0.1, 0.1]] * 4
    for batch in (compact, nslot):
        mask = OPState.initialize(batch).mask()
        assert mask[0, 2:].all()  # slots beyond subset a's single task
        assert not mask[0, 1]
    with pytest.raises(ValueError, match="n_slots"):
        pad_subproblems([a, b], "nslot", n_slots=2)
