"""A/B of the imitation options at equal epochs, from one starting pair.

Each arm is the ITS config given (its imitation phase only: ``its.epochs = 0``)
with one ``[imitate]`` option changed, run by the single-process executor into its
own checkpoint. The upper arms imitate ``--upper-epochs`` epochs and no lower ones;
the lower arms start from the config's lower layer and imitate ``--lower-epochs``
epochs under the upper policy of ``--upper-from`` (a checkpoint whose upper layer is
already imitated, so that every lower arm sees the same subsets). Labels come from
the config's label store; the subset labels are reused when the run name and the
upper weights are the same, so every lower arm trains on the same labels. Prints one
JSON line per arm: the greedy validation after each epoch, the last imitation
loss, and the seconds.

Usage (nothing else running)::

    .venv/bin/python -m benchmarks.imitation_ab --config configs/its_u4_n80_imitate_cpu.toml \
        --upper-from /work/runs/im-u4-n80/after-imitation.pt --out /work/runs/ab
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

from models.configs import from_dict, load_config
from pipeline.config import ITSRunConfig
from pipeline.its.local import run_its_local

UPPER_ARMS: dict[str, dict[str, Any]] = {
    "policy-mask": {"upper": {"align": "policy", "unvisited": "mask"}},
    "policy-nearest": {"upper": {"align": "policy", "unvisited": "nearest"}},
    "permutation-mask": {"upper": {"align": "permutation", "unvisited": "mask"}},
}
LOWER_ARMS: dict[str, dict[str, Any]] = {
    "better": {"lower": {"direction": "better"}},
    "both": {"lower": {"direction": "both"}},
    "given": {"lower": {"direction": "given"}},
}


def arm(
    base: ITSRunConfig,
    imitate: dict[str, Any],
    its: dict[str, Any],
    extra: dict[str, Any],
    out: Path,
) -> dict[str, Any]:
    cfg = from_dict(ITSRunConfig, {"imitate": imitate, "its": its, **extra}, "arm", base=base)
    t0 = time.perf_counter()
    run = run_its_local(cfg, out, progress=False)
    seconds = time.perf_counter() - t0
    vals, loss = [], None
    for row in run.history:
        for layer in ("upper", "lower"):
            if row["kind"] == f"imitate_{layer}":
                vals.append(round(row[f"{layer}/val_greedy_objective"], 3))
                loss = round(row[f"{layer}/imitation_loss"], 4)
    return {"val_greedy": vals, "last_loss": loss, "seconds": round(seconds, 1)}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--config", type=Path, required=True)
    p.add_argument("--upper-from", required=True, help="a checkpoint with an imitated upper layer")
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--upper-epochs", type=int, default=1)
    p.add_argument("--lower-epochs", type=int, default=1)
    p.add_argument("--arms", nargs="*", default=[*UPPER_ARMS, *LOWER_ARMS])
    args = p.parse_args()
    base = load_config(args.config, ITSRunConfig)
    none = {"epochs": 0, "pretrain_epochs": 0}
    for name in args.arms:
        if name in UPPER_ARMS:
            its = {**none, "imitate_upper_epochs": args.upper_epochs, "imitate_lower_epochs": 0}
            row = arm(base, UPPER_ARMS[name], its, {}, args.out / f"upper-{name}" / "run.pt")
        else:
            its = {**none, "imitate_upper_epochs": 0, "imitate_lower_epochs": args.lower_epochs}
            # The run's checkpoint name is the subset labels' tag: "run", as in the
            # config's own run, so that the same labels are reused.
            extra = {"upper_init": args.upper_from}
            row = arm(base, LOWER_ARMS[name], its, extra, args.out / f"lower-{name}" / "run.pt")
        print(json.dumps({"arm": name, **row}), flush=True)


if __name__ == "__main__":
    main()
