"""Upper layer: the transformer task-allocation policy (paper Sec. IV-A, IV-B).

MDP. Tasks are allocated one per step in their index order (the authors' code);
at step t the state is every UAV's set of tasks allocated so far plus task t, the
action is the UAV that receives task t, and no UAV is ever masked. The episode ends
after N steps. Its reward, the number of tasks the lower layer then executes, is
computed outside this module (:mod:`models.adapter`).

Network. Encoder: separate linear embeddings for the depot and the tasks, then 3
attention layers (d=128, 8 heads, FF 512, batch norm), eqs. 10-14. Decoder: each
UAV's context is the element-wise max over the embeddings of its allocated tasks,
all zeros before its first task (eq. 15; our choice, see docs/paper-mapping.md);
the V contexts are concatenated (eq. 16), projected by Linear(V*d -> d) and an FF
d -> 512 -> d with ReLU (eq. 17); that is concatenated with the current task's
embedding and Linear(2d -> V) + softmax gives the allocation probabilities (eq. 18).
V is fixed at construction; N is free, so a model trained at N=80 solves N=1000.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal, cast

import torch
from torch import Tensor, nn

from models.encoder import Encoder

Decode = Literal["greedy", "sample"]


#: Upper model kinds: the paper's fixed-V decoder, or the V-agnostic one that sees
#: the mission (:mod:`models.upper.fleet_model`).
UPPER_KINDS = ("paper", "fleet")


@dataclass(frozen=True)
class UpperModelConfig:
    """Architecture of the upper model. ``n_uavs`` fixes V for ``kind = "paper"``;
    a ``"fleet"`` model allocates to any V and ignores it."""

    n_uavs: int = 4
    embed_dim: int = 128
    n_heads: int = 8
    n_layers: int = 3
    ff_hidden: int = 512
    kind: str = "paper"

    def __post_init__(self) -> None:
        if self.kind not in UPPER_KINDS:
            raise ValueError(f"upper model: kind must be one of {UPPER_KINDS}, got {self.kind!r}")
        for name in ("n_uavs", "embed_dim", "n_heads", "n_layers", "ff_hidden"):
            if getattr(self, name) < 1:
                raise ValueError(f"upper model: {name} must be >= 1")
        if self.embed_dim % self.n_heads:
            raise ValueError("upper model: embed_dim must be divisible by n_heads")


@dataclass(frozen=True)
class Allocation:
    """S allocations for each of B instances.

    uav: [B, S, N] int64, the UAV (0..V-1) of every task.
    log_likelihood: [B, S], sum over the N steps of log p(action).
    entropy: [B, S], sum over the N steps of the entropy (nats) of the step's
    distribution over UAVs, along the allocation; set only by the re-scoring pass
    (autograd on), where it carries gradients for an entropy bonus; else None.
    """

    uav: Tensor
    log_likelihood: Tensor
    entropy: Tensor | None = None


class AllocationPolicy(nn.Module):
    def __init__(self, config: UpperModelConfig | None = None) -> None:
        super().__init__()
        cfg = config or UpperModelConfig()
        self.config = cfg
        d = cfg.embed_dim
        self.embed_depot = nn.Linear(2, d)
        self.embed_task = nn.Linear(2, d)
        self.encoder = Encoder(d, cfg.n_heads, cfg.n_layers, cfg.ff_hidden)
        self.project_subsets = nn.Linear(cfg.n_uavs * d, d)  # W1, b1 of eq. 17
        self.subset_ff = nn.Sequential(
            nn.Linear(d, cfg.ff_hidden), nn.ReLU(), nn.Linear(cfg.ff_hidden, d)
        )
        self.head = nn.Linear(2 * d, cfg.n_uavs)  # W2, b2 of eq. 18

    @property
    def n_uavs(self) -> int:
        return self.config.n_uavs

    def encode(self, coords: Tensor) -> Tensor:
        """coords: [B, N+1, 2] with the depot at 0. Returns [B, N+1, d]."""
        c = coords.to(torch.float32)
        h = torch.cat([self.embed_depot(c[:, :1]), self.embed_task(c[:, 1:])], dim=1)
        out: Tensor = self.encoder(h)
        return out

    def _contexts_to_logp(
        self, context: Tensor, task_term: Tensor, temperature: float = 1.0
    ) -> Tensor:
        """context: [..., V*d] pooled subsets; task_term: [..., V]. Returns log p [..., V]
        of the policy at ``temperature`` (softmax of logits / temperature)."""
        d = self.config.embed_dim
        subsets = self.subset_ff(self.project_subsets(context))  # H_t^TS, eq. 17
        # eq. 18 with W2 split into its subset half (the task half is in task_term).
        logits = nn.functional.linear(subsets, self.head.weight[:, :d]) + task_term
        logits = logits.float()  # fp32 probabilities even under bf16 autocast
        return torch.log_softmax(tempered(logits, temperature), dim=-1)

    def _task_term(self, tasks: Tensor) -> Tensor:
        """[..., N, V]: the current-task half of eq. 18, for every task at once."""
        d = self.config.embed_dim
        return nn.functional.linear(tasks, self.head.weight[:, d:], self.head.bias)

    def decode_sequential(
        self,
        tasks: Tensor,
        decode: Decode,
        generator: torch.Generator | None,
        temperature: float = 1.0,
    ) -> tuple[Tensor, Tensor]:
        """Step-by-step decoding (the reference). tasks: [BS, N, d].

        Returns (uav [BS, N], log p of each chosen action [BS, N]).
        """
        bs, n, d = tasks.shape
        v = self.n_uavs
        task_term = self._task_term(tasks)
        # Each UAV's context: the running max of its tasks, zeros until its first one.
        # Updated in place at the chosen UAV only (max is exact, so this equals a
        # max-pool over the allocated tasks); few ops per step keep the N sequential
        # steps cheap at N=1000.
        context = tasks.new_zeros(bs * v, d)  # row b*V + u: UAV u of row b
        has_task = torch.zeros(bs * v, 1, dtype=torch.bool, device=tasks.device)
        first = torch.arange(bs, device=tasks.device) * v
        # The layers of _contexts_to_logp as plain functions (the same ops), without
        # the per-call module overhead that dominates N small steps.
        f = nn.functional
        proj = self.project_subsets
        ff1, ff2 = cast(nn.Linear, self.subset_ff[0]), cast(nn.Linear, self.subset_ff[2])
        w_sub = self.head.weight[:, :d]
        chosen: list[Tensor] = []
        logp_chosen: list[Tensor] = []
        for t in range(n):
            hidden = f.linear(context.view(bs, v * d), proj.weight, proj.bias)
            hidden = f.linear(f.relu(f.linear(hidden, ff1.weight, ff1.bias)), ff2.weight, ff2.bias)
            logits = (f.linear(hidden, w_sub) + task_term[:, t]).float()
            logp = torch.log_softmax(tempered(logits, temperature), dim=-1)
            a = choose(logp, decode, generator)
            chosen.append(a)
            logp_chosen.append(logp.gather(1, a[:, None]).squeeze(1))
            at = first + a
            task = tasks[:, t]
            mine = context.index_select(0, at)
            had = has_task.index_select(0, at)
            context.index_copy_(0, at, torch.where(had, torch.maximum(mine, task), task))
            has_task.index_fill_(0, at, True)
        if n == 0:
            dtype = torch.promote_types(tasks.dtype, torch.float32)
            return tasks.new_zeros(bs, 0, dtype=torch.long), tasks.new_zeros(bs, 0, dtype=dtype)
        return torch.stack(chosen, dim=1), torch.stack(logp_chosen, dim=1)

    def score(self, tasks: Tensor, uav: Tensor, temperature: float = 1.0) -> Tensor:
        """Log p of every step of a given allocation, all steps at once ([BS, N])."""
        return chosen_log_probs(self.step_log_probs(tasks, uav, temperature), uav)

    def step_log_probs(self, tasks: Tensor, uav: Tensor, temperature: float = 1.0) -> Tensor:
        """Log p over the V UAVs at every step of a given allocation, all steps at once.

        tasks: [BS, N, d]; uav: [BS, N]. Returns [BS, N, V]. The context of step t is,
        channel by channel, the max over the tasks j < t of each UAV. Which task
        holds each max does not depend on the weights being trained, so it is found
        without autograd (:func:`context_sources`) and the contexts are a gather of
        the task embeddings: one batched pass instead of N sequential ones, and
        without a cumulative max over [BS, V, N, d] in the autograd graph (that
        cummax was a quarter of an upper training step).
        """
        bs, n, d = tasks.shape
        v = self.n_uavs
        with torch.no_grad():
            source = context_sources(tasks.detach(), uav, v)  # [BS, N*V, d] in 0..N
        padded = torch.cat([tasks, tasks.new_zeros(bs, 1, d)], dim=1)  # row N: no task
        context = padded.gather(1, source).view(bs, n, v * d)
        return self._contexts_to_logp(context, self._task_term(tasks), temperature)

    def forward(
        self,
        coords: Tensor,
        decode: Decode = "greedy",
        samples: int = 1,
        generator: torch.Generator | None = None,
    ) -> Allocation:
        """Allocate every task of every instance to a UAV, S times per instance.

        coords: [B, N+1, 2] with the depot at 0. Under autograd the actions are
        chosen without gradients and then re-scored in one pass (:meth:`score`),
        which gives the same log-likelihood as the sequential pass.
        """
        if decode not in ("greedy", "sample"):
            raise ValueError(f"decode must be 'greedy' or 'sample', got {decode!r}")
        if samples < 1:
            raise ValueError("samples must be >= 1")
        return self.allocate(self.encode(coords)[:, 1:], decode, samples, generator)

    def allocate(
        self,
        tasks: Tensor,
        decode: Decode = "greedy",
        samples: int = 1,
        generator: torch.Generator | None = None,
        temperature: float = 1.0,
    ) -> Allocation:
        """:meth:`forward` from the encoded tasks [B, N, d] (the depot row dropped).

        Lets a caller run the encoder in another precision than the sequential
        decoder, whose small per-step matmuls gain nothing from bf16. ``temperature``
        divides the logits (sampling and the log-likelihood; greedy is unchanged).
        """
        if decode not in ("greedy", "sample"):
            raise ValueError(f"decode must be 'greedy' or 'sample', got {decode!r}")
        if samples < 1:
            raise ValueError("samples must be >= 1")
        check_temperature(temperature)
        b, n, _ = tasks.shape
        if samples > 1:
            tasks = tasks.repeat_interleave(samples, dim=0)
        # The N small sequential steps gain nothing from bf16 (their matmuls are too
        # small), and fp32 keeps the sampled actions independent of an autocast the
        # caller may have around the encoder and the re-scoring.
        with torch.no_grad(), torch.autocast(tasks.device.type, enabled=False):
            uav, logp = self.decode_sequential(
                tasks.detach().float(), decode, generator, temperature
            )
        if torch.is_grad_enabled() and n > 0:
            return rescored(self.step_log_probs(tasks, uav, temperature), uav, b, samples)
        return Allocation(uav=uav.view(b, samples, n), log_likelihood=logp.sum(1).view(b, samples))


def chosen_log_probs(step_logp: Tensor, uav: Tensor) -> Tensor:
    """[BS, N]: the log p of each step's chosen UAV, from ``step_logp`` [BS, N, V]."""
    return step_logp.gather(2, uav[..., None]).squeeze(2)


def step_entropy(step_logp: Tensor) -> Tensor:
    """The entropy (nats) of each distribution in ``step_logp`` [..., V].

    A UAV whose log p is -inf (an absent one of a padded fleet) adds nothing, and
    without a NaN gradient: its log p is replaced by 0 before the product, and its
    p, exp(-inf) = 0, has a zero gradient.
    """
    finite = step_logp.masked_fill(~torch.isfinite(step_logp), 0.0)
    return -(step_logp.exp() * finite).sum(-1)


def rescored(step_logp: Tensor, uav: Tensor, b: int, samples: int) -> Allocation:
    """The :class:`Allocation` of a re-scoring pass: BS = b * samples rows of ``uav``
    [BS, N] with their per-step log p [BS, N, V] (gradients flow through both sums)."""
    n = uav.shape[1]
    return Allocation(
        uav=uav.view(b, samples, n),
        log_likelihood=chosen_log_probs(step_logp, uav).sum(1).view(b, samples),
        entropy=step_entropy(step_logp).sum(1).view(b, samples),
    )


def check_temperature(temperature: float) -> None:
    if not (temperature > 0 and math.isfinite(temperature)):
        raise ValueError(f"temperature must be finite and > 0, got {temperature}")


def tempered(logits: Tensor, temperature: float) -> Tensor:
    """``logits / temperature``; at 1 the logits themselves (bit for bit, no op)."""
    return logits if temperature == 1.0 else logits / temperature


def choose(logp: Tensor, decode: Decode, generator: torch.Generator | None) -> Tensor:
    """[BS] the UAV of each row for log-probabilities ``logp`` [BS, V]: the most
    likely one (``greedy``), or a draw from ``generator`` (``sample``)."""
    if decode == "greedy":
        return logp.argmax(dim=-1)
    return torch.multinomial(logp.exp(), 1, generator=generator).squeeze(1)


def context_sources(tasks: Tensor, uav: Tensor, n_uavs: int) -> Tensor:
    """Which task holds each channel of each UAV's context, before every step.

    tasks: [BS, N, d]; uav: [BS, N]. Returns int64 [BS, N*V, d]: entry (b, t*V+u, c)
    is the j < t with uav[b, j] = u whose tasks[b, j, c] is largest (the first such
    j on ties), or N where UAV u has no task before step t (its context is zero).

    A loop over the N steps on [BS*V, d] states, which is cheap next to the
    [BS, N, V, d] tensors it indexes.
    """
    bs, n, d = tasks.shape
    v = n_uavs
    best = tasks.new_full((bs * v, d), float("-inf"))
    source = torch.full((bs * v, d), n, dtype=torch.long, device=tasks.device)
    first = torch.arange(bs, device=tasks.device) * v
    out = torch.empty(n, bs * v, d, dtype=torch.long, device=tasks.device)
    for t in range(n):
        out[t] = source
        at = first + uav[:, t]
        task = tasks[:, t]
        mine = best.index_select(0, at)
        better = task > mine
        best.index_copy_(0, at, torch.where(better, task, mine))
        source.index_copy_(0, at, torch.where(better, t, source.index_select(0, at)))
    return out.view(n, bs, v, d).permute(1, 0, 2, 3).reshape(bs, n * v, d)
