"""How far the training step is from this CPU's matmul rate: FLOPs, time, top ops.

For each layer, one :meth:`ReinforceTrainer._step` of ``dldrl bench train``'s set-up
(``models.training.step_speed.warm_trainer``) is counted three ways:

* its floating-point work, by ``torch.utils.flop_counter.FlopCounterMode`` (the
  matrix products and attention, forward and backward: the ops that dominate the
  count; element-wise ops are not counted, so the figure is a lower bound);
* its time, by ``dldrl bench train``'s own ``time_steps`` (mean of ``--steps`` on the
  same warmed-up trainer, as ``measure_step`` times them);
* where the time goes, by ``torch.profiler`` (self CPU time per op, top ``--top``).

The machine's own rate is a square fp32 matmul (``--gemm`` wide) and one of the
encoder's feed-forward shape ([B·(N+1), 128] x [128, 512]), both on the same threads.
The step cannot run faster than its FLOPs at the square matmul's rate; that bound,
in instances per second, is printed beside the measured rate. One JSON line per
layer::

    python -m benchmarks.step_flops --tasks 80 --uavs 4 --batch 512
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import time
from collections.abc import Iterator
from typing import Any

import numpy as np
import torch
from torch.profiler import ProfilerActivity, profile
from torch.utils.flop_counter import FlopCounterMode, sdpa_backward_flop_count, sdpa_flop_count

from models.training.step_speed import LAYERS, Layer, time_steps, warm_trainer


def matmul_gflops(m: int, k: int, n: int, reps: int = 10) -> float:
    """Sustained fp32 GFLOP/s of an [m, k] x [k, n] product on this process's threads."""
    a = torch.randn(m, k)
    b = torch.randn(k, n)
    torch.mm(a, b)  # warm-up: packing buffers, thread pool
    t0 = time.perf_counter()
    for _ in range(reps):
        torch.mm(a, b)
    return 2.0 * m * k * n * reps / (time.perf_counter() - t0) / 1e9


# torch counts the CUDA attention kernels but not the CPU flash attention, which
# the encoders run on this machine; its arguments lead with the same tensors.
def _attention(q: Any, k: Any, v: Any, *_: Any, **__: Any) -> int:
    return int(sdpa_flop_count(q, k, v))  # type: ignore[no-untyped-call]


def _attention_backward(grad: Any, q: Any, k: Any, v: Any, *_: Any, **__: Any) -> int:
    return int(sdpa_backward_flop_count(grad, q, k, v))  # type: ignore[no-untyped-call]


_ATTENTION = {
    torch.ops.aten._scaled_dot_product_flash_attention_for_cpu: _attention,
    torch.ops.aten._scaled_dot_product_flash_attention_for_cpu_backward: _attention_backward,
}


@contextlib.contextmanager
def _quiet_stderr() -> Iterator[None]:
    """Silence file descriptor 2: kineto prints a line at every profiler start and stop."""
    saved = os.dup(2)
    with open(os.devnull, "w") as null:
        os.dup2(null.fileno(), 2)
        try:
            yield
        finally:
            os.dup2(saved, 2)
            os.close(saved)


def step_profile(
    layer: Layer, n_tasks: int, n_uavs: int, batch: int, steps: int, top: int
) -> dict[str, Any]:
    """FLOPs, measured rate and top ops of one fp32 training step of ``layer``."""
    trainer, data = warm_trainer(layer, n_tasks, n_uavs, batch, "fp32", "cpu")
    idx = np.arange(len(data))
    counter = FlopCounterMode(display=False, custom_mapping=_ATTENTION)
    with counter:
        trainer._step(data, idx, None)
    flops = counter.get_total_flops()
    by_op = counter.get_flop_counts().get("Global", {})
    seconds = time_steps(trainer, data, steps, "cpu") / steps
    with _quiet_stderr(), profile(activities=[ProfilerActivity.CPU]) as prof:
        trainer._step(data, idx, None)
    events = sorted(prof.key_averages(), key=lambda e: e.self_cpu_time_total, reverse=True)
    total_us = sum(e.self_cpu_time_total for e in events)
    return {
        "layer": layer,
        "tasks": n_tasks,
        "uavs": n_uavs,
        "batch": batch,
        "threads": torch.get_num_threads(),
        "gflop_per_instance": round(flops / batch / 1e9, 4),
        "step_s": round(seconds, 3),
        "inst_per_s": round(batch / seconds, 1),
        "achieved_gflops": round(flops / seconds / 1e9, 1),
        "flop_share": {
            str(op): round(n / flops, 3)
            for op, n in sorted(by_op.items(), key=lambda kv: -kv[1])[:6]
        },
        "top_self_cpu": [
            {"op": e.key, "share": round(e.self_cpu_time_total / total_us, 3), "calls": e.count}
            for e in events[:top]
        ],
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--tasks", type=int, default=80)
    ap.add_argument("--uavs", type=int, default=4)
    ap.add_argument("--batch", type=int, default=512)
    ap.add_argument("--steps", type=int, default=3)
    ap.add_argument("--top", type=int, default=12)
    ap.add_argument("--gemm", type=int, default=2048)
    args = ap.parse_args()
    square = matmul_gflops(args.gemm, args.gemm, args.gemm)
    feed_forward = matmul_gflops(args.batch * (args.tasks + 1), 128, 512)
    for layer in LAYERS:
        result = step_profile(layer, args.tasks, args.uavs, args.batch, args.steps, args.top)
        result["matmul_gflops"] = round(square, 1)
        result["feed_forward_gflops"] = round(feed_forward, 1)
        result["bound_inst_per_s"] = round(square / result["gflop_per_instance"], 1)
        print(json.dumps(result), flush=True)


if __name__ == "__main__":
    main()
