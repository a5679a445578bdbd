"""Equal-CPU-time A/B of the attention initialisation for the *upper* layer.

``ours`` is what ``models/encoder.py`` does: Kool's uniform(-1/sqrt(fan), +1/sqrt(fan))
applied to the fused ``qkv`` weight, whose last dimension is d = 128 (bound 0.088).
``per-head`` is what Kool's and the authors' code do: each head's W_query, W_key and
W_val has last dimension d / M = 16, so the bound is 1/sqrt(16) = 0.25 (attention
logits at init about 8x sharper); the output projection keeps 1/sqrt(d) in both.

Both runs start the upper policy from the same seed and route with the same frozen
lower layer (the shipped U4-N80 model's), train with the shared-sample baseline,
and print the greedy objective on 200 fixed U4-N80 instances (seed 1234) after every
epoch. Run the two side by side with one thread each::

    .venv/bin/python -m benchmarks.compare_attention_init --init ours --minutes 15 &
    .venv/bin/python -m benchmarks.compare_attention_init --init per-head --minutes 15
"""

from __future__ import annotations

import argparse
import math

from torch import nn

from benchmarks.timed_training import (
    AB_TASKS,
    AB_UAVS,
    add_upper_ab_arguments,
    fresh_upper,
    train_upper_for,
)
from models.dldrl import DLDRLPolicy
from models.encoder import MultiHeadAttention
from models.training.baselines import SharedSampleBaseline


def per_head_init(model: nn.Module) -> None:
    """Re-initialise every attention's qkv weight with the per-head bound 1/sqrt(d/M)."""
    for m in model.modules():
        if isinstance(m, MultiHeadAttention):
            d = m.qkv.weight.shape[1]
            bound = 1.0 / math.sqrt(d // m.n_heads)
            nn.init.uniform_(m.qkv.weight, -bound, bound)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--init", choices=["ours", "per-head"], required=True)
    add_upper_ab_arguments(ap, 15.0)
    args = ap.parse_args()
    upper, lower, layout = fresh_upper(args)
    if args.init == "per-head":
        per_head_init(upper)
    qkv = [m.qkv.weight for m in upper.modules() if isinstance(m, MultiHeadAttention)]
    policy = DLDRLPolicy(upper, lower, layout)
    wmax = float(qkv[0].detach().abs().max())
    print(
        f"# upper init={args.init} qkv max |w| {wmax:.3f} U{AB_UAVS}-N{AB_TASKS} "
        f"threads={args.threads} shared baseline K={args.samples}"
    )
    train_upper_for(policy, SharedSampleBaseline(args.samples), AB_TASKS, args.minutes)


if __name__ == "__main__":
    main()
