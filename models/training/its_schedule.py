"""The interactive training strategy (paper Algorithm 1) as data.

The paper's pseudo-code is garbled (its ``end if`` lines do not match its ``if``
lines). The reading implemented here, with the authors' code
(``UAV4/fleet_v4/run.py``) as evidence, uses 1-based upper epochs e = 1..E:

* pre-training: ``E_p`` lower-layer epochs on uniform OP data (lines 1-3);
* every upper epoch starts with one upper-layer REINFORCE epoch (line 5);
* intensive process, while ``e <= E_t``: when ``e % E_c == 0``, generate one lower
  dataset from the upper policy's rollouts of that epoch (``V x epoch_size``
  subsets) and train the lower layer ``E_c`` epochs on it, one slice of
  ``epoch_size`` subsets per epoch (lines 6-10). The authors' code trains V
  epochs here, which equals E_c in both of the paper's settings (U4: 4, U6: 6);
* alternate process, ``e > E_t``: after every upper epoch generate a dataset and
  train the lower layer one epoch (lines 12-13). The authors hard-code the switch
  at 0-based epoch 10 for U4; we use E_t as the paper says.

After every lower-layer phase a ``refresh_baseline`` step gives the upper baseline
the new lower model, so that the next challenge compares like with like.
Ablations are the same schedule with parts removed; DL-DRL-I never trains the
lower layer on upper data. ``lower-only`` is DL-DRL-I's mirror, for continuing a
trained pair: the upper policy stays frozen and every epoch rolls it into a new
lower dataset, trains the lower layer one epoch on it and revalues the upper
baseline with the new lower model (whose objective picks the versions to register).
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from typing import Literal

StepKind = Literal[
    "pretrain_lower",
    "train_upper",
    "generate_lower_data",
    "train_lower",
    "refresh_baseline",
    "generate_labels",
    "imitate_upper",
    "generate_lower_labels",
    "imitate_lower",
]
Phase = Literal["pretrain", "imitate", "intensive", "alternate", "independent", "lower-only"]
Placement = Literal["after-pretrain", "replace-pretrain"]
PLACEMENTS: tuple[Placement, ...] = ("after-pretrain", "replace-pretrain")
Variant = Literal[
    "its",  # the full strategy
    "no-pretrain",  # ablation "ITS/pre-training"
    "no-intensive",  # ablation "ITS/intensive"
    "no-pretrain-no-intensive",  # ablation "ITS/pre-training&intensive"
    "independent",  # DL-DRL-I: layers trained independently
    "lower-only",  # the upper policy frozen, the lower layer trained on its allocations
]
VARIANTS: tuple[Variant, ...] = (
    "its",
    "no-pretrain",
    "no-intensive",
    "no-pretrain-no-intensive",
    "independent",
    "lower-only",
)


@dataclass(frozen=True)
class ITSConfig:
    """Algorithm 1's inputs. Paper: E_p=5, E=100; U4 E_t=8, E_c=4; U6 E_t=12, E_c=6."""

    pretrain_epochs: int = 5
    epochs: int = 100
    intensive_epochs: int = 8
    continuous_epochs: int = 4
    variant: Variant = "its"
    #: Epochs of imitation of a teacher (not in the paper; 0: the paper's ITS). They
    #: run before upper epoch 1: after the pre-training, or in its place.
    imitate_upper_epochs: int = 0
    imitate_lower_epochs: int = 0
    imitate_placement: Placement = "after-pretrain"

    def __post_init__(self) -> None:
        if self.imitate_upper_epochs < 0 or self.imitate_lower_epochs < 0:
            raise ValueError("its: imitate_upper_epochs and imitate_lower_epochs must be >= 0")
        if self.imitate_placement not in PLACEMENTS:
            raise ValueError(
                f"its: imitate_placement must be one of {PLACEMENTS}, "
                f"got {self.imitate_placement!r}"
            )
        if self.pretrain_epochs < 0 or self.epochs < 0:
            raise ValueError("its: pretrain_epochs and epochs must be >= 0")
        if self.intensive_epochs < 0:
            raise ValueError("its: intensive_epochs must be >= 0")
        if self.continuous_epochs < 1:
            raise ValueError("its: continuous_epochs must be >= 1")
        if self.variant not in VARIANTS:
            raise ValueError(f"its: variant must be one of {VARIANTS}, got {self.variant!r}")


@dataclass(frozen=True)
class Step:
    """One unit of work of the schedule.

    ``epoch`` is the 1-based upper epoch (0 during pre-training); ``index`` is the
    step's position in the whole schedule, used as the resume cursor; for
    ``train_lower`` steps ``lower_epoch`` numbers the lower-layer epochs globally and
    ``slice_index``/``n_slices`` say which part of the generated dataset to use.
    """

    index: int
    kind: StepKind
    phase: Phase
    epoch: int
    lower_epoch: int = -1
    slice_index: int = 0
    n_slices: int = 1


def its_schedule(cfg: ITSConfig) -> Iterator[Step]:
    """Yield the steps of Algorithm 1 in order (a pure function of ``cfg``)."""
    imitates = cfg.imitate_upper_epochs + cfg.imitate_lower_epochs > 0
    pretrain = (
        0
        if cfg.variant in ("no-pretrain", "no-pretrain-no-intensive")
        or (imitates and cfg.imitate_placement == "replace-pretrain")
        else cfg.pretrain_epochs
    )
    intensive = (
        0 if cfg.variant in ("no-intensive", "no-pretrain-no-intensive") else cfg.intensive_epochs
    )
    index = 0
    lower_epoch = 0
    for _ in range(pretrain):
        yield Step(index, "pretrain_lower", "pretrain", 0, lower_epoch)
        index += 1
        lower_epoch += 1
    if pretrain:
        # The upper baseline was built around the untrained lower model; without this
        # the first upper t-test would reward the pretraining, not the upper policy.
        yield Step(index, "refresh_baseline", "pretrain", 0)
        index += 1
    if imitates:
        for step in imitation_steps(cfg, index):
            yield step
            index += 1
    for e in range(1, cfg.epochs + 1):
        if cfg.variant == "lower-only":
            # At V = 4 the greedy lower routes lose more tasks than the allocation
            # (docs/RESULTS.md, "Where the tasks are lost"), and a lower epoch costs
            # a fraction of an upper one: this spends a continuation on that layer.
            kinds: tuple[StepKind, ...] = ("generate_lower_data", "train_lower", "refresh_baseline")
            for kind in kinds:
                lower = lower_epoch if kind == "train_lower" else -1
                yield Step(index, kind, "lower-only", e, lower)
                index += 1
            lower_epoch += 1
            continue
        if cfg.variant == "independent":
            yield Step(index, "train_upper", "independent", e)
            index += 1
            continue
        phase: Phase = "intensive" if e <= intensive else "alternate"
        yield Step(index, "train_upper", phase, e)
        index += 1
        if phase == "intensive":
            if e % cfg.continuous_epochs != 0:
                continue
            n_lower = cfg.continuous_epochs
        else:
            n_lower = 1
        yield Step(index, "generate_lower_data", phase, e)
        index += 1
        for k in range(n_lower):
            yield Step(index, "train_lower", phase, e, lower_epoch, k, n_lower)
            index += 1
            lower_epoch += 1
        # The upper baseline's frozen lower model is replaced by the new one, and
        # its evaluation values recomputed, before the next upper epoch challenges it.
        yield Step(index, "refresh_baseline", phase, e)
        index += 1


def imitation_steps(cfg: ITSConfig, first: int) -> Iterator[Step]:
    """The imitation phase from schedule position ``first``: the teacher labels the
    training instances, the upper layer imitates them; then the teacher routes the
    subsets of the (imitated) upper policy's own allocations, which the lower layer
    imitates, since those are the subsets it will route. ``slice_index`` numbers
    each layer's imitation epochs (of ``n_slices``). The closing ``refresh_baseline``
    makes the imitated pair the upper layer's rollout baseline."""
    index = first
    u, lo = cfg.imitate_upper_epochs, cfg.imitate_lower_epochs
    if u:
        yield Step(index, "generate_labels", "imitate", 0)
        index += 1
        for k in range(u):
            yield Step(index, "imitate_upper", "imitate", 0, -1, k, u)
            index += 1
    if lo:
        yield Step(index, "generate_lower_labels", "imitate", 0)
        index += 1
        for k in range(lo):
            yield Step(index, "imitate_lower", "imitate", 0, -1, k, lo)
            index += 1
    yield Step(index, "refresh_baseline", "imitate", 0)


def paper_its_config(n_uavs: int, epochs: int = 100) -> ITSConfig:
    """The paper's settings for U4 and U6 (Sec. V-A)."""
    if n_uavs == 4:
        return ITSConfig(5, epochs, 8, 4)
    if n_uavs == 6:
        return ITSConfig(5, epochs, 12, 6)
    raise ValueError(f"the paper gives ITS settings for 4 and 6 UAVs, not {n_uavs}")
