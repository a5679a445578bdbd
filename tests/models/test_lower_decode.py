"""The lower layer's routes per UAV subset: symmetric copies, samples, the best kept."""

from __future__ import annotations

import pytest
import torch

import models.adapter as adapter
from models.adapter import GREEDY_ROUTES, LowerDecode, best_routes, subproblems_from_allocation
from models.augment import symmetry
from models.dldrl import solve_dldrl
from models.lower.subproblems import SubproblemBatch, symmetric_copies
from models.problem.checker import check_all
from models.problem.generate import generate_instances


def _subsets(seed: int, b: int = 6, n: int = 24, v: int = 3, end: bool = False) -> SubproblemBatch:
    """The B*V subsets of a random allocation of ``b`` uniform instances."""
    g = torch.Generator().manual_seed(seed)
    coords = torch.rand(b, n + 1, 2, dtype=torch.float64, generator=g)
    uav = torch.randint(0, v, (b, n), generator=g)
    ends = torch.rand(b, 2, dtype=torch.float64, generator=g) if end else None
    return subproblems_from_allocation(
        coords, torch.ones(b, n), torch.full((b,), 1.2, dtype=torch.float64), uav, v, end=ends
    )


def test_symmetric_copies_by_hand():
    subs = _subsets(0, b=2, end=True)
    copies = symmetric_copies(subs, 4)
    assert copies.size == 4 * subs.size
    # Instance-major: row i*4 + k is subset i under symmetry k; copy 0 is untouched.
    assert torch.equal(copies.coords[0::4], subs.coords)
    assert copies.end is not None
    assert subs.end is not None
    assert torch.equal(copies.end[0::4], subs.end)
    for k in range(1, 4):
        assert torch.equal(copies.coords[k::4], symmetry(subs.coords, k))
        assert torch.equal(copies.end[k::4], symmetry(subs.end, k))
    for name in ("prizes", "node_valid", "choosable", "max_length", "task_ids"):
        original = getattr(subs, name)
        assert torch.equal(getattr(copies, name), original.repeat_interleave(4, 0)), name


@pytest.mark.parametrize("copies", [0, 9, True, 2.0])
def test_symmetric_copies_refuse_bad_counts(copies):
    with pytest.raises(ValueError, match=r"copies must be an integer in 1\.\.8"):
        symmetric_copies(_subsets(0), copies)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"augment": 0}, "lower augment must be an integer >= 1"),
        ({"augment": 9}, "at most 8"),
        ({"samples": -1}, "lower samples must be an integer >= 0"),
        ({"samples": True}, "lower samples must be an integer >= 0"),
        ({"augment": 8, "top": -1}, "lower top must be an integer >= 0"),
        ({"top": 4}, "lower top needs more than one route per subset"),
    ],
)
def test_lower_decode_refuses_bad_values(kwargs, message):
    with pytest.raises(ValueError, match=message):
        LowerDecode(**kwargs)


def test_lower_decode_names():
    assert LowerDecode(1, 0) == GREEDY_ROUTES
    assert (GREEDY_ROUTES.routes, GREEDY_ROUTES.suffix) == (1, "")
    assert LowerDecode(8).suffix == "-laug8"
    assert LowerDecode(1, 16).suffix == "-lsampling16"
    # Each copy's greedy route and its samples.
    assert (LowerDecode(8, 4).routes, LowerDecode(8, 4).suffix) == (40, "-laug8-lsampling4")
    # top picks which candidates get the routes; it does not change how many.
    assert (LowerDecode(8, 0, 4).routes, LowerDecode(8, 0, 4).suffix) == (8, "-laug8-ltop4")


def test_decoding_from_given_embeddings_is_the_plain_decode(models):
    _, lower = models
    subs = _subsets(7)
    with torch.no_grad():
        emb = lower.encode(subs)
        plain = lower(subs, "greedy")
        given = lower(subs, "greedy", embeddings=emb)
        with pytest.raises(ValueError, match="do not fit a batch"):
            lower(subs, "greedy", embeddings=emb[1:])
    assert torch.equal(plain.cost, given.cost)
    assert torch.equal(plain.actions, given.actions)


@pytest.mark.parametrize("seed", range(3))
def test_best_of_greedy_copies_is_the_maximum_of_each_copy_alone(models, seed):
    _, lower = models
    subs = _subsets(seed)
    prize, actions = best_routes(lower, subs, LowerDecode(8))
    with torch.no_grad():
        each = torch.stack(
            [
                -lower(symmetric_copies(subs, 8).index(torch.arange(k, 8 * subs.size, 8)))
                .cost[:, 0]
                .float()
                for k in range(8)
            ],
            dim=1,
        )
        plain = -lower(subs, "greedy").cost[:, 0]
    assert torch.equal(prize.float(), each.max(dim=1).values)
    assert bool((prize >= plain).all())  # copy 0 is the subset itself
    assert actions.shape[0] == subs.size


def test_one_greedy_route_is_the_plain_decode(models):
    _, lower = models
    subs = _subsets(4)
    prize, actions = best_routes(lower, subs, GREEDY_ROUTES)
    with torch.no_grad():
        roll = lower(subs, "greedy")
    assert torch.equal(prize, -roll.cost[:, 0])
    assert torch.equal(actions, roll.actions[:, 0])


def test_passes_of_any_size_give_the_same_routes(models, monkeypatch):
    """Eval-mode routes do not depend on the rest of their batch, so the pass size,
    which bounds memory, changes no route."""
    _, lower = models
    subs = _subsets(5, end=True)
    whole = best_routes(lower, subs, LowerDecode(8))
    monkeypatch.setattr(adapter, "ROUTES_PER_PASS", 16)  # two subsets per pass
    split = best_routes(lower, subs, LowerDecode(8))
    assert torch.equal(whole[0], split[0])
    width = whole[1].shape[1]
    assert torch.equal(torch.nn.functional.pad(split[1], (0, width - split[1].shape[1])), whole[1])


@pytest.mark.parametrize("seed", range(3))
def test_samples_never_lose_against_the_greedy_copies(models, seed):
    _, lower = models
    subs = _subsets(seed + 10)
    copies = best_routes(lower, subs, LowerDecode(4))[0]
    sampled = best_routes(lower, subs, LowerDecode(4, 3), torch.Generator().manual_seed(seed))[0]
    assert bool((sampled >= copies).all())


def test_sampled_routes_follow_the_generator(models):
    _, lower = models
    subs = _subsets(6)
    decode = LowerDecode(2, 6)
    a = best_routes(lower, subs, decode, torch.Generator().manual_seed(3))
    b = best_routes(lower, subs, decode, torch.Generator().manual_seed(3))
    assert torch.equal(a[0], b[0])
    assert torch.equal(a[1], b[1])


@pytest.mark.parametrize("seed", range(4))
def test_solver_with_lower_copies_is_checked_and_never_worse_than_greedy(
    models, seed, solver_instances
):
    upper, lower = models
    insts = solver_instances(seed)
    greedy = solve_dldrl(upper, lower, insts, "greedy", precision="fp32")
    better = solve_dldrl(
        upper, lower, insts, "greedy", precision="fp32", lower_decode=LowerDecode(8)
    )
    results = check_all(insts, better)
    assert all(r.feasible for r in results), [r.errors for r in results if not r.feasible]
    for g, s, r in zip(greedy, better, results, strict=True):
        # One allocation, each UAV's best route: never fewer tasks than the greedy route.
        assert s.objective >= g.objective, s.name
        assert r.objective == pytest.approx(s.objective)
        assert s.method == "dl-drl-laug8"


@pytest.mark.parametrize(
    ("seed", "draw", "samples", "augment", "decode", "method"),
    [
        (9, 0, 3, 10, LowerDecode(4, 3), "dl-drl-sampling3-aug10-laug4-lsampling3"),
        # Copies beyond 8 have their own task orders: each candidate re-routed by
        # ``top`` maps back through its own copy's order.
        (3, 1, 2, 11, LowerDecode(4, 1, 3), "dl-drl-sampling2-aug11-laug4-lsampling1-ltop3"),
    ],
)
def test_solver_with_every_kind_of_copy_and_sample_is_checked(
    models, solver_instances, seed, draw, samples, augment, decode, method
):
    upper, lower = models
    insts = solver_instances(seed)
    sols = solve_dldrl(
        upper,
        lower,
        insts,
        "sampling",
        samples=samples,
        generator=torch.Generator().manual_seed(draw),
        augment=augment,
        precision="fp32",
        lower_decode=decode,
    )
    results = check_all(insts, sols)
    assert all(r.feasible for r in results), [r.errors for r in results if not r.feasible]
    assert {s.method for s in sols} == {method}
    for s, r in zip(sols, results, strict=True):
        assert r.objective == pytest.approx(s.objective)


def test_ranking_uses_the_best_routes(models):
    """With lower copies the reward of every allocation is the sum of each UAV's best
    route, so the solution is at least the best allocation under greedy routes."""
    upper, lower = models
    insts = generate_instances(30, 3, 4, 11, max_distance=1.5)
    kw = {"samples": 8, "precision": "fp32"}
    plain = solve_dldrl(
        upper, lower, insts, "sampling", generator=torch.Generator().manual_seed(2), **kw
    )
    better = solve_dldrl(
        upper,
        lower,
        insts,
        "sampling",
        generator=torch.Generator().manual_seed(2),
        lower_decode=LowerDecode(8),
        **kw,
    )
    assert all(b.objective >= p.objective for b, p in zip(better, plain, strict=True))


@pytest.mark.parametrize("seed", range(3))
def test_top_candidates_only_improve_on_the_greedy_ranking(models, seed):
    """Re-routing the M best candidates by greedy routes: never below the best under
    greedy routes, never above re-routing all of them, and M >= candidates is all."""
    upper, lower = models
    insts = generate_instances(30, 3, 4, 20 + seed, max_distance=1.5)
    kw = {"samples": 6, "precision": "fp32", "augment": 2}

    def solve(decode: LowerDecode) -> list:
        gen = torch.Generator().manual_seed(seed)
        return solve_dldrl(
            upper, lower, insts, "sampling", generator=gen, lower_decode=decode, **kw
        )

    plain, top2, every = solve(GREEDY_ROUTES), solve(LowerDecode(8, 0, 2)), solve(LowerDecode(8))
    beyond = solve(LowerDecode(8, 0, 12))  # 2 copies x 6 samples: every candidate
    results = check_all(insts, top2)
    assert all(r.feasible for r in results), [r.errors for r in results if not r.feasible]
    assert {s.method for s in top2} == {"dl-drl-sampling6-aug2-laug8-ltop2"}
    for p, t, e, b in zip(plain, top2, every, beyond, strict=True):
        assert p.objective <= t.objective <= e.objective
        assert (b.routes, b.objective) == (e.routes, e.objective)
