"""Normalisation to the unit square: one scale factor for coordinates and D."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from models.errors import InputError
from models.problem.checker import check_solution, evaluate_routes, route_length
from models.problem.instance import Instance, Solution
from models.problem.normalise import normalise, restore_solution


def test_hand_worked() -> None:
    # Box [10, 14] x [20, 22]: extent 4, so s = 1/4 and everything moves by (-10, -20).
    inst = Instance(
        depot=np.array([10.0, 20.0]),
        tasks=np.array([[14.0, 20.0], [10.0, 22.0]]),
        n_uavs=3,
        max_distance=12.0,
        prizes=np.array([2.0, 5.0]),
        name="km",
    )
    norm, s = normalise(inst)
    assert s == 0.25
    assert np.array_equal(norm.depot, [0.0, 0.0])
    assert np.array_equal(norm.tasks, [[1.0, 0.0], [0.0, 0.5]])
    assert norm.max_distance == 3.0
    assert norm.n_uavs == 3
    assert norm.name == "km"
    assert np.array_equal(norm.prizes, [2.0, 5.0])
    # Route [0, 1]: 4 + sqrt(4^2 + 2^2) + 2 in km, a quarter of that normalised.
    km = 6.0 + np.sqrt(20.0)
    assert route_length(inst.depot, inst.tasks, [0, 1]) == pytest.approx(km)
    assert route_length(norm.depot, norm.tasks, [0, 1]) == pytest.approx(km / 4)


@pytest.mark.parametrize("tasks", [np.zeros((0, 2)), np.array([[7.0, -3.0], [7.0, -3.0]])])
def test_degenerate_box_makes_d_two(tasks: np.ndarray) -> None:
    inst = Instance(np.array([7.0, -3.0]), tasks, 1, 5.0)
    norm, s = normalise(inst)
    assert s == pytest.approx(0.4)
    assert norm.max_distance == pytest.approx(2.0)
    assert np.array_equal(norm.depot, [0.0, 0.0])
    assert np.all(norm.tasks == 0.0)


def test_overflowing_scale_is_an_input_error() -> None:
    inst = Instance(np.zeros(2), np.array([[1e-320, 0.0]]), 1, 1.0, name="tiny")
    with pytest.raises(InputError, match="tiny"):
        normalise(inst)


coord = st.floats(-1e4, 1e4, allow_nan=False)


@st.composite
def real_instances(draw: st.DrawFn) -> tuple[Instance, list[int]]:
    n = draw(st.integers(1, 10))
    pts = np.array(draw(st.lists(st.tuples(coord, coord), min_size=n + 1, max_size=n + 1)))
    d = draw(st.floats(1e-2, 1e5))
    route = draw(st.permutations(range(n)))[: draw(st.integers(0, n))]
    return Instance(pts[0], pts[1:], 2, d, name="r"), list(route)


@settings(max_examples=150)
@given(real_instances())
def test_property_one_factor_scales_every_length(case: tuple[Instance, list[int]]) -> None:
    inst, route = case
    box = np.vstack([inst.depot, inst.tasks])
    extent0 = float((box.max(axis=0) - box.min(axis=0)).max())
    assume(extent0 == 0.0 or extent0 > 1e-200)  # 1/extent must not overflow
    norm, s = normalise(inst)
    points = np.vstack([norm.depot, norm.tasks])
    assert points.min() >= 0.0
    assert points.max() <= 1.0 + 1e-12
    extent = float((points.max(axis=0) - points.min(axis=0)).max())
    if s != 2.0 / inst.max_distance:
        assert extent == pytest.approx(1.0)
    assert norm.max_distance == pytest.approx(inst.max_distance * s)
    original = route_length(inst.depot, inst.tasks, route)
    scaled = route_length(norm.depot, norm.tasks, route)
    assert scaled == pytest.approx(original * s, rel=1e-9, abs=1e-9)
    # Same feasibility, unless the route sits within round-off of the limit.
    if abs(original - inst.max_distance) > 1e-6 * inst.max_distance:
        assert (original <= inst.max_distance) == (scaled <= norm.max_distance)


def test_restore_solution_recomputes_in_original_units() -> None:
    inst = Instance(np.array([0.0, 0.0]), np.array([[300.0, 400.0], [300.0, -400.0]]), 2, 1800.0)
    norm, s = normalise(inst)
    objective, lengths = evaluate_routes(norm, [[0, 1], []])
    found = Solution(inst.name, "m", ((0, 1), ()), objective, lengths, 0.5)
    assert lengths[0] == pytest.approx(1800.0 * s)
    back = restore_solution(inst, found)
    assert back.route_lengths == (1800.0, 0.0)
    assert back.objective == 2.0
    assert back.time_s == 0.5
    assert check_solution(inst, back).feasible
