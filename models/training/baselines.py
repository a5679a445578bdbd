"""REINFORCE baselines (paper eq. 19; Kool et al. Sec. 4).

All baselines speak *cost* (lower is better), never reward.

* :class:`ExponentialBaseline`: a running mean of batch costs, b <- beta*b + (1-beta)*mean.
* :class:`RolloutBaseline`: a frozen copy of the policy decoded greedily. Its values for
  an epoch's data are precomputed before the epoch. At each epoch end the candidate
  challenges it on a separate evaluation set with a one-sided paired t-test; it
  replaces the baseline if it is better at level alpha, and a fresh evaluation set is
  drawn after every replacement.
* :class:`WarmupBaseline`: the exponential baseline for the first warm-up epochs, mixed
  towards the rollout baseline. This is the fixed version (Kool issue #51 / PR #56):
  ``alpha`` stops at 1, and the mix is ``alpha * b_rollout + (1 - alpha) * b_exp``.
* :class:`SharedSampleBaseline`: POMO-style; K samples per instance, their mean cost is
  the baseline of each. A deviation from the paper, see docs/paper-mapping.md.
"""

from __future__ import annotations

import copy
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Generic

import numpy as np
import torch
from scipy.stats import ttest_rel
from torch import Tensor

from models.training.protocols import BatchT, Dataset, Policy


def greedy_costs(policy: Policy[BatchT], dataset: Dataset[BatchT], batch_size: int) -> np.ndarray:
    """[len(dataset)] float64 greedy costs, decoded in eval mode without gradients."""
    was_training = policy.training
    policy.eval()
    out = []
    with torch.no_grad():
        for start in range(0, len(dataset), batch_size):
            idx = np.arange(start, min(start + batch_size, len(dataset)))
            out.append(policy(dataset.batch(idx), "greedy", 1).cost[:, 0].double().cpu())
    policy.train(was_training)
    return torch.cat(out).numpy() if out else np.zeros(0)


@dataclass(frozen=True)
class EpochEndReport:
    """What a baseline decided at an epoch end (logged as ``baseline/*``)."""

    updated: bool = False
    p_value: float | None = None
    candidate_cost: float | None = None
    baseline_cost: float | None = None


class Baseline(ABC, Generic[BatchT]):
    #: Solutions sampled per instance during training.
    samples: int = 1

    def prepare_epoch(self, dataset: Dataset[BatchT], batch_size: int) -> Tensor | None:
        """Precompute per-instance baseline values for an epoch, if the baseline has any."""
        return None

    @abstractmethod
    def eval(self, cost: Tensor, precomputed: Tensor | None) -> Tensor:
        """Baseline values [B, S] for sampled costs ``cost`` [B, S] (detached)."""

    def epoch_end(self, policy: Policy[BatchT], epoch: int) -> EpochEndReport:
        return EpochEndReport()

    @abstractmethod
    def state_dict(self) -> dict[str, Any]: ...

    @abstractmethod
    def load_state_dict(self, state: dict[str, Any]) -> None: ...


class ExponentialBaseline(Baseline[BatchT]):
    def __init__(self, beta: float = 0.8) -> None:
        if not 0.0 <= beta < 1.0:
            raise ValueError(f"exponential baseline: beta must be in [0, 1), got {beta}")
        self.beta = beta
        self.value: float | None = None

    def eval(self, cost: Tensor, precomputed: Tensor | None) -> Tensor:
        mean = float(cost.detach().mean())
        self.value = mean if self.value is None else self.beta * self.value + (1 - self.beta) * mean
        return torch.full_like(cost, self.value)

    def state_dict(self) -> dict[str, Any]:
        return {"value": self.value}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.value = state["value"]


class RolloutBaseline(Baseline[BatchT]):
    """Greedy rollout of a frozen policy copy, challenged by a paired t-test.

    Args:
        policy: the policy being trained; a deep copy becomes the baseline.
        make_eval_dataset: ``k -> dataset``, the k-th evaluation set. Drawing by index
            keeps the sets reproducible across resumes; k grows on every replacement.
        alpha: significance level of the one-sided test.
        batch_size: batch size for the greedy rollouts.
        restore_dataset: rebuilds an evaluation set from its ``state_dict()``; needed
            when the sets cannot be redrawn from their index (they are then stored).
    """

    def __init__(
        self,
        policy: Policy[BatchT],
        make_eval_dataset: Callable[[int], Dataset[BatchT]],
        alpha: float = 0.05,
        batch_size: int = 1024,
        restore_dataset: Callable[[dict[str, Any]], Dataset[BatchT]] | None = None,
    ) -> None:
        if not 0.0 < alpha < 1.0:
            raise ValueError(f"rollout baseline: alpha must be in (0, 1), got {alpha}")
        self.make_eval_dataset = make_eval_dataset
        self.restore_dataset = restore_dataset
        self.alpha = alpha
        self.batch_size = batch_size
        self.eval_index = -1
        self.policy: Policy[BatchT] = copy.deepcopy(policy)
        self.replaced_at_epoch = -1
        self._refresh()

    def _refresh(self) -> None:
        """Take a new evaluation set and the baseline's greedy costs on it."""
        for p in self.policy.parameters():
            p.requires_grad_(False)
        self.eval_index += 1
        self.dataset = self.make_eval_dataset(self.eval_index)
        self.values = greedy_costs(self.policy, self.dataset, self.batch_size)

    def revalue(self) -> None:
        """Recompute the baseline's costs on the current evaluation set, e.g. after a
        component the costs depend on (the lower layer) has changed."""
        self.values = greedy_costs(self.policy, self.dataset, self.batch_size)

    def set_policy(self, policy: Policy[BatchT], epoch: int) -> None:
        self.policy.load_state_dict(copy.deepcopy(policy.state_dict()))
        self.replaced_at_epoch = epoch
        self._refresh()

    def prepare_epoch(self, dataset: Dataset[BatchT], batch_size: int) -> Tensor:
        return torch.from_numpy(greedy_costs(self.policy, dataset, max(batch_size, 1)))

    def eval(self, cost: Tensor, precomputed: Tensor | None) -> Tensor:
        if precomputed is None:
            raise ValueError("rollout baseline: values were not precomputed for this epoch")
        return precomputed.to(cost)[:, None].expand_as(cost)

    def challenge(self, policy: Policy[BatchT]) -> EpochEndReport:
        """One-sided paired t-test of ``policy`` against the baseline on the eval set."""
        candidate = greedy_costs(policy, self.dataset, self.batch_size)
        cand_mean, base_mean = float(candidate.mean()), float(self.values.mean())
        p_value: float | None = None
        if cand_mean < base_mean:
            diff = candidate - self.values
            if np.all(diff == diff[0]):
                # Identical shift on every instance: t is infinite, the test is moot.
                p_value = 0.0
            else:
                t, p = ttest_rel(candidate, self.values)
                p_value = float(p) / 2 if t < 0 else 1.0 - float(p) / 2
        return EpochEndReport(False, p_value, cand_mean, base_mean)

    def epoch_end(self, policy: Policy[BatchT], epoch: int) -> EpochEndReport:
        report = self.challenge(policy)
        if report.p_value is not None and report.p_value < self.alpha:
            self.set_policy(policy, epoch)
            return EpochEndReport(True, report.p_value, report.candidate_cost, report.baseline_cost)
        return report

    def state_dict(self) -> dict[str, Any]:
        # An evaluation set that cannot be redrawn from its index alone (one built
        # from another model's rollouts, say) is stored whole, for exact resumes.
        stored = getattr(self.dataset, "state_dict", None)
        return {
            "policy": copy.deepcopy(self.policy.state_dict()),
            "eval_index": self.eval_index,
            "values": torch.from_numpy(self.values.copy()),
            "replaced_at_epoch": self.replaced_at_epoch,
            "dataset": stored() if callable(stored) else None,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.policy.load_state_dict(state["policy"])
        self.eval_index = int(state["eval_index"])
        stored = state.get("dataset")
        if stored is not None:
            if self.restore_dataset is None:
                raise ValueError("rollout baseline: a stored evaluation set needs restore_dataset")
            self.dataset = self.restore_dataset(stored)
        else:
            self.dataset = self.make_eval_dataset(self.eval_index)
        self.values = torch.as_tensor(state["values"], dtype=torch.float64).numpy()
        self.replaced_at_epoch = int(state["replaced_at_epoch"])


class WarmupBaseline(Baseline[BatchT]):
    """Exponential baseline during warm-up, blended into the rollout baseline."""

    def __init__(
        self,
        rollout: RolloutBaseline[BatchT],
        warmup_epochs: int = 1,
        beta: float = 0.8,
    ) -> None:
        if warmup_epochs < 1:
            raise ValueError("warm-up baseline: warmup_epochs must be >= 1")
        self.rollout = rollout
        self.exponential: ExponentialBaseline[BatchT] = ExponentialBaseline(beta)
        self.warmup_epochs = warmup_epochs
        self.alpha = 0.0

    def prepare_epoch(self, dataset: Dataset[BatchT], batch_size: int) -> Tensor | None:
        return self.rollout.prepare_epoch(dataset, batch_size) if self.alpha > 0 else None

    def eval(self, cost: Tensor, precomputed: Tensor | None) -> Tensor:
        if self.alpha >= 1.0:
            return self.rollout.eval(cost, precomputed)
        exp = self.exponential.eval(cost, None)
        if self.alpha <= 0.0:
            return exp
        return self.alpha * self.rollout.eval(cost, precomputed) + (1 - self.alpha) * exp

    def epoch_end(self, policy: Policy[BatchT], epoch: int) -> EpochEndReport:
        report = self.rollout.epoch_end(policy, epoch)
        if self.alpha < 1.0:
            # The fix of Kool #51: alpha saturates at 1 instead of growing past it.
            self.alpha = min(1.0, (epoch + 1) / self.warmup_epochs)
        return report

    def state_dict(self) -> dict[str, Any]:
        return {
            "rollout": self.rollout.state_dict(),
            "exponential": self.exponential.state_dict(),
            "alpha": self.alpha,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.rollout.load_state_dict(state["rollout"])
        self.exponential.load_state_dict(state["exponential"])
        self.alpha = float(state["alpha"])


class SharedSampleBaseline(Baseline[BatchT]):
    """POMO-style: K samples per instance; each sample's baseline is their mean cost."""

    def __init__(self, samples: int = 8) -> None:
        if samples < 2:
            raise ValueError(f"shared-sample baseline: needs >= 2 samples, got {samples}")
        self.samples = samples

    def eval(self, cost: Tensor, precomputed: Tensor | None) -> Tensor:
        return cost.detach().mean(dim=1, keepdim=True).expand_as(cost)

    def state_dict(self) -> dict[str, Any]:
        return {"samples": self.samples}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.samples = int(state["samples"])
