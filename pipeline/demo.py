"""The README's main job until the distributed pipeline lands: pretrain the lower
attention model for about a minute, then solve a few fresh OP20 instances with it
and verify them with the independent checker.

Run with ``make run`` (or ``.venv/bin/python -m pipeline.demo``). Everything goes
under ``runs/demo/`` in the repository; a second run resumes the checkpoint.
"""

from __future__ import annotations

import sys
from pathlib import Path

from pipeline.cli import main as dldrl

ROOT = Path(__file__).resolve().parent.parent
OUT = ROOT / "runs" / "demo"
CONFIG = ROOT / "configs" / "pretrain_op20_tiny.toml"


def main(out: Path = OUT, config: Path = CONFIG) -> int:
    """Run the four demo commands, writing under ``out``; 0 or the first failing status."""
    out.mkdir(parents=True, exist_ok=True)
    ckpt = out / "op20-demo.pt"
    steps = [
        [
            "pretrain",
            "--config",
            str(config),
            "--out",
            str(ckpt),
            "--resume",
            "--max-minutes",
            "1",
        ],
        [
            "generate",
            "--tasks",
            "20",
            "--uavs",
            "1",
            "--count",
            "5",
            "--seed",
            "1234",
            "--out",
            str(out / "op20.json"),
        ],
        [
            "solve",
            str(out / "op20.json"),
            "--method",
            "am",
            "--model",
            str(ckpt),
            "--decode",
            "sampling",
            "--samples",
            "128",
            "--out",
            str(out / "op20-am.json"),
        ],
        ["check", str(out / "op20.json"), str(out / "op20-am.json")],
    ]
    for argv in steps:
        print(f"$ dldrl {' '.join(argv)}", flush=True)
        rc = dldrl(argv)
        if rc != 0:
            return rc
    return 0


if __name__ == "__main__":
    sys.exit(main())
