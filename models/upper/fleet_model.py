"""The V-agnostic upper policy: one model for any fleet size, that sees the mission.

The paper's decoder (:mod:`models.upper.allocation_model`) concatenates the V UAV
contexts into ``Linear(V*d -> d)`` and scores them with ``Linear(2d -> V)``, which
fixes V at construction. This decoder scores every UAV with the *same* weights:

* UAV u's context is the element-wise max over the embeddings of its tasks so far
  (zeros before its first, as in eq. 15) joined with its range r_u:
  ``g_u = ReLU(W_c [pool_u, r_u] + b_c)``;
* the UAVs see each other through their mean (a DeepSets exchange, permutation
  equivariant and cheap at every one of the N steps):
  ``g_u <- g_u + W_x mean_v g_v``, then ``z_u = g_u + FF(g_u)``;
* UAV u's logit for the current task t is additive attention,
  ``v . tanh(z_u + W_t h_t)``, and a softmax over the V UAVs allocates the task.

Nothing depends on V, so a model trained on fleets of 2 to 8 allocates to any.
Fleets of different sizes share a batch by padding: a UAV slot whose range is 0
is absent, never receives a task and takes no part in the exchange.
The encoder sees the mission: the depot node embeds ``[start x, y, end x, y]`` and
every task ``[x, y, prize]`` (the end is the start without an end depot, prizes are
scaled to at most 1). Everything else (task order, the MDP, REINFORCE through the
re-scored log-likelihood) is the paper's, as in :class:`AllocationPolicy`.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from models.encoder import Encoder
from models.upper.allocation_model import (
    Allocation,
    AllocationPolicy,
    Decode,
    UpperModelConfig,
    check_temperature,
    choose,
    chosen_log_probs,
    context_sources,
    rescored,
    tempered,
)


class FleetAllocationPolicy(nn.Module):
    """Allocates every task to one of any number of UAVs, each with its own range."""

    #: The fleet size is not fixed: every batch brings its own (its ranges' width).
    n_uavs = None

    def __init__(self, config: UpperModelConfig | None = None) -> None:
        super().__init__()
        cfg = config or UpperModelConfig(kind="fleet")
        if cfg.kind != "fleet":
            raise ValueError(
                f"FleetAllocationPolicy needs upper model kind 'fleet', got {cfg.kind!r}"
            )
        self.config = cfg
        d = cfg.embed_dim
        self.embed_depot = nn.Linear(4, d)
        self.embed_task = nn.Linear(3, d)
        self.encoder = Encoder(d, cfg.n_heads, cfg.n_layers, cfg.ff_hidden)
        self.project_context = nn.Linear(d + 1, d)
        self.exchange = nn.Linear(d, d, bias=False)
        self.context_ff = nn.Sequential(
            nn.Linear(d, cfg.ff_hidden), nn.ReLU(), nn.Linear(cfg.ff_hidden, d)
        )
        self.project_task = nn.Linear(d, d)
        self.score_out = nn.Linear(d, 1, bias=False)

    def encode(self, coords: Tensor, prizes: Tensor, end: Tensor | None) -> Tensor:
        """coords: [B, N+1, 2] (depot at 0); prizes: [B, N]; end: [B, 2] or None.

        Returns [B, N+1, d].
        """
        c = coords.to(torch.float32)
        finish = c[:, 0] if end is None else end.to(torch.float32)
        depot = self.embed_depot(torch.cat([c[:, 0], finish], dim=-1))[:, None, :]
        tasks = self.embed_task(torch.cat([c[:, 1:], prizes.to(c.dtype)[..., None]], dim=-1))
        out: Tensor = self.encoder(torch.cat([depot, tasks], dim=1))
        return out

    def _logp(
        self, context: Tensor, ranges: Tensor, task: Tensor, temperature: float = 1.0
    ) -> Tensor:
        """context: [..., V, d] pooled subsets; ranges: [..., V]; task: [..., d] the
        projected current task (``W_t h_t``). Returns log p [..., V] in fp32, of the
        policy at ``temperature``."""
        alive = ranges > 0  # [..., V]
        g = torch.relu(
            self.project_context(torch.cat([context, ranges[..., None].to(context.dtype)], -1))
        )
        weight = alive[..., None].to(g.dtype)
        mean = (g * weight).sum(dim=-2, keepdim=True) / weight.sum(dim=-2, keepdim=True)
        g = g + self.exchange(mean)
        z = g + self.context_ff(g)
        logits = self.score_out(torch.tanh(z + task[..., None, :])).squeeze(-1).float()
        logits = tempered(logits, temperature)
        return torch.log_softmax(logits.masked_fill(~alive, float("-inf")), dim=-1)

    def decode_sequential(
        self,
        tasks: Tensor,
        ranges: Tensor,
        decode: Decode,
        generator: torch.Generator | None,
        temperature: float = 1.0,
    ) -> tuple[Tensor, Tensor]:
        """Step-by-step decoding. tasks: [BS, N, d]; ranges: [BS, V].

        Returns (uav [BS, N], log p of each chosen action [BS, N]).
        """
        bs, n, d = tasks.shape
        v = int(ranges.shape[1])
        task_term = self.project_task(tasks)  # [BS, N, d], once for every step
        context = tasks.new_zeros(bs, v, d)
        has_task = torch.zeros(bs, v, 1, dtype=torch.bool, device=tasks.device)
        rows = torch.arange(bs, device=tasks.device)
        chosen: list[Tensor] = []
        logp_chosen: list[Tensor] = []
        for t in range(n):
            logp = self._logp(context, ranges, task_term[:, t], temperature)
            a = choose(logp, decode, generator)
            chosen.append(a)
            logp_chosen.append(logp.gather(1, a[:, None]).squeeze(1))
            task = tasks[:, t]
            mine = context[rows, a]
            context[rows, a] = torch.where(has_task[rows, a], torch.maximum(mine, task), task)
            has_task[rows, a] = True
        if n == 0:
            dtype = torch.promote_types(tasks.dtype, torch.float32)
            return tasks.new_zeros(bs, 0, dtype=torch.long), tasks.new_zeros(bs, 0, dtype=dtype)
        return torch.stack(chosen, dim=1), torch.stack(logp_chosen, dim=1)

    def score(self, tasks: Tensor, uav: Tensor, ranges: Tensor, temperature: float = 1.0) -> Tensor:
        """Log p of every step of a given allocation, all steps at once ([BS, N])."""
        return chosen_log_probs(self.step_log_probs(tasks, uav, ranges, temperature), uav)

    def step_log_probs(
        self, tasks: Tensor, uav: Tensor, ranges: Tensor, temperature: float = 1.0
    ) -> Tensor:
        """Log p over the V UAVs at every step of a given allocation ([BS, N, V], -inf
        at absent UAVs); the contexts are gathered as in
        :meth:`AllocationPolicy.step_log_probs`."""
        bs, n, d = tasks.shape
        v = int(ranges.shape[1])
        with torch.no_grad():
            source = context_sources(tasks.detach(), uav, v)  # [BS, N*V, d]
        padded = torch.cat([tasks, tasks.new_zeros(bs, 1, d)], dim=1)
        context = padded.gather(1, source).view(bs, n, v, d)
        per_step = ranges[:, None, :].expand(bs, n, v)
        return self._logp(context, per_step, self.project_task(tasks), temperature)

    def allocate(
        self,
        tasks: Tensor,
        ranges: Tensor,
        decode: Decode = "greedy",
        samples: int = 1,
        generator: torch.Generator | None = None,
        temperature: float = 1.0,
    ) -> Allocation:
        """Allocate from the encoded tasks [B, N, d] to UAVs of ``ranges`` [B, V].

        As :meth:`AllocationPolicy.allocate`: decoded in fp32 without gradients,
        then re-scored in one pass when autograd is on; ``temperature`` likewise.
        """
        check_temperature(temperature)
        if decode not in ("greedy", "sample"):
            raise ValueError(f"decode must be 'greedy' or 'sample', got {decode!r}")
        if samples < 1:
            raise ValueError("samples must be >= 1")
        if ranges.dim() != 2 or ranges.shape[0] != tasks.shape[0] or ranges.shape[1] < 1:
            raise ValueError(f"ranges must be [B, V] for {tasks.shape[0]} instances")
        if not bool((ranges > 0).any(dim=1).all()):
            raise ValueError("every instance needs at least one UAV with a range > 0")
        b, n, _ = tasks.shape
        ranges = ranges.to(torch.float32)
        if samples > 1:
            tasks = tasks.repeat_interleave(samples, dim=0)
            ranges = ranges.repeat_interleave(samples, dim=0)
        with torch.no_grad(), torch.autocast(tasks.device.type, enabled=False):
            uav, logp = self.decode_sequential(
                tasks.detach().float(), ranges, decode, generator, temperature
            )
        if torch.is_grad_enabled() and n > 0:
            return rescored(self.step_log_probs(tasks, uav, ranges, temperature), uav, b, samples)
        return Allocation(uav=uav.view(b, samples, n), log_likelihood=logp.sum(1).view(b, samples))


def build_upper(config: UpperModelConfig) -> AllocationPolicy | FleetAllocationPolicy:
    """The upper model that ``config.kind`` names."""
    if config.kind == "fleet":
        return FleetAllocationPolicy(config)
    return AllocationPolicy(config)


def fleet_weights(paper: dict[str, Tensor], fresh: dict[str, Tensor]) -> dict[str, Tensor]:
    """A V-agnostic model's starting weights from a paper upper model's: its encoder,
    with the end-depot and prize input columns of the embeddings set to 0 (so the
    encoder starts as the paper's), and ``fresh``'s decoder (the paper's decoder has
    no counterpart: its weights depend on V)."""
    out = dict(fresh)
    for name, w in paper.items():
        if name.startswith("encoder."):
            out[name] = w
    for name, width in (("embed_depot", 4), ("embed_task", 3)):
        w = paper[f"{name}.weight"]
        pad = w.new_zeros(w.shape[0], width - w.shape[1])
        out[f"{name}.weight"] = torch.cat([w, pad], dim=1)
        out[f"{name}.bias"] = paper[f"{name}.bias"]
    return out
