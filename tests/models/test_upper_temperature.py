"""A sampling temperature for the upper layer's training rollouts (issue 12 §0).

The policy at temperature T is softmax(logits / T): the sequential decoder draws
from it and the one-pass re-scoring scores it; greedy decodes do not change."""

from __future__ import annotations

from collections.abc import Callable

import pytest
import torch

from models.configs import ConfigError
from models.dldrl import DLDRLPolicy, uniform_instance_batch
from models.lower.attention_model import AttentionModel, LowerModelConfig
from models.training.layers import UpperLayer, build_models
from models.upper.allocation_model import AllocationPolicy, UpperModelConfig
from models.upper.fleet_model import FleetAllocationPolicy
from pipeline.config import ITSRunConfig

PAPER = UpperModelConfig(n_uavs=3, embed_dim=16, n_heads=2, n_layers=1, ff_hidden=32)
FLEET = UpperModelConfig(embed_dim=16, n_heads=2, n_layers=1, ff_hidden=32, kind="fleet")
LOWER = LowerModelConfig(embed_dim=16, n_heads=2, n_layers=1, ff_hidden=32)


def _paper(seed: int) -> tuple[AllocationPolicy, torch.Tensor]:
    torch.manual_seed(seed)
    model = AllocationPolicy(PAPER)
    return model, model.encode(torch.rand(4, 13, 2))[:, 1:]


@pytest.mark.parametrize("seed", range(3))
@pytest.mark.parametrize("t", [0.5, 2.0])
def test_rescoring_gives_the_sequential_log_likelihood_at_any_temperature(seed, t):
    model, tasks = _paper(seed)
    with torch.no_grad():
        uav, logp = model.decode_sequential(tasks, "sample", torch.Generator().manual_seed(1), t)
    torch.testing.assert_close(model.score(tasks, uav, t), logp, atol=1e-5, rtol=1e-5)
    # ... and is the log-softmax of the logits divided by T, step by step.
    at_one = model.score(tasks, uav)
    assert not torch.allclose(at_one, logp)
    fleet = FleetAllocationPolicy(FLEET)
    ranges = torch.rand(4, 3) + 1.0
    ft = fleet.encode(torch.rand(4, 13, 2), torch.rand(4, 12), None)[:, 1:]
    with torch.no_grad():
        fu, flogp = fleet.decode_sequential(ft, ranges, "sample", torch.Generator(), t)
    torch.testing.assert_close(fleet.score(ft, fu, ranges, t), flogp, atol=1e-5, rtol=1e-5)


def test_the_temperature_divides_the_logits_by_hand() -> None:
    """One task, V = 3: the step's log p at T is log_softmax(logits / T)."""
    model, tasks = _paper(0)
    tasks = tasks[:, :1]
    context = torch.zeros(4, 1, 3 * PAPER.embed_dim)  # nothing allocated before task 0
    logits = torch.log_softmax(model._contexts_to_logp(context, model._task_term(tasks)), -1)
    for t in (0.25, 3.0):
        for u in range(3):
            uav = torch.full((4, 1), u)
            expected = torch.log_softmax(logits / t, dim=-1)[:, 0, u]
            torch.testing.assert_close(model.score(tasks, uav, t)[:, 0], expected)


def test_greedy_is_the_same_at_every_temperature_and_cold_sampling_is_greedy() -> None:
    model, tasks = _paper(2)
    with torch.no_grad():
        greedy = model.allocate(tasks, "greedy").uav
        for t in (0.3, 1.0, 4.0):
            assert torch.equal(model.allocate(tasks, "greedy", temperature=t).uav, greedy)
        cold = model.allocate(tasks, "sample", 8, torch.Generator().manual_seed(0), 1e-4)
    assert torch.equal(cold.uav, greedy.expand_as(cold.uav))


def test_the_policy_samples_at_its_temperature_and_decodes_greedy_at_one(monkeypatch) -> None:
    model, _ = _paper(3)
    torch.manual_seed(3)
    policy = DLDRLPolicy(model, AttentionModel(LOWER), temperature=0.5)
    seen: list[float] = []
    real = AllocationPolicy.allocate

    def spy(self, tasks, decode="greedy", samples=1, generator=None, temperature=1.0):
        seen.append(temperature)
        return real(self, tasks, decode, samples, generator, temperature)

    monkeypatch.setattr(AllocationPolicy, "allocate", spy)
    batch = uniform_instance_batch(torch.rand(2, 9, 2).numpy(), 2.0)
    with torch.no_grad():
        policy(batch, "sample", 2, torch.Generator())
        policy(batch, "greedy")
    assert seen == [0.5, 1.0]


@pytest.mark.parametrize("bad", [0.0, -1.0, float("nan"), float("inf")])
def test_a_temperature_must_be_finite_and_positive(bad) -> None:
    model, tasks = _paper(0)
    with pytest.raises(ValueError, match="temperature"):
        model.allocate(tasks, "sample", temperature=bad)
    with pytest.raises(ValueError, match="temperature"):
        DLDRLPolicy(model, AttentionModel(LOWER), temperature=bad)


def test_the_config_sets_the_upper_layers_temperature(
    its_config: Callable[[str], ITSRunConfig],
) -> None:
    cfg = its_config("[upper]\ntemperature = 0.7\n")
    assert cfg.upper.temperature == 0.7
    upper, lower = build_models(cfg)
    assert UpperLayer(cfg, upper, lower).policy.temperature == 0.7
    assert its_config("").upper.temperature == 1.0  # the paper's


@pytest.mark.parametrize(
    ("text", "where"),
    [
        ("[upper]\ntemperature = 0\n", "temperature"),
        ("[upper]\ntemperature = nan\n", "temperature"),
        ("[lower]\ntemperature = 0.5\n", "lower.temperature"),
    ],
)
def test_bad_temperatures_are_refused_by_name(
    its_config: Callable[[str], ITSRunConfig], text: str, where: str
) -> None:
    with pytest.raises(ConfigError, match=where):
        its_config(text)
