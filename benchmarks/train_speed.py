"""Training-step throughput of both layers, fast (auto precision) vs fp32 reference.

One JSON line per layer, as ``dldrl bench train --json`` prints, without importing
the CLI (whose other commands need MLflow, Ray and the solvers). Usage::

    python -m benchmarks.train_speed --device cuda --batch 512
"""

from __future__ import annotations

import argparse
import json

from models.training.step_speed import LAYERS, compare_steps


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--tasks", type=int, default=80)
    ap.add_argument("--uavs", type=int, default=4)
    ap.add_argument("--batch", type=int, default=512)
    ap.add_argument("--steps", type=int, default=3)
    args = ap.parse_args()
    for layer in LAYERS:
        result = compare_steps(layer, args.tasks, args.uavs, args.batch, args.steps, args.device)
        print(json.dumps(result), flush=True)


if __name__ == "__main__":
    main()
