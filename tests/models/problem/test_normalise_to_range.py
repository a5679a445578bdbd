"""Normalisation at the training range: D becomes the model's training D where the
tasks then fit the unit square, and :func:`normalise`'s extent scaling otherwise."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from models.errors import InputError
from models.problem.checker import check_solution, evaluate_routes
from models.problem.instance import Instance, Solution
from models.problem.normalise import normalise, normalise_to_range, restore_solution


def half_square() -> Instance:
    # A UAV's subset of a unit-square instance: the box [0.5, 1] x [0.25, 0.75] of
    # extent 0.5, D = 2. The extent scaling shows it at D = 2 / 0.5 = 4.
    return Instance(
        depot=np.array([0.5, 0.25]),
        tasks=np.array([[1.0, 0.25], [0.75, 0.75], [0.5, 0.5]]),
        n_uavs=1,
        max_distance=2.0,
        name="half",
    )


def test_a_unit_square_subset_at_the_training_d_stays_where_it_is() -> None:
    inst = half_square()
    assert normalise(inst)[0].max_distance == 4.0
    norm, s = normalise_to_range(inst, 2.0)
    assert s == 1.0
    assert norm.max_distance == 2.0
    # Every point lies in [0, 1]^2 already, so nothing moves (up to round-off).
    assert np.allclose(norm.depot, inst.depot, rtol=0, atol=1e-15)
    assert np.allclose(norm.tasks, inst.tasks, rtol=0, atol=1e-15)
    assert norm.name == "half"
    assert norm.n_uavs == 1


def test_real_units_scale_to_the_training_d_and_move_into_the_square() -> None:
    # Box [1000, 1300] x [-200, -100] m with D = 800 m: s = 2 / 800 = 1/400, scaled box
    # [2.5, 3.25] x [-0.5, -0.25], moved the least distance into the unit square:
    # x to [0.25, 1], y to [0, 0.25].
    inst = Instance(
        depot=np.array([1000.0, -200.0]),
        tasks=np.array([[1300.0, -100.0], [1100.0, -200.0]]),
        n_uavs=1,
        max_distance=800.0,
        prizes=np.array([3.0, 1.0]),
        name="m",
        task_ids=("a", "b"),
    )
    norm, s = normalise_to_range(inst, 2.0)
    assert s == 1 / 400
    assert norm.max_distance == 2.0
    assert np.allclose(norm.depot, [0.25, 0.0])
    assert np.allclose(norm.tasks, [[1.0, 0.25], [0.5, 0.0]])
    assert np.array_equal(norm.prizes, [3.0, 1.0])
    assert norm.task_ids == ("a", "b")
    # The extent scaling would show it at D = 800 / 300 = 2.67.
    assert normalise(inst)[0].max_distance == pytest.approx(8 / 3)


def test_another_training_d() -> None:
    # A model trained at D = 3 is shown the half-square subset at D = 3: s = 1.5, the
    # box is 0.75 on each side and its min corner (0.75, 0.375) moves to (0.25, 0.25),
    # the nearest place where the box ends inside the square.
    norm, s = normalise_to_range(half_square(), 3.0)
    assert s == 1.5
    assert norm.max_distance == 3.0
    assert np.allclose(norm.depot, [0.25, 0.25])
    assert np.allclose(norm.tasks, [[1.0, 0.25], [0.625, 1.0], [0.25, 0.625]])


def test_a_box_too_long_at_the_training_d_falls_back_to_the_extent() -> None:
    # D = 0.8 on a unit-square instance: at D = 2 the box would be 2.5 long, so the
    # extent scaling (s = 1 / extent = 1, D shown 0.8) is kept, bit for bit.
    inst = Instance(np.array([0.0, 0.0]), np.array([[1.0, 0.0], [0.5, 1.0]]), 1, 0.8, name="x")
    norm, s = normalise_to_range(inst, 2.0)
    ref, ref_s = normalise(inst)
    assert s == ref_s == 1.0
    assert norm.max_distance == 0.8
    assert np.array_equal(norm.depot, ref.depot)
    assert np.array_equal(norm.tasks, ref.tasks)


def test_a_small_d_that_fits_differs_from_the_extent() -> None:
    # D = 0.8, box [0.1, 0.46] x [0.1, 0.3]: at D = 2 (s = 2.5) it is 0.9 x 0.5, so it
    # fits; its min corner (0.25, 0.25) moves left to x = 0.1 so that it ends at 1.
    inst = Instance(np.array([0.1, 0.1]), np.array([[0.46, 0.1], [0.3, 0.3]]), 1, 0.8)
    norm, s = normalise_to_range(inst, 2.0)
    assert s == pytest.approx(2.5)
    assert norm.max_distance == pytest.approx(2.0)
    assert np.allclose(norm.depot, [0.1, 0.25])
    assert np.allclose(norm.tasks, [[1.0, 0.25], [0.6, 0.75]])
    # The extent scaling shows it at D = 0.8 / 0.36 = 2.22, and half the box at D = 4.
    assert normalise(inst)[0].max_distance == pytest.approx(0.8 / 0.36)
    small = Instance(np.array([0.1, 0.1]), np.array([[0.3, 0.1], [0.2, 0.2]]), 1, 0.8)
    assert normalise(small)[0].max_distance == pytest.approx(4.0)
    assert normalise_to_range(small, 2.0)[0].max_distance == pytest.approx(2.0)


def test_no_tasks_and_the_end_depot() -> None:
    # No tasks: the box is the depot alone, which stays where it is.
    empty = Instance(np.array([0.4, 0.6]), np.zeros((0, 2)), 1, 2.0)
    norm, s = normalise_to_range(empty)
    assert s == 1.0
    assert np.array_equal(norm.depot, [0.4, 0.6])
    # The end depot is in the box and moves with it.
    inst = Instance(
        np.array([2.0, 2.0]), np.array([[2.5, 2.0]]), 1, 2.0, end_depot=np.array([2.0, 2.5])
    )
    norm, s = normalise_to_range(inst)
    assert s == 1.0
    assert np.allclose(norm.depot, [0.5, 0.5])
    assert np.allclose(norm.end, [0.5, 1.0])
    assert np.allclose(norm.tasks, [[1.0, 0.5]])


def test_bad_train_distance_and_overflow_are_input_errors() -> None:
    with pytest.raises(InputError, match="train_distance"):
        normalise_to_range(half_square(), 0.0)
    with pytest.raises(InputError, match="train_distance"):
        normalise_to_range(half_square(), float("nan"))
    tiny = Instance(np.zeros(2), np.zeros((1, 2)), 1, 1e-320, name="tiny")
    with pytest.raises(InputError, match="tiny"):
        normalise_to_range(tiny, 2.0)


def test_restored_solution_is_in_original_units_and_checks() -> None:
    # Real units (km): depot (10, 20), tasks 3 and 4 km east and north, D = 8 km,
    # s = 1/4. Route [0, 1]: 3 + 5 + 4 = 12 km > 8, route [1]: 8 km, exactly D.
    inst = Instance(np.array([10.0, 20.0]), np.array([[13.0, 20.0], [10.0, 24.0]]), 1, 8.0)
    norm, s = normalise_to_range(inst)
    assert s == 0.25
    objective, lengths = evaluate_routes(norm, [[1]])
    assert lengths[0] == pytest.approx(2.0)  # the training D, exactly used up
    back = restore_solution(inst, Solution(inst.name, "am", ((1,),), objective, lengths, 0.1))
    assert back.route_lengths == (8.0,)
    assert back.objective == 1.0
    assert check_solution(inst, back).feasible


coord = st.floats(-1e4, 1e4, allow_nan=False)


@st.composite
def real_instances(draw: st.DrawFn) -> tuple[Instance, list[int]]:
    n = draw(st.integers(1, 10))
    pts = np.array(draw(st.lists(st.tuples(coord, coord), min_size=n + 1, max_size=n + 1)))
    d = draw(st.floats(1e-2, 1e5))
    route = draw(st.permutations(range(n)))[: draw(st.integers(0, n))]
    return Instance(pts[0], pts[1:], 1, d, name="r"), list(route)


@settings(max_examples=150)
@given(real_instances(), st.sampled_from([1.0, 2.0, 3.0]))
def test_property_in_the_square_one_factor_and_d_where_it_fits(
    case: tuple[Instance, list[int]], train_d: float
) -> None:
    inst, route = case
    norm, s = normalise_to_range(inst, train_d)
    points = np.vstack([norm.depot, norm.tasks])
    assert points.min() >= -1e-9
    assert points.max() <= 1.0 + 1e-9
    box = np.vstack([inst.depot, inst.tasks])
    fits = float((box.max(axis=0) - box.min(axis=0)).max()) * train_d / inst.max_distance <= 1.0
    if fits:
        assert norm.max_distance == pytest.approx(train_d)
    else:
        assert s == normalise(inst)[1]
    # One factor: every length scales by s, so the checker agrees on feasibility.
    original = evaluate_routes(inst, [route])[1][0]
    scaled = evaluate_routes(norm, [route])[1][0]
    assert scaled == pytest.approx(original * s, rel=1e-9, abs=1e-9)
