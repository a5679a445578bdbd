"""``dldrl bench train``: training-step throughput on this machine, fast vs reference.

Measures, in one run and side by side, the shipped training step (``auto``
precision: bf16 autocast where the CPU has AMX-BF16 or AVX512-BF16, or on a CUDA
GPU with bf16) and the plain fp32 reference step, on fresh identically seeded
models (:mod:`models.training.step_speed`). With ``--json`` it prints one line::

    {"layer": ..., "fast_inst_per_s": x, "reference_inst_per_s": y, "threads": t, "bf16": b, ...}

Close other torch jobs first: two of them on the same cores slow each other badly.
"""

from __future__ import annotations

import argparse
import json

import torch

from models import allocator
from models.training.config import require_device
from models.training.step_speed import LAYERS, compare_steps
from pipeline.cli.argtypes import int_at_least


def add_parser(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = subparsers.add_parser(
        "bench",
        help="measure this machine's training speed",
        description="Benchmarks of this machine. 'train': instances per second of one "
        "layer's training step, the shipped fast step and the fp32 reference side by side.",
    )
    what = p.add_subparsers(dest="bench", metavar="WHAT", required=True)
    t = what.add_parser(
        "train",
        help="training-step throughput, fast vs fp32 reference",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    t.add_argument("--tasks", type=int_at_least(1), default=80, metavar="N", help="default 80")
    t.add_argument("--uavs", type=int_at_least(1), default=4, metavar="V", help="default 4")
    t.add_argument(
        "--batch",
        type=int_at_least(1),
        default=512,
        metavar="B",
        help="instances (upper) or subsets (lower) per step, default 512",
    )
    t.add_argument("--layer", choices=LAYERS, default="upper", help="default upper")
    t.add_argument(
        "--steps", type=int_at_least(1), default=3, metavar="K", help="timed steps, default 3"
    )
    t.add_argument("--device", default="cpu", help="cpu (default) or cuda[:k]")
    t.add_argument(
        "--threads",
        type=int_at_least(0),
        default=0,
        metavar="T",
        help="torch threads, 0 = default",
    )
    t.add_argument(
        "--imitate",
        action="store_true",
        help="also time an imitation step (teacher-forced cross-entropy, the fast "
        "precision): imitation_inst_per_s",
    )
    t.add_argument("--json", action="store_true", help="print one JSON line")


def run(args: argparse.Namespace) -> int:
    require_device(args.device, "--device")
    if args.threads:
        torch.set_num_threads(args.threads)
    result = compare_steps(args.layer, args.tasks, args.uavs, args.batch, args.steps, args.device)
    result["allocator"] = allocator.active()  # both steps ran under it (one process)
    if args.imitate:
        from models.training.imitation_speed import imitation_inst_per_s

        speed = imitation_inst_per_s(
            args.layer, args.tasks, args.uavs, args.batch, "auto", args.steps, args.device
        )
        result["imitation_inst_per_s"] = round(speed, 1)
    if args.json:
        print(json.dumps(result), flush=True)
        return 0
    unit = "instances" if args.layer == "upper" else "subsets"
    print(
        f"{args.layer} training, U{args.uavs}-N{args.tasks}, batch {args.batch}, "
        f"{args.device}, {result['threads']} threads, {result['allocator']} malloc"
    )
    print(
        f"  fast step ({'bf16' if result['bf16'] else 'fp32'}): "
        f"{result['fast_inst_per_s']:.1f} {unit}/s"
    )
    print(f"  fp32 reference step: {result['reference_inst_per_s']:.1f} {unit}/s")
    ratio = result["fast_inst_per_s"] / max(result["reference_inst_per_s"], 1e-9)
    print(f"  speed-up: {ratio:.2f}x")
    if args.imitate:
        im = result["imitation_inst_per_s"]
        print(
            f"  imitation step: {im:.1f} {unit}/s "
            f"({im / max(result['fast_inst_per_s'], 1e-9):.2f}x the RL step)"
        )
    return 0
