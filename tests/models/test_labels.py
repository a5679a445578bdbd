"""Teacher labels, checked by hand on a fixture (models/training/labels.py).

The fixture: 6 tasks, V = 2; the teacher flies route 0 = [4, 1] and route 1 =
[0, 2], and leaves tasks 3 and 5 unvisited.
"""

from __future__ import annotations

import numpy as np
import pytest

from models.training.labels import (
    align_to_reference,
    allocation_from_routes,
    fill_unvisited,
    relabelings,
    route_slots,
)

ROUTES = [[4, 1], [0, 2]]
# Tasks on a line: x = 0, 1, ..., 5.
TASKS = np.array([[float(x), 0.0] for x in range(6)])


def test_allocation_marks_each_tasks_route_and_the_unvisited():
    assert allocation_from_routes(6, ROUTES).tolist() == [1, 0, 1, -1, 0, -1]


@pytest.mark.parametrize(
    ("routes", "message"),
    [([[0, 6]], "outside"), ([[0], [0]], "twice"), ([[1, 1]], "twice"), ([[-1]], "outside")],
)
def test_bad_routes_are_refused(routes, message):
    with pytest.raises(ValueError, match=message):
        allocation_from_routes(6, routes)


def test_unvisited_tasks_take_their_nearest_visited_tasks_uav():
    # Task 3 (x=3) is nearest to task 2 (x=2, UAV 1) and task 4 (x=4, UAV 0): a tie,
    # which goes to the lower task index (2). Task 5 is nearest to task 4 (UAV 0).
    uav = allocation_from_routes(6, ROUTES)
    assert fill_unvisited(TASKS, uav).tolist() == [1, 0, 1, 1, 0, 0]


def test_nothing_visited_puts_every_task_on_uav_0():
    assert fill_unvisited(TASKS, np.full(6, -1)).tolist() == [0] * 6


def test_alignment_renames_the_teachers_uavs_to_the_references():
    label = np.array([[1, 0, 1, -1, 0, -1]])
    # The reference calls the teacher's UAV 1 "0" on tasks 0 and 2, and UAV 0 "1".
    reference = np.array([[0, 1, 0, 0, 1, 1]])
    assert align_to_reference(label, reference, 2).tolist() == [[0, 1, 0, -1, 1, -1]]
    # Already aligned: unchanged.
    assert align_to_reference(label, 1 - reference, 2).tolist() == label.tolist()


def test_alignment_keeps_routes_whole_when_the_reference_splits_them():
    # Teacher: UAV 0 = tasks 0-2, UAV 1 = tasks 3-5, UAV 2 = none. The reference puts
    # tasks 0, 1 on UAV 2 and 2-5 on UAV 0: the best renaming is 0 -> 2, 1 -> 0.
    label = np.array([[0, 0, 0, 1, 1, 1]])
    reference = np.array([[2, 2, 0, 0, 0, 0]])
    assert align_to_reference(label, reference, 3).tolist() == [[2, 2, 2, 0, 0, 0]]


def test_there_are_v_factorial_relabelings_and_large_fleets_are_refused():
    perms = relabelings(4)
    assert perms.shape == (24, 4)
    assert len({tuple(p) for p in perms}) == 24
    assert perms[0].tolist() == [0, 1, 2, 3]
    with pytest.raises(ValueError, match="policy alignment"):
        relabelings(7)


def test_route_slots_are_one_based_positions_in_the_subset():
    # A subset holding tasks 7, 3, 9 (slots 1, 2, 3); the route visits 9 then 7.
    assert route_slots([7, 3, 9, -1], [9, 7], 4).tolist() == [3, 1, 0, 0]
    with pytest.raises(ValueError, match="not in this subset"):
        route_slots([7, 3], [5], 3)
    with pytest.raises(ValueError, match="does not fit"):
        route_slots([7, 3], [7, 3], 1)


def test_the_teachers_own_subsets_are_labelled_with_its_routes():
    from models.training.imitation import teacher_subsets

    coords = np.concatenate([[[0.0, 1.0]], TASKS])[None]  # depot, then the 6 tasks
    filled = teacher_subsets(coords, np.array([9.0]), [ROUTES])
    assert [s.task_ids.tolist() for s in filled.subsets] == [[1, 4, 5], [0, 2, 3]]
    assert [tuple(r) for r in filled.routes] == [(4, 1), (0, 2)]
    plain = teacher_subsets(coords, np.array([9.0]), [ROUTES], fill=False)
    assert [s.task_ids.tolist() for s in plain.subsets] == [[1, 4], [0, 2]]
    np.testing.assert_array_equal(plain.subsets[0].tasks, TASKS[[1, 4]])
    # Each labelled route fits its subset's slots.
    batch, actions = filled.batch([0, 1])
    assert batch.task_ids.tolist() == [[1, 4, 5], [0, 2, 3]]
    assert actions.tolist() == [[2, 1], [1, 2]]
