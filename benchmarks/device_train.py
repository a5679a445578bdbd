"""A wall-clock-budgeted upper-layer training run, for a quick check of a device.

Starts from a shipped DL-DRL checkpoint (both layers), trains its upper layer on
``--device`` in the trainer's ``auto`` precision with the paper's rollout baseline
(epochs of ``--epoch-size`` uniform instances, batch ``--batch``), and after every
epoch appends one line to ``OUT/<name>.curve.jsonl``: wall seconds, instances
seen, training cost, the greedy objective on ``--val`` fixed instances, and the
epoch's instances per second. The last checkpoint goes to ``OUT/<name>.pt`` in the
shipped format, so ``dldrl solve --model OUT/<name>.pt`` loads it on any machine.
Imports only torch, numpy and this repository's ``models``/``storage`` code, which
is all that a bare GPU machine is sure to have. Usage::

    python -m benchmarks.device_train OUT --device cuda --minutes 5
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import torch

from models.dldrl import DLDRLPolicy
from models.lower.attention_model import AttentionModel, LowerModelConfig
from models.training.baselines import RolloutBaseline, greedy_costs
from models.training.reinforce import OptimConfig, ReinforceTrainer
from models.upper.allocation_model import AllocationPolicy, UpperModelConfig
from models.upper.dataset import UniformInstanceDataset
from storage.checkpoints import load_checkpoint, save_checkpoint


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("out", type=Path, help="output folder")
    ap.add_argument("--model", default="checkpoints/dldrl-u4-n80.pt")
    ap.add_argument("--device", default="cuda")
    ap.add_argument("--minutes", type=float, default=5.0)
    ap.add_argument("--tasks", type=int, default=80)
    ap.add_argument("--batch", type=int, default=512)
    ap.add_argument("--epoch-size", type=int, default=25_600)
    ap.add_argument("--val", type=int, default=1000)
    ap.add_argument("--name", default="device-u4-n80")
    args = ap.parse_args()
    ckpt = load_checkpoint(args.model, args.device)
    upper = AllocationPolicy(UpperModelConfig(**ckpt["upper_config"])).to(args.device)
    lower = AttentionModel(LowerModelConfig(**ckpt["lower_config"])).to(args.device)
    upper.load_state_dict(ckpt["upper"])
    lower.load_state_dict(ckpt["lower"])
    policy = DLDRLPolicy(upper, lower, ckpt["run_config"]["layout"])
    n = args.tasks

    def eval_set(k: int) -> UniformInstanceDataset:
        return UniformInstanceDataset.generate(
            n, min(args.val, 10_000), 100 + k, device=args.device
        )

    baseline: RolloutBaseline[object] = RolloutBaseline(policy, eval_set, batch_size=args.batch)
    trainer: ReinforceTrainer[object] = ReinforceTrainer(
        policy,
        baseline,
        OptimConfig(1e-4, 0.995, 3.0),
        seed=0,
        parameters=policy.trainable_parameters(),
        precision="auto",
    )
    val = UniformInstanceDataset.generate(n, args.val, 1234, device=args.device)
    args.out.mkdir(parents=True, exist_ok=True)
    curve = args.out / f"{args.name}.curve.jsonl"
    curve.write_text("", encoding="utf-8")
    device_name = torch.cuda.get_device_name() if args.device.startswith("cuda") else "cpu"
    print(
        f"# {device_name}, torch {torch.__version__}, precision {trainer.precision}, "
        f"U{upper.n_uavs}-N{n}, batch {args.batch}, {args.minutes} min",
        flush=True,
    )
    t0, seen, epoch = time.time(), 0, 0
    start = float(-greedy_costs(policy, val, args.batch).mean())
    print(f"epoch - greedy {start:.3f}", flush=True)
    while time.time() - t0 < args.minutes * 60:
        data = UniformInstanceDataset.generate(n, args.epoch_size, 5000 + epoch, device=args.device)
        stats = trainer.train_epoch(data, args.batch)
        seen += len(data)
        greedy = float(-greedy_costs(policy, val, args.batch).mean())
        row = {
            "epoch": epoch,
            "wall_s": round(time.time() - t0, 2),
            "instances": seen,
            "cost": stats.cost,
            "val_objective": greedy,
            "inst_per_s": round(len(data) / stats.seconds, 1),
            "device": device_name,
            "precision": trainer.precision,
        }
        with curve.open("a", encoding="utf-8") as fh:
            fh.write(json.dumps(row) + "\n")
        print(
            f"epoch {epoch} {row['wall_s']:.0f}s greedy {greedy:.3f} "
            f"{row['inst_per_s']:.0f} inst/s",
            flush=True,
        )
        epoch += 1
    out = {**ckpt, "upper": {k: v.cpu() for k, v in upper.state_dict().items()}}
    out["lower"] = {k: v.cpu() for k, v in lower.state_dict().items()}
    out.pop("format", None)
    save_checkpoint(args.out / f"{args.name}.pt", out)
    print(f"wrote {args.out / (args.name + '.pt')} and {curve}", flush=True)


if __name__ == "__main__":
    main()
