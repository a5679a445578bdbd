"""Seeded instance generation: any split of an index range gives the same instances."""

from __future__ import annotations

import numpy as np
import pytest

from models.problem.generate import BLOCK, generate_instances, uniform_coords
from models.problem.instance import Instance


def _same(a: list[Instance], b: list[Instance]) -> None:
    assert [i.name for i in a] == [i.name for i in b]
    for x, y in zip(a, b, strict=True):
        assert np.array_equal(x.depot, y.depot)
        assert np.array_equal(x.tasks, y.tasks)


def test_batch_split_does_not_change_instances() -> None:
    whole = generate_instances(20, 3, 100, seed=5)
    parts = generate_instances(20, 3, 37, seed=5) + generate_instances(20, 3, 63, seed=5, start=37)
    _same(whole, parts)
    one_by_one = [generate_instances(20, 3, 1, seed=5, start=i)[0] for i in range(0, 100, 9)]
    _same(whole[::9], one_by_one)


def test_split_across_block_boundary() -> None:
    assert BLOCK == 1024
    crossing = generate_instances(4, 2, 50, seed=3, start=1000)  # 1000..1049
    assert crossing[0].name == "u2-n4-s3-1000"
    assert crossing[-1].name == "u2-n4-s3-1049"
    _same(crossing, generate_instances(4, 2, 1050, seed=3)[1000:])
    _same(
        crossing,
        generate_instances(4, 2, 24, seed=3, start=1000)
        + generate_instances(4, 2, 26, seed=3, start=1024),
    )


def test_seeds_and_indices_differ() -> None:
    a = uniform_coords(0, 0, 3, 10)
    b = uniform_coords(1, 0, 3, 10)
    assert not np.array_equal(a, b)
    assert not np.array_equal(a[0], a[1])
    # Blocks are independent streams: instance i and i + BLOCK must not repeat.
    c = uniform_coords(0, 0, 2 * BLOCK, 2)
    assert not np.array_equal(c[:BLOCK], c[BLOCK:])
    assert len({row.tobytes() for row in c}) == 2 * BLOCK
    # The same (seed, index range, n_tasks) is reproducible.
    assert np.array_equal(a, uniform_coords(0, 0, 3, 10))


def test_instances_are_uniform_unit_square_with_unit_prizes() -> None:
    insts = generate_instances(50, 4, 20, seed=11, max_distance=3.5)
    coords = np.stack([np.vstack([i.depot, i.tasks]) for i in insts])  # [20, 51, 2]
    assert coords.shape == (20, 51, 2)
    assert coords.min() >= 0.0
    assert coords.max() < 1.0
    # 2040 uniform draws: the mean is 0.5 within a few standard errors (0.29/sqrt(2040)).
    assert abs(coords.mean() - 0.5) < 0.03
    for inst in insts:
        assert inst.n_uavs == 4
        assert inst.max_distance == 3.5
        assert np.array_equal(inst.prizes, np.ones(50))


def test_zero_tasks() -> None:
    (inst,) = generate_instances(0, 1, 1, seed=0)
    assert inst.tasks.shape == (0, 2)


@pytest.mark.parametrize(
    ("seed", "start", "count", "n_tasks"),
    [(-1, 0, 1, 1), (0, -1, 1, 1), (0, 0, -1, 1), (0, 0, 1, -1)],
)
def test_negative_arguments_rejected(seed: int, start: int, count: int, n_tasks: int) -> None:
    with pytest.raises(ValueError, match=">= 0"):
        uniform_coords(seed, start, count, n_tasks)
