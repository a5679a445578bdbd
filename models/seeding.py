"""Deterministic seed derivation: independent streams from (base seed, keys...)."""

from __future__ import annotations

import numpy as np


def derive_seed(base: int, *keys: int) -> int:
    """A seed in [0, 2**31) that depends only on ``base`` and ``keys``.

    Used for per-epoch training data and per-replacement evaluation sets, so that a
    resumed run draws exactly the instances an uninterrupted run would have.
    """
    return int(np.random.SeedSequence([base, *keys]).generate_state(1)[0] & 0x7FFFFFFF)
