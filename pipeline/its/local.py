"""Run the whole ITS schedule in one process (tests, laptops, users without a cluster).

The executor walks :func:`models.training.its_schedule.its_schedule` step by step and keeps
both layers' trainers. After every step it writes one checkpoint (both trainers,
the current lower dataset, the step cursor, the learning curves) atomically, so a
stopped run resumes at the next step. Metrics go through a small callbacks
interface; this module never imports MLflow or Ray.
"""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import torch

from models.configs import from_dict
from models.dldrl import DLDRLPolicy
from models.lower.attention_model import AttentionModel, LowerModelConfig
from models.lower.subproblems import Layout, SubproblemBatch
from models.seeding import derive_seed
from models.training.its_schedule import Step, its_schedule
from models.training.layers import (
    SHUFFLE,
    LowerLayer,
    TensorDataset,
    UpperLayer,
    allocate_subsets,
    batch_tensors,
    build_models,
    upper_epoch_data,
)
from models.training.metrics import migrate_row
from models.training.reinforce import ReinforceTrainer
from models.upper.allocation_model import AllocationPolicy, UpperModelConfig
from models.upper.dataset import UniformInstanceDataset
from pipeline.config import ITSRunConfig, resumed_config
from pipeline.its.checkpoints import solver_payload
from storage.checkpoints import CheckpointError, load_checkpoint, save_checkpoint
from storage.model_files import init_weights

log = logging.getLogger(__name__)


class ITSCallbacks(Protocol):
    """Where the executor reports; the MLflow implementation lives at the edge."""

    def on_step(self, step: Step, metrics: dict[str, float]) -> None: ...


class JsonlCallbacks:
    """Append one JSON line per step to a file: the learning curves."""

    def __init__(self, path: Path) -> None:
        self.path = path

    def on_step(self, step: Step, metrics: dict[str, float]) -> None:
        with self.path.open("a", encoding="utf-8") as f:
            f.write(json.dumps(step_row(step, metrics)) + "\n")


def step_row(step: Step, metrics: dict[str, float]) -> dict[str, Any]:
    """One learning-curve row: where in the schedule, then the step's metrics."""
    return {
        "step": step.index,
        "kind": step.kind,
        "phase": step.phase,
        "epoch": step.epoch,
        **metrics,
    }


@dataclass
class ITSRun:
    """Both layers, sharing one lower model, and where the schedule stands."""

    config: ITSRunConfig
    upper_layer: UpperLayer
    lower_layer: LowerLayer
    cursor: int = 0
    lower_data: SubproblemBatch | None = None
    history: list[dict[str, Any]] = field(default_factory=list)
    wall_s: float = 0.0
    #: The MLflow run this training logs to, kept so that a resume continues it.
    tracking_run_id: str = ""

    # -- construction --------------------------------------------------------
    @classmethod
    def create(cls, config: ITSRunConfig, load_init: bool = True) -> ITSRun:
        """A fresh run; ``load_init=False`` when a checkpoint overwrites the weights."""
        setup = config.training
        upper, lower = build_models(setup, *(init_weights(setup) if load_init else (None, None)))
        # One lower model, trained by the lower layer and routing for the upper one.
        return cls(config, UpperLayer(setup, upper, lower), LowerLayer(setup, lower, upper))

    @property
    def upper(self) -> AllocationPolicy:
        return self.upper_layer.upper

    @property
    def lower(self) -> AttentionModel:
        return self.lower_layer.lower

    @property
    def policy(self) -> DLDRLPolicy:
        return self.upper_layer.policy

    @property
    def upper_trainer(self) -> ReinforceTrainer[Any]:
        return self.upper_layer.trainer

    @property
    def lower_trainer(self) -> ReinforceTrainer[Any]:
        return self.lower_layer.trainer

    # -- data ------------------------------------------------------------------
    def upper_epoch_data(self, epoch: int) -> UniformInstanceDataset:
        return upper_epoch_data(self.config.training, epoch)

    def allocate_subsets(
        self,
        data: UniformInstanceDataset,
        limit: int | None = None,
        decode: str = "greedy",
        seed: int = 0,
    ) -> SubproblemBatch:
        """Roll the upper policy over ``data`` and return the V*len(data) UAV subsets."""
        return allocate_subsets(self.upper, data, self.config.layout, limit, decode, seed)

    # -- steps -----------------------------------------------------------------
    def run_step(self, step: Step) -> dict[str, float]:
        cfg = self.config
        metrics: dict[str, float] = {}
        if step.kind == "pretrain_lower":
            metrics = self.lower_layer.pretrain_epoch(step.lower_epoch)
        elif step.kind == "train_upper":
            metrics = self.upper_layer.train_epoch(step.epoch)
        elif step.kind == "generate_lower_data":
            t0 = time.perf_counter()
            subsets = self.allocate_subsets(
                self.upper_epoch_data(step.epoch),
                None,
                cfg.lower_data_decode,
                derive_seed(cfg.seed, SHUFFLE, step.epoch),
            )
            order = torch.from_numpy(
                np.random.default_rng(derive_seed(cfg.seed, SHUFFLE, step.epoch)).permutation(
                    subsets.size
                )
            )
            self.lower_data = subsets.index(
                order.to(subsets.coords.device)
            )  # shuffled, as Algorithm 1 asks
            self.lower_layer.use_allocations = True
            dt = time.perf_counter() - t0
            metrics = {
                "rollout/subsets": float(subsets.size),
                "rollout/seconds": dt,
                "rollout/instances_per_s": cfg.upper.epoch_size / max(dt, 1e-9),
            }
        elif step.kind == "train_lower":
            if self.lower_data is None:
                raise RuntimeError("train_lower step without generated lower data")
            n = self.lower_data.size
            if step.n_slices > 1:  # intensive: disjoint slices of the V*epoch_size subsets
                lo, hi = (
                    n * step.slice_index // step.n_slices,
                    n * (step.slice_index + 1) // step.n_slices,
                )
                part = self.lower_data.index(
                    torch.arange(lo, hi, device=self.lower_data.coords.device)
                )
            else:  # alternate: epoch_size subsets of the fresh dataset
                keep = torch.arange(
                    min(n, cfg.lower.epoch_size), device=self.lower_data.coords.device
                )
                part = self.lower_data.index(keep)
            metrics = self.lower_layer.train_chunks([TensorDataset(part)])
        elif step.kind == "refresh_baseline":
            metrics = self.upper_layer.refresh_baseline()
        return metrics

    # -- persistence -------------------------------------------------------------
    def checkpoint_payload(self) -> dict[str, Any]:
        ld = self.lower_data
        return {
            **solver_payload(self.config, self.upper.state_dict(), self.lower.state_dict()),
            "upper_trainer": self.upper_trainer.state_dict(),
            "lower_trainer": self.lower_trainer.state_dict(),
            "cursor": self.cursor,
            "lower_data": None if ld is None else batch_tensors(ld),
            "history": self.history,
            "wall_s": self.wall_s,
            "tracking_run_id": self.tracking_run_id,
        }

    @classmethod
    def resume(cls, path: str | Path) -> ITSRun:
        ckpt = load_checkpoint(path)
        if ckpt.get("layer") != "dldrl" or "cursor" not in ckpt:
            raise CheckpointError(f"{path}: not a DL-DRL training checkpoint")
        config = from_dict(ITSRunConfig, ckpt["run_config"], "checkpoint.run_config")
        run = cls.create(config, load_init=False)
        run.lower_data = (
            None
            if ckpt["lower_data"] is None
            else SubproblemBatch(**ckpt["lower_data"]).to(run.config.device)
        )
        run.lower_layer.use_allocations = run.lower_data is not None
        run.history = [migrate_row(r) for r in ckpt["history"]]
        run.upper_trainer.load_state_dict(ckpt["upper_trainer"])
        run.lower_trainer.load_state_dict(ckpt["lower_trainer"])
        run.policy.lower.eval()
        run.cursor = int(ckpt["cursor"])
        run.wall_s = float(ckpt["wall_s"])
        run.tracking_run_id = str(ckpt.get("tracking_run_id", ""))
        return run


def load_dldrl_models(
    path: str | Path, device: str = "cpu"
) -> tuple[AllocationPolicy, AttentionModel, Layout]:
    """The upper and lower models of a DL-DRL checkpoint, in eval mode."""
    ckpt = load_checkpoint(path, device)
    if ckpt.get("layer") != "dldrl":
        raise CheckpointError(
            f"{path}: not a DL-DRL checkpoint (layer={ckpt.get('layer')!r}); "
            "--method am takes lower-layer checkpoints"
        )
    try:
        upper = AllocationPolicy(from_dict(UpperModelConfig, ckpt["upper_config"])).to(device)
        lower = AttentionModel(from_dict(LowerModelConfig, ckpt["lower_config"])).to(device)
        upper.load_state_dict(ckpt["upper"])
        lower.load_state_dict(ckpt["lower"])
        layout = ckpt["run_config"]["layout"]
    except (KeyError, RuntimeError, ValueError) as exc:
        msg = " ".join(str(exc).split())[:300]
        raise CheckpointError(f"{path}: DL-DRL checkpoint does not fit its config: {msg}") from None
    return upper.eval(), lower.eval(), layout


def run_its_local(
    config: ITSRunConfig | None,
    out: str | Path,
    resume: bool = False,
    callbacks: ITSCallbacks | None = None,
    max_steps: int | None = None,
    progress: bool = True,
    make_callbacks: Callable[[ITSRun], ITSCallbacks] | None = None,
) -> ITSRun:
    """Execute the schedule from the cursor; checkpoint ``out`` after every step.

    On resume, a given ``config`` must equal the stored one except for
    ``its.epochs``, which may grow (the schedule of E epochs is a prefix of the
    schedule of more). The JSON Lines curve beside ``out`` is rewritten from the
    checkpoint's history, which is written first and so is the authority.
    """
    out = Path(out)
    curve = out.with_suffix(".curve.jsonl")
    if resume and out.exists():
        run = ITSRun.resume(out)
        if config is not None:
            run.config = resumed_config(config, run.config, str(out))
        if callbacks is None:
            curve.write_text("".join(json.dumps(row) + "\n" for row in run.history))
    else:
        if config is None:
            raise ValueError("a config is needed to start a new ITS run")
        run = ITSRun.create(config)
        if callbacks is None:
            curve.write_text("")
    steps = list(its_schedule(run.config.its))
    if make_callbacks is not None:  # e.g. MLflow, which needs the run (and its run id)
        callbacks = make_callbacks(run)
    cbs = callbacks or JsonlCallbacks(curve)
    for done, step in enumerate(steps[run.cursor :], start=1):
        t0 = time.perf_counter()
        metrics = run.run_step(step)
        dt = time.perf_counter() - t0
        run.wall_s += dt
        metrics[f"time/{step.kind}_s"] = dt
        run.history.append(step_row(step, metrics))
        run.cursor = step.index + 1
        save_checkpoint(out, run.checkpoint_payload())
        cbs.on_step(step, metrics)
        if progress:
            shown = {
                k: round(v, 4)
                for k, v in metrics.items()
                if k.endswith(("cost", "objective", "_s"))
            }
            print(
                f"[{step.index + 1}/{len(steps)}] {step.phase} {step.kind} e={step.epoch} {shown}",
                flush=True,
            )
        if max_steps is not None and done >= max_steps:
            break
    return run
