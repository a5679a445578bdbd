"""Imitation losses and trainer (models/training/imitation.py)."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch

from classical.pyvrp_solver import solve_pyvrp
from models.lower.attention_model import AttentionModel, LowerModelConfig
from models.lower.subproblems import Subproblem, uniform_batch
from models.problem.checker import check_solution
from models.problem.generate import uniform_coords
from models.problem.instance import Instance
from models.training.imitation import (
    ImitationTrainer,
    LowerImitation,
    LowerLabels,
    UpperImitation,
    lower_imitation_loss,
    lower_loss_fn,
    reversed_routes,
    upper_imitation_loss,
)
from models.training.reinforce import OptimConfig
from models.upper.allocation_model import AllocationPolicy, UpperModelConfig

TINY = LowerModelConfig(embed_dim=16, n_heads=2, n_layers=1, ff_hidden=32)
TINY_UPPER = UpperModelConfig(n_uavs=3, embed_dim=16, n_heads=2, n_layers=1, ff_hidden=32)


def _lower(seed: int = 0) -> AttentionModel:
    torch.manual_seed(seed)
    return AttentionModel(TINY).eval()


def test_teacher_forcing_the_models_own_greedy_routes_gives_their_log_likelihood():
    model = _lower()
    batch = uniform_batch(uniform_coords(3, 0, 6, 10), 2.0)
    with torch.no_grad():
        roll = model(batch, "greedy")
        ll = model.route_log_likelihood(batch, roll.actions[:, 0])
    assert torch.allclose(ll.sum(1), roll.log_likelihood[:, 0], atol=1e-4)
    # Every step after the return to the depot scores 0.
    steps = (roll.actions[:, 0] > 0).sum(1)
    for b, n in enumerate(steps.tolist()):
        assert torch.all(ll[b, n + 1 :] == 0)
        assert torch.all(ll[b, : n + 1] < 0)


def test_reversed_routes_keep_their_padding_at_the_end():
    a = torch.tensor([[3, 1, 2, 0], [5, 0, 0, 0], [0, 0, 0, 0]])
    assert reversed_routes(a).tolist() == [[2, 1, 3, 0], [5, 0, 0, 0], [0, 0, 0, 0]]


def _subsets_and_routes(count: int, n: int, seed: int) -> LowerLabels:
    """``count`` uniform OP instances with PyVRP's route of each (50 iterations:
    the same on every machine), as lower labels."""
    coords = uniform_coords(seed, 0, count, n)
    subs, routes = [], []
    for c in coords:
        inst = Instance(c[0], c[1:], 1, 2.0)
        sol = solve_pyvrp(inst, 60.0, 0, iterations=50)
        assert check_solution(inst, sol).feasible
        subs.append(Subproblem(c[0], c[1:], np.ones(n, dtype=np.float32), 2.0, np.arange(n)))
        routes.append(sol.routes[0])
    return LowerLabels(subs, routes)


@pytest.fixture(scope="module")
def labels() -> LowerLabels:
    return _subsets_and_routes(64, 10, 5)


def test_the_better_direction_never_costs_more_than_the_given_one(labels):
    model = _lower()
    batch, actions = labels.batch(list(range(16)))
    with torch.no_grad():
        better, given, both = (
            lower_imitation_loss(model, batch, actions, LowerImitation(d, False))[0]
            for d in ("better", "given", "both")
        )
    assert float(better) <= float(given) + 1e-6
    assert float(better) <= float(both) + 1e-6


def test_a_route_the_mask_forbids_is_skipped_not_infinite(labels):
    model = _lower()
    batch, actions = labels.batch([0, 1, 2])
    # Row 0 now has D = 0: its route cannot be flown at all.
    short = torch.tensor([0.0, 2.0, 2.0], dtype=torch.float64)
    batch = type(batch)(
        batch.coords, batch.prizes, batch.node_valid, batch.choosable, short, batch.task_ids
    )
    loss, stats = lower_imitation_loss(model, batch, actions, LowerImitation("better", False))
    assert torch.isfinite(loss)
    assert stats["skipped"] == 1.0
    loss.backward()
    assert all(torch.isfinite(p.grad).all() for p in model.parameters() if p.grad is not None)


def _greedy_objective(model: AttentionModel, count: int, n: int) -> float:
    batch = uniform_batch(uniform_coords(77, 0, count, n), 2.0)
    with torch.no_grad():
        return float(-model.eval()(batch, "greedy").cost.mean())


def test_a_micro_imitation_lowers_the_loss_and_raises_the_held_out_objective(labels):
    model = _lower()
    before = _greedy_objective(model, 64, 10)
    trainer = ImitationTrainer(model, OptimConfig(lr=3e-3), seed=0)
    loss = lower_loss_fn(model, labels, LowerImitation(), trainer.generator)
    first = trainer.train_epoch(len(labels), 16, loss)
    for _ in range(14):
        last = trainer.train_epoch(len(labels), 16, loss)
    after = _greedy_objective(model, 64, 10)
    assert last.loss < 0.8 * first.loss
    assert after > before + 0.5, (before, after)


def test_a_resumed_trainer_continues_exactly(labels):
    a = _lower()
    ta = ImitationTrainer(a, OptimConfig(lr=1e-3), seed=3)
    ta.train_epoch(len(labels), 16, lower_loss_fn(a, labels, LowerImitation(), ta.generator))
    b = copy.deepcopy(a)
    tb = ImitationTrainer(b, OptimConfig(lr=1e-3), seed=99)
    tb.load_state_dict(copy.deepcopy(ta.state_dict()))
    sa = ta.train_epoch(len(labels), 16, lower_loss_fn(a, labels, LowerImitation(), ta.generator))
    sb = tb.train_epoch(len(labels), 16, lower_loss_fn(b, labels, LowerImitation(), tb.generator))
    assert sa.loss == sb.loss
    assert all(
        torch.equal(x, y)
        for x, y in zip(a.state_dict().values(), b.state_dict().values(), strict=False)
    )


def _upper_case(seed: int) -> tuple[AllocationPolicy, torch.Tensor, torch.Tensor]:
    torch.manual_seed(seed)
    policy = AllocationPolicy(TINY_UPPER)
    rng = np.random.default_rng(seed)
    coords = torch.from_numpy(uniform_coords(seed, 0, 5, 9))
    label = torch.from_numpy(rng.integers(-1, 3, size=(5, 9)))
    return policy, coords, label


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_cheapest_of_all_renamings_is_never_above_the_policy_alignment(seed):
    policy, coords, label = _upper_case(seed)
    with torch.no_grad():
        aligned, _ = upper_imitation_loss(policy, coords, label, UpperImitation("policy"))
        best, _ = upper_imitation_loss(policy, coords, label, UpperImitation("permutation"))
    assert float(best) <= float(aligned) + 1e-5


def test_renaming_the_teachers_uavs_changes_nothing_under_either_alignment():
    policy, coords, label = _upper_case(4)
    renamed = torch.where(label >= 0, (label + 1) % 3, label)
    for align in ("policy", "permutation"):
        with torch.no_grad():
            a, _ = upper_imitation_loss(policy, coords, label, UpperImitation(align))
            b, _ = upper_imitation_loss(policy, coords, renamed, UpperImitation(align))
        assert torch.allclose(a, b), align


def test_masked_unvisited_tasks_are_not_in_the_loss_and_nearest_ones_are():
    policy, coords, label = _upper_case(5)
    _, masked = upper_imitation_loss(policy, coords, label, UpperImitation("policy", "mask"))
    _, nearest = upper_imitation_loss(policy, coords, label, UpperImitation("policy", "nearest"))
    assert masked["labelled"] == float((label >= 0).sum())
    assert nearest["labelled"] == float(label.numel())


def test_labels_of_a_larger_fleet_are_refused():
    policy, coords, label = _upper_case(6)
    with pytest.raises(ValueError, match="V = 3"):
        upper_imitation_loss(policy, coords, label.clamp(max=2) + 1, UpperImitation())
