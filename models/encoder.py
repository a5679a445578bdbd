"""The transformer encoder shared by both layers (paper eqs. 10-14; Kool et al. Sec. 3.1).

Each attention layer is ``h = BN(h + MHA(h))`` then ``h = BN(h + FF(h))``. Batches may
hold node sets of different sizes: ``node_valid`` marks the real nodes, and padded
slots take no part in attention (as keys), in batch-norm statistics, or anywhere
downstream (their outputs are zeroed).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn


class MaskedBatchNorm(nn.Module):
    """Batch norm over the feature dim whose statistics use only the valid nodes.

    A plain ``BatchNorm1d`` over a padded batch would let padding (zeros or repeats)
    shift the mean and variance, so a subset's embedding would depend on how much
    padding its batch happened to need.
    """

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.bn = nn.BatchNorm1d(dim, affine=True)

    def _norm(self, rows: Tensor) -> Tensor:
        """rows: [k, d], the valid nodes only."""
        bn = self.bn
        if self.training and rows.shape[0] < 2:
            # One value per channel has no batch variance (a lone empty UAV subset in a
            # batch of one, say): use the running statistics instead of failing.
            return F.batch_norm(
                rows, bn.running_mean, bn.running_var, bn.weight, bn.bias, False, 0.0, bn.eps
            )
        out: Tensor = bn(rows)
        return out

    def forward(self, x: Tensor, node_valid: Tensor | None) -> Tensor:
        """x: [B, n, d]; node_valid: [B, n] bool or None (all valid)."""
        b, n, d = x.shape
        flat = x.reshape(b * n, d)
        if node_valid is None:
            return self._norm(flat).view(b, n, d)
        if not self.training:
            # Running statistics make the norm per element: normalise every row and
            # zero the padding, bit for bit what the gather-normalise-scatter gives,
            # without its index copies (a tenth of the lower encoder at N = 1000).
            bn = self.bn
            out = F.batch_norm(
                flat, bn.running_mean, bn.running_var, bn.weight, bn.bias, False, 0.0, bn.eps
            )
            return out.view(b, n, d) * node_valid[..., None]
        idx = node_valid.reshape(-1).nonzero().squeeze(1)
        normed = self._norm(flat.index_select(0, idx))
        return flat.new_zeros(flat.shape).index_copy(0, idx, normed).view(b, n, d)


class MultiHeadAttention(nn.Module):
    """Self-attention with M heads of size d/M (eqs. 10-12)."""

    def __init__(self, dim: int, n_heads: int) -> None:
        super().__init__()
        if dim % n_heads != 0:
            raise ValueError(f"embedding dim {dim} is not divisible by {n_heads} heads")
        self.n_heads = n_heads
        self.qkv = nn.Linear(dim, 3 * dim, bias=False)
        self.out = nn.Linear(dim, dim, bias=False)
        self._init()

    def _init(self) -> None:
        # uniform(-1/sqrt(fan), 1/sqrt(fan)) with fan = d for the fused qkv weight.
        # Kool's per-head weights have fan d/M (bound 0.25 at d = 128, M = 8, about 8x
        # sharper logits at init); in an equal-CPU-time upper-layer A/B that learned
        # no faster (docs/BENCHMARKS.md), so the fused bound stays, pinned by a test.
        for p in self.parameters():
            bound = 1.0 / math.sqrt(p.size(-1))
            nn.init.uniform_(p, -bound, bound)

    def forward(self, h: Tensor, attn_mask: Tensor | None) -> Tensor:
        """h: [B, n, d]; attn_mask: [B, 1, 1, n] bool, True = key takes part."""
        b, n, d = h.shape
        q, k, v = self.qkv(h).view(b, n, 3, self.n_heads, d // self.n_heads).unbind(2)
        q, k, v = q.transpose(1, 2), k.transpose(1, 2), v.transpose(1, 2)
        if q.dtype != torch.float32 and q.device.type == "cpu" and torch.is_grad_enabled():
            # Training under CPU bf16 autocast: torch's bf16 flash-attention backward on
            # CPU took 8x the fp32 one here (0.55 s against 0.07 s per layer at B=512,
            # n=81), more than bf16 saves everywhere else, so attention runs in fp32.
            with torch.autocast("cpu", enabled=False):
                y = F.scaled_dot_product_attention(
                    q.float(), k.float(), v.float(), attn_mask=attn_mask
                )
        else:
            y = F.scaled_dot_product_attention(q, k, v, attn_mask=attn_mask)
        out: Tensor = self.out(y.transpose(1, 2).reshape(b, n, d))
        return out


class AttentionLayer(nn.Module):
    def __init__(self, dim: int, n_heads: int, ff_hidden: int) -> None:
        super().__init__()
        self.mha = MultiHeadAttention(dim, n_heads)
        self.bn1 = MaskedBatchNorm(dim)
        self.ff = nn.Sequential(nn.Linear(dim, ff_hidden), nn.ReLU(), nn.Linear(ff_hidden, dim))
        self.bn2 = MaskedBatchNorm(dim)

    def forward(self, h: Tensor, node_valid: Tensor | None, attn_mask: Tensor | None) -> Tensor:
        h = self.bn1(h + self.mha(h, attn_mask), node_valid)
        out: Tensor = self.bn2(h + self.ff(h), node_valid)
        return out


class Encoder(nn.Module):
    """L attention layers over already-embedded nodes."""

    def __init__(
        self, dim: int = 128, n_heads: int = 8, n_layers: int = 3, ff_hidden: int = 512
    ) -> None:
        super().__init__()
        self.layers = nn.ModuleList(
            [AttentionLayer(dim, n_heads, ff_hidden) for _ in range(n_layers)]
        )

    def forward(self, h: Tensor, node_valid: Tensor | None = None) -> Tensor:
        """h: [B, n, d] initial embeddings; node_valid: [B, n] bool or None.

        Returns: [B, n, d]; rows of padded nodes are zero.
        """
        if node_valid is not None and bool(node_valid.all()):
            node_valid = None  # fast path: nothing to mask
        attn_mask = None if node_valid is None else node_valid[:, None, None, :]
        if node_valid is not None:
            h = h * node_valid[..., None]
        for layer in self.layers:
            h = layer(h, node_valid, attn_mask)
        return h
