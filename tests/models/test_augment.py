"""Augmented decoding: the square's symmetries, task orders, and the solver's use of them."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import torch

from models.augment import (
    N_SYMMETRIES,
    augment_coords,
    permute_tasks,
    symmetry,
    task_orders,
    to_original_ids,
)
from models.dldrl import solve_dldrl
from models.errors import InputError
from models.lower.attention_model import AttentionModel, LowerModelConfig
from models.problem.checker import check_all, route_length
from models.problem.generate import generate_instances

CORNERS = torch.tensor([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]], dtype=torch.float64)


def _pairwise(p: torch.Tensor) -> torch.Tensor:
    """[n, n] exact pairwise distances (cdist may use a matmul shortcut)."""
    return (p[:, None] - p[None]).norm(dim=-1)


def test_each_symmetry_by_hand():
    p = torch.tensor([[0.25, 0.0]], dtype=torch.float64)  # a point on the bottom edge
    expected = [
        (0.25, 0.0),  # identity
        (1.0, 0.25),  # rotation by 90: the bottom edge goes to the right edge
        (0.75, 1.0),  # rotation by 180
        (0.0, 0.75),  # rotation by 270
        (0.75, 0.0),  # mirror in x = 0.5
        (0.25, 1.0),  # mirror in y = 0.5
        (0.0, 0.25),  # mirror in the diagonal y = x
        (1.0, 0.75),  # mirror in the anti-diagonal
    ]
    for k, xy in enumerate(expected):
        assert symmetry(p, k)[0].tolist() == list(xy), k


def test_symmetries_map_the_square_to_itself_and_keep_distances():
    pts = torch.rand(50, 2, dtype=torch.float64, generator=torch.Generator().manual_seed(1))
    dist = _pairwise(pts)
    images = []
    for k in range(N_SYMMETRIES):
        q = symmetry(pts, k)
        assert q.shape == pts.shape
        assert q.dtype == pts.dtype
        assert bool((q >= 0).all() and (q <= 1).all())
        np.testing.assert_allclose(_pairwise(q).numpy(), dist.numpy(), atol=1e-12)
        # The corners go to the corners: the square maps onto itself.
        corners = {tuple(c) for c in symmetry(CORNERS, k).tolist()}
        assert corners == {tuple(c) for c in CORNERS.tolist()}
        images.append(q)
    for i, j in itertools.combinations(range(N_SYMMETRIES), 2):
        assert not torch.allclose(images[i], images[j]), (i, j)
    assert symmetry(pts, 0) is pts  # the identity is exact


def test_bad_symmetry_index_is_an_error():
    with pytest.raises(ValueError, match=r"0\.\.7"):
        symmetry(CORNERS, 8)


def test_task_orders_keep_index_order_for_the_first_eight_copies():
    g = torch.Generator().manual_seed(0)
    state = g.get_state()
    plain = task_orders(2, 8, 5, g)
    assert torch.equal(g.get_state(), state)  # nothing drawn
    assert torch.equal(plain, torch.arange(5).repeat(16, 1))
    order = task_orders(2, 12, 30, g)
    assert order.shape == (24, 30)
    for row in order:
        assert sorted(row.tolist()) == list(range(30))  # a permutation
    assert torch.equal(order[:8], torch.arange(30).repeat(8, 1))
    assert not torch.equal(order[8], torch.arange(30))


def test_permuted_copy_routes_map_back_to_the_same_tour():
    g = torch.Generator().manual_seed(3)
    coords = torch.rand(1, 7, 2, dtype=torch.float64, generator=g)  # depot + 6 tasks
    order = task_orders(1, 10, 6, g)
    aug = augment_coords(coords, 10, order)
    assert aug.shape == (10, 7, 2)
    copy = 9  # symmetry 1 with a random task order
    assert torch.equal(aug[copy, 0], symmetry(coords[0, 0], 1))  # the depot stays node 0
    route_in_copy = torch.tensor([[4, 0, 2, -1]])
    back = to_original_ids(route_in_copy, order[copy : copy + 1])
    assert back[0, 3] == -1  # padding stays padding
    assert back[0, :3].tolist() == [order[copy, t].item() for t in (4, 0, 2)]
    # The same tour: its length in the copy equals its length in the original.
    in_copy = route_length(aug[copy, 0].numpy(), aug[copy, 1:].numpy(), [4, 0, 2])
    original = route_length(coords[0, 0].numpy(), coords[0, 1:].numpy(), back[0, :3].tolist())
    assert in_copy == pytest.approx(original, abs=1e-12)
    prizes = torch.arange(6.0)[None].repeat(10, 1)
    assert permute_tasks(prizes, order)[copy].tolist() == order[copy].float().tolist()


@pytest.mark.parametrize("decode", ["greedy", "sampling"])
def test_augment_one_is_the_plain_solver(models, decode, solver_instances):
    upper, lower = models
    insts = solver_instances(0)
    kw = {"samples": 4, "precision": "fp32"}
    plain = solve_dldrl(
        upper, lower, insts, decode, generator=torch.Generator().manual_seed(1), **kw
    )
    one = solve_dldrl(
        upper, lower, insts, decode, generator=torch.Generator().manual_seed(1), augment=1, **kw
    )
    assert [(s.routes, s.objective, s.method) for s in plain] == [
        (s.routes, s.objective, s.method) for s in one
    ]


@pytest.mark.parametrize("seed", range(4))
def test_augment_eight_is_checked_and_never_worse_than_greedy(models, seed, solver_instances):
    upper, lower = models
    insts = solver_instances(seed)
    greedy = solve_dldrl(upper, lower, insts, "greedy", precision="fp32")
    aug = solve_dldrl(upper, lower, insts, "greedy", augment=8, precision="fp32", batch_size=16)
    results = check_all(insts, aug)
    assert all(r.feasible for r in results), [r.errors for r in results if not r.feasible]
    for g, s in zip(greedy, aug, strict=True):
        assert s.objective >= g.objective, s.name
        assert s.method == "dl-drl-aug8"


def test_sixteen_copies_with_sampling_are_checked(models, solver_instances):
    upper, lower = models
    insts = solver_instances(7)
    sols = solve_dldrl(
        upper,
        lower,
        insts,
        "sampling",
        samples=3,
        generator=torch.Generator().manual_seed(0),
        augment=16,
        precision="fp32",
    )
    results = check_all(insts, sols)
    assert all(r.feasible for r in results), [r.errors for r in results if not r.feasible]
    assert {s.method for s in sols} == {"dl-drl-sampling3-aug16"}


def test_bad_augment_is_an_error(models, solver_instances):
    upper, lower = models
    with pytest.raises(ValueError, match="augment"):
        solve_dldrl(upper, lower, solver_instances(0), augment=0)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_am_augment_eight_is_checked_and_never_worse_than_greedy(seed):
    from models.lower.solve import solve_single_uav

    torch.manual_seed(seed)
    lower = AttentionModel(LowerModelConfig(embed_dim=16, n_heads=2, n_layers=1, ff_hidden=32))
    insts = generate_instances(15, 1, 6, seed, max_distance=1.5)
    plain = solve_single_uav(lower, insts, "greedy")
    aug = solve_single_uav(lower, insts, "greedy", augment=8)
    assert all(r.feasible for r in check_all(insts, aug))
    assert {s.method for s in aug} == {"am-aug8"}
    assert all(a.objective >= p.objective for a, p in zip(aug, plain, strict=True))
    sampled = solve_single_uav(
        lower, insts, "sampling", 3, generator=torch.Generator().manual_seed(0), augment=4
    )
    assert all(r.feasible for r in check_all(insts, sampled))


def test_am_augment_beyond_the_symmetries_is_an_input_error():
    from models.lower.solve import solve_single_uav

    lower = AttentionModel(LowerModelConfig(embed_dim=16, n_heads=2, n_layers=1, ff_hidden=32))
    with pytest.raises(InputError, match="does not depend on the task order"):
        solve_single_uav(lower, generate_instances(5, 1, 1, 0), augment=9)
