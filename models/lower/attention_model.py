"""Lower layer: Kool et al.'s attention model for the orienteering problem.

Encoder (paper Sec. IV-B): depot and tasks get separate linear embeddings (tasks
embed ``(x, y, prize)``), then L=3 attention layers, d=128, 8 heads, FF 512, batch
norm and skip connections. Decoder (Kool Sec. 3.2, OP variant): at every step the
context is ``W_f * graph_mean + W_s * [h_current, remaining_length]``; an 8-head
glimpse over the feasible nodes gives a query whose single-head compatibility with
each node, clipped with ``10 * tanh``, is the logit. Infeasible nodes are masked by
:class:`~models.lower.op_state.OPState`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal, NamedTuple

import torch
from torch import Tensor, nn

from models.encoder import Encoder
from models.lower.op_state import OPState
from models.lower.subproblems import SubproblemBatch

Decode = Literal["greedy", "sample"]

#: Nodes (subsets x width) per encoder call in eval mode. At N = 1000 with 128
#: samples (512 subsets of 288 nodes) the encoder took 1.44 s in one call and 0.81 s
#: in pieces of 28 subsets (bf16, 2 cores); decoding stays one batch, where fewer,
#: larger steps win.
ENCODE_CHUNK_NODES = 8192


@dataclass(frozen=True)
class LowerModelConfig:
    """Architecture of the lower attention model (paper Sec. IV-B)."""

    embed_dim: int = 128
    n_heads: int = 8
    n_layers: int = 3
    ff_hidden: int = 512
    tanh_clip: float = 10.0
    #: True: the depot embedding also sees where the route ends (missions with an
    #: end depot, issue 14); False: the paper's model, which embeds the depot alone.
    mission: bool = False

    def __post_init__(self) -> None:
        if not isinstance(self.mission, bool):
            raise ValueError(f"lower model: mission must be true or false, got {self.mission!r}")
        for name in ("embed_dim", "n_heads", "n_layers", "ff_hidden"):
            if getattr(self, name) < 1:
                raise ValueError(f"lower model: {name} must be >= 1")
        if self.embed_dim % self.n_heads:
            raise ValueError("lower model: embed_dim must be divisible by n_heads")
        if not (self.tanh_clip > 0 and math.isfinite(self.tanh_clip)):
            raise ValueError(f"lower model: tanh_clip must be finite and > 0, got {self.tanh_clip}")


class DecoderKeys(NamedTuple):
    """What every decoding step reuses, computed once per batch of routes R.

    fixed: [R, 1, d] projected graph embedding; glimpse_k: [R, H, d/H, n+1]
    per-head keys (transposed); glimpse_v: [R, H, n+1, d/H]; logit_k: [R, d, n+1].
    """

    fixed: Tensor
    glimpse_k: Tensor
    glimpse_v: Tensor
    logit_k: Tensor

    def select(self, rows: Tensor) -> DecoderKeys:
        return DecoderKeys(*(t[rows] for t in self))


@dataclass(frozen=True)
class LowerRollout:
    """Result of decoding S routes for each of B subproblems.

    cost: [B, S] float32, minus the collected prize.
    log_likelihood: [B, S] sum of log-probabilities of the chosen actions.
    actions: [B, S, T] int64 node indices per step (0 = depot; padded with 0).
    length: [B, S] float64 route length (depot to depot, or to the end depot).
    """

    cost: Tensor
    log_likelihood: Tensor
    actions: Tensor
    length: Tensor

    def best(self) -> LowerRollout:
        """Keep the lowest-cost of the S samples per subproblem (S becomes 1)."""
        rows = torch.arange(self.cost.shape[0], device=self.cost.device)[:, None]
        idx = self.cost.argmin(dim=1, keepdim=True)  # [B, 1]
        return LowerRollout(
            self.cost[rows, idx],
            self.log_likelihood[rows, idx],
            self.actions[rows, idx],
            self.length[rows, idx],
        )


class AttentionModel(nn.Module):
    def __init__(self, config: LowerModelConfig | None = None) -> None:
        super().__init__()
        cfg = config or LowerModelConfig()
        self.config = cfg
        d = cfg.embed_dim
        self.embed_depot = nn.Linear(4 if cfg.mission else 2, d)
        self.embed_task = nn.Linear(3, d)
        self.encoder = Encoder(d, cfg.n_heads, cfg.n_layers, cfg.ff_hidden)
        self.project_nodes = nn.Linear(d, 3 * d, bias=False)
        self.project_fixed = nn.Linear(d, d, bias=False)
        self.project_step = nn.Linear(d + 1, d, bias=False)
        self.project_out = nn.Linear(d, d, bias=False)

    # -- encoder ---------------------------------------------------------------
    def encode(self, batch: SubproblemBatch) -> Tensor:
        """Returns node embeddings [B, n+1, d]; padded rows are zero.

        In eval mode a large batch is encoded in pieces of about
        :data:`ENCODE_CHUNK_NODES` nodes, whose activations stay in the CPU's caches
        (batch norm then uses its running statistics, so every subset's embedding is
        its own and the pieces change nothing). In training mode batch norm's
        statistics span the whole batch, so it is encoded at once.
        """
        rows, width = batch.coords.shape[:2]
        per = max(1, ENCODE_CHUNK_NODES // max(1, width))
        if self.training or rows <= per:
            return self._encode(batch)
        dev = batch.coords.device
        starts = range(0, rows, per)
        parts = [torch.arange(a, min(a + per, rows), device=dev) for a in starts]
        return torch.cat([self._encode(batch.index(part)) for part in parts])

    def _encode(self, batch: SubproblemBatch) -> Tensor:
        coords = batch.coords.to(torch.float32)
        start = coords[:, :1]
        if self.config.mission:  # [start, end]: the end is the start without an end depot
            start = torch.cat([start, batch.ends().to(torch.float32)[:, None, :]], dim=-1)
        depot = self.embed_depot(start)
        tasks = self.embed_task(torch.cat([coords[:, 1:], batch.prizes[:, 1:, None]], dim=-1))
        emb: Tensor = self.encoder(torch.cat([depot, tasks], dim=1), batch.node_valid)
        return emb

    # -- decoder ---------------------------------------------------------------
    def forward(
        self,
        batch: SubproblemBatch,
        decode: Decode = "greedy",
        samples: int = 1,
        generator: torch.Generator | None = None,
        shrink: bool = True,
        embeddings: Tensor | None = None,
    ) -> LowerRollout:
        """Decode ``samples`` routes per subproblem.

        With ``decode="greedy"`` every sample is the same, so use ``samples=1``.
        ``generator`` drives sampling; the model never reseeds anything itself.
        ``shrink``: finished routes leave the batch (Kool's ``shrink_size``), with or
        without gradients; greedy routes are the same either way, sampled ones are
        drawn in another order from ``generator``.
        ``embeddings``: this batch's :meth:`encode` output, when the caller has it
        already (decoding the same subsets twice); its gradient, if any, is the caller's.
        """
        if decode not in ("greedy", "sample"):
            raise ValueError(f"decode must be 'greedy' or 'sample', got {decode!r}")
        if samples < 1:
            raise ValueError("samples must be >= 1")
        b = batch.size
        emb = self.encode(batch) if embeddings is None else embeddings
        if emb.shape[:2] != batch.coords.shape[:2]:
            raise ValueError(
                f"embeddings of shape {tuple(emb.shape)} do not fit a batch of "
                f"{tuple(batch.coords.shape[:2])} subsets x nodes"
            )
        valid = batch.node_valid.to(emb.dtype)
        graph = (emb * valid[..., None]).sum(1) / valid.sum(1, keepdim=True)
        if samples > 1:
            # Encode once, decode S times: repeat embeddings, not the encoder.
            emb = emb.repeat_interleave(samples, dim=0)
            graph = graph.repeat_interleave(samples, dim=0)
            batch = batch.index(torch.arange(b, device=emb.device).repeat_interleave(samples))
        keys = self._keys(emb, graph)
        bs = emb.shape[0]
        state = OPState.initialize(batch)
        # Finished routes leave the batch: their remaining steps would only pick the
        # depot again, at full cost. Under autograd the row selections are gathers,
        # so the gradient is the full batch's.
        alive = torch.arange(bs, device=emb.device)  # rows of the full batch still decoded
        prize = torch.zeros(bs, dtype=state.prize.dtype, device=emb.device)
        length = torch.zeros(bs, dtype=state.length.dtype, device=emb.device)
        steps_logp: list[Tensor] = []
        actions: list[Tensor] = []
        while True:
            done = int(state.finished.sum())  # one host sync per step, for both uses
            if done == state.finished.shape[0]:
                break
            if shrink and done >= 8 and 4 * done >= state.finished.shape[0]:
                # A quarter of the rows (and at least 8) finished: each drop copies
                # the decoder's per-route tensors, so not at every step.
                keep = (~state.finished).nonzero().squeeze(1)
                gone = alive[state.finished]
                prize[gone] = state.prize[state.finished]
                length[gone] = state.length[state.finished]
                alive, state = alive[keep], state.select(keep)
                emb, keys = emb[keep], keys.select(keep)
            rows = alive.shape[0]
            logp = self._step_log_probs(keys, emb, state)
            if decode == "greedy":
                action = logp.argmax(dim=-1)
            else:
                action = torch.multinomial(logp.exp(), 1, generator=generator).squeeze(1)
            # Finished routes are forced to the depot with probability 1: log p = 0.
            chosen = logp.gather(1, action[:, None]).squeeze(1)
            if rows < bs:  # routes that left the batch stay at the depot, log p = 0
                chosen = torch.zeros(bs, dtype=chosen.dtype, device=emb.device).index_copy(
                    0, alive, chosen
                )
                action = torch.zeros(bs, dtype=action.dtype, device=emb.device).index_copy(
                    0, alive, action
                )
            steps_logp.append(chosen)
            actions.append(action)
            state = state.update(action if rows == bs else action[alive])
        # Every route has finished at the depot (node 0), its return already flown.
        prize[alive] = state.prize
        length[alive] = state.length
        ll = torch.stack(steps_logp, dim=1).sum(1)
        acts = torch.stack(actions, dim=1)
        return LowerRollout(
            cost=(-prize).view(b, samples),
            log_likelihood=ll.view(b, samples),
            actions=acts.view(b, samples, -1),
            length=length.view(b, samples),
        )

    def _keys(self, emb: Tensor, graph: Tensor) -> DecoderKeys:
        """The per-batch projections of node embeddings ``emb`` [R, n+1, d] and
        the mean graph embedding ``graph`` [R, d]."""
        glimpse_k, glimpse_v, logit_k = self.project_nodes(emb).chunk(3, dim=-1)
        h = self.config.n_heads
        bs, n1, d = emb.shape
        # Made contiguous once: as strided views, every step's matmul would copy them
        # first (at N=1000 with 128 samples those copies were half the decoding time).
        return DecoderKeys(
            self.project_fixed(graph)[:, None, :],
            glimpse_k.view(bs, n1, h, d // h).permute(0, 2, 3, 1).contiguous(),
            glimpse_v.view(bs, n1, h, d // h).transpose(1, 2).contiguous(),
            logit_k.transpose(-1, -2).contiguous(),
        )

    def _step_log_probs(self, keys: DecoderKeys, emb: Tensor, state: OPState) -> Tensor:
        """[R, n+1] float32 log p of the next node for each of the R routes of
        ``state`` (-inf where the mask forbids it)."""
        h = self.config.n_heads
        rows, _, d = emb.shape
        mask = state.mask()
        cur = emb.gather(1, state.prev[:, None, None].expand(-1, 1, d))
        remaining = state.remaining().to(emb.dtype)[:, None, None]
        query = keys.fixed + self.project_step(torch.cat([cur, remaining], dim=-1))  # [R,1,d]
        q = query.view(rows, 1, h, d // h).transpose(1, 2)  # [R, H, 1, d/H]
        compat = (q @ keys.glimpse_k) / math.sqrt(d // h)  # [R, H, 1, n+1]
        compat = compat.masked_fill(mask[:, None, None, :], float("-inf"))
        heads = torch.softmax(compat, dim=-1) @ keys.glimpse_v  # [R, H, 1, d/H]
        glimpse = self.project_out(heads.transpose(1, 2).reshape(rows, 1, d))
        # fp32 from here even under bf16 autocast: the choice is made on these.
        logits = (glimpse @ keys.logit_k).squeeze(1).float() / math.sqrt(d)
        logits = self.config.tanh_clip * torch.tanh(logits)
        return torch.log_softmax(logits.masked_fill(mask, float("-inf")), dim=-1)

    def route_log_likelihood(self, batch: SubproblemBatch, actions: Tensor) -> Tensor:
        """Teacher forcing: log p of given routes, step by step ([B, T+1] float32).

        actions: [B, T] node indices (1-based slots, 0 = depot) of each route in
        visiting order, padded with 0 after its end; the step after the last task
        is the return to the depot, which is scored too (a route also has to learn
        when to stop). Entry t of the result is log p(actions[:, t]) given the route
        so far; steps after the return are 0. A node the mask forbids at its step
        (an infeasible label) gives -inf, so labels must pass the checker first.
        """
        if actions.dim() != 2 or actions.shape[0] != batch.size:
            raise ValueError(
                f"actions must be [B, T] with B = {batch.size}, got {tuple(actions.shape)}"
            )
        emb = self.encode(batch)
        valid = batch.node_valid.to(emb.dtype)
        graph = (emb * valid[..., None]).sum(1) / valid.sum(1, keepdim=True)
        keys = self._keys(emb, graph)
        b = batch.size
        route = torch.cat([actions, actions.new_zeros(b, 1)], dim=1)  # the return step
        state = OPState.initialize(batch)
        out: list[Tensor] = []
        for t in range(route.shape[1]):
            logp = self._step_log_probs(keys, emb, state)
            chosen = logp.gather(1, route[:, t : t + 1]).squeeze(1)
            # A finished route is forced to the depot: log p = 0 (as in forward).
            out.append(torch.where(state.finished, torch.zeros_like(chosen), chosen))
            state = state.update(route[:, t])
        return torch.stack(out, dim=1)


def routes_from_actions(actions: Tensor, task_ids: Tensor) -> list[list[int]]:
    """Map decoded node indices to task ids of the source instance.

    actions: [B, T] node indices (0 = depot); task_ids: [B, n] slot -> task id.
    Returns one list of task ids per row, up to the first return to the depot.
    """
    out: list[list[int]] = []
    acts = actions.cpu().tolist()
    ids = task_ids.cpu().tolist()
    for row, id_row in zip(acts, ids, strict=True):
        route: list[int] = []
        for a in row:
            if a == 0:
                break
            route.append(id_row[a - 1])
        out.append(route)
    return out


def mission_weights(state: dict[str, Tensor]) -> dict[str, Tensor]:
    """A paper lower model's weights as a mission model's (``mission = True``): the
    depot embedding gains two input columns for the end depot, initialised to 0, so
    the mission model starts out routing exactly as the paper model does."""
    out = dict(state)
    w = out["embed_depot.weight"]
    if w.shape[1] == 2:
        out["embed_depot.weight"] = torch.cat([w, torch.zeros_like(w)], dim=1)
    return out
