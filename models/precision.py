"""Precision: bf16 autocast where the hardware has fast bf16 matmuls.

Only the networks' matmul-like ops (linear, matmul, bmm, attention) run in bf16
under autocast; float64 tensors are never cast by autocast, so route lengths,
remaining distances and the feasibility mask (:mod:`models.lower.op_state`, all
float64) are decided exactly as in fp32. Logits go to ``log_softmax`` in fp32.

Training uses the same switch (:func:`autocast`) around its forward passes only:
the loss is formed and differentiated outside it, the weights, gradients and
Adam state stay fp32, and on CPU the attention runs in fp32 when gradients are on
(:class:`models.encoder.MultiHeadAttention` says why).

``DLDRL_BF16=0`` in the environment turns ``"auto"`` into fp32 everywhere.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from typing import Literal

import torch

Precision = Literal["auto", "fp32", "bf16"]
PRECISIONS: tuple[Precision, ...] = ("auto", "fp32", "bf16")

#: CPU flags of the instruction sets with native bf16 dot products.
_BF16_CPU_FLAGS = ("amx_bf16", "avx512_bf16")


def cpu_flags(path: str = "/proc/cpuinfo") -> frozenset[str]:
    """The CPU feature flags listed in ``path`` (empty if it cannot be read)."""
    try:
        with open(path, encoding="utf-8") as fh:
            for line in fh:
                if line.startswith("flags"):
                    return frozenset(line.partition(":")[2].split())
    except OSError:
        return frozenset()
    return frozenset()


def bf16_supported(device: torch.device | str, cpuinfo: str = "/proc/cpuinfo") -> bool:
    """True when ``device`` has fast bf16 matmuls.

    cpu: ``amx_bf16`` or ``avx512_bf16`` among the flags of ``cpuinfo`` (False when
    it is unreadable); cuda: :func:`torch.cuda.is_bf16_supported`; otherwise False.
    """
    dev = torch.device(device)
    if dev.type == "cpu":
        return any(flag in cpu_flags(cpuinfo) for flag in _BF16_CPU_FLAGS)
    if dev.type == "cuda":
        return bool(torch.cuda.is_available() and torch.cuda.is_bf16_supported())
    return False


def resolve_precision(precision: str, device: torch.device | str) -> Literal["fp32", "bf16"]:
    """The precision ``precision`` means on ``device``.

    ``auto`` is bf16 where :func:`bf16_supported` and ``DLDRL_BF16`` is not
    ``0``, else fp32; ``fp32`` and ``bf16`` are taken as given.

    Raises:
        ValueError: for anything but ``auto``, ``fp32`` or ``bf16``.
    """
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {PRECISIONS}, got {precision!r}")
    if precision == "auto":
        if os.environ.get("DLDRL_BF16", "").strip() == "0":
            return "fp32"
        return "bf16" if bf16_supported(device) else "fp32"
    return "bf16" if precision == "bf16" else "fp32"


@contextlib.contextmanager
def autocast(precision: str, device: torch.device | str) -> Iterator[None]:
    """bf16 autocast on ``device`` when ``precision`` resolves to bf16, else nothing."""
    if resolve_precision(precision, device) == "bf16":
        with torch.autocast(device_type=torch.device(device).type, dtype=torch.bfloat16):
            yield
    else:
        yield
