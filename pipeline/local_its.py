"""Run the whole ITS schedule in one process (tests, laptops, users without a cluster).

The executor walks :func:`pipeline.its_schedule.its_schedule` step by step and keeps
both layers' trainers. After every step it writes one checkpoint (both trainers,
the current lower dataset, the step cursor, the learning curves) atomically, so a
stopped run resumes at the next step. Metrics go through a small callbacks
interface; this module never imports MLflow or Ray.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import torch

from models.adapter import subproblems_from_allocation
from models.dldrl import DLDRLPolicy
from models.lower.attention_model import AttentionModel, LowerModelConfig
from models.lower.dataset import UniformOPDataset
from models.lower.subproblems import Layout, SubproblemBatch
from models.seeding import derive_seed
from models.training.baselines import (
    RolloutBaseline,
    WarmupBaseline,
    greedy_costs,
)
from models.training.protocols import Dataset
from models.training.reinforce import EpochStats, ReinforceTrainer
from models.upper.allocation_model import AllocationPolicy, UpperModelConfig
from models.upper.dataset import UniformInstanceDataset
from pipeline.baseline_factory import build_baseline
from pipeline.config import (
    ConfigError,
    ITSRunConfig,
    flatten,
    from_dict,
    require_device,
    to_dict,
)
from pipeline.its_schedule import Step, its_schedule
from storage.checkpoints import CheckpointError, load_checkpoint, save_checkpoint

log = logging.getLogger(__name__)

# Stream keys for derive_seed: each kind of data has its own stream.
PRETRAIN, UPPER, UPPER_EVAL, LOWER_EVAL, SHUFFLE = 11, 12, 13, 14, 15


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


class TensorDataset:
    """A fixed, padded batch of lower subproblems usable as a trainer dataset."""

    def __init__(self, batch: SubproblemBatch) -> None:
        self.data = batch

    def __len__(self) -> int:
        return self.data.size

    def batch(self, idx: np.ndarray) -> SubproblemBatch:
        return self.data.index(torch.from_numpy(idx).to(self.data.coords.device))

    def state_dict(self) -> dict[str, torch.Tensor]:
        """The tensors; a baseline stores them because they cannot be redrawn."""
        return _batch_tensors(self.data)

    @classmethod
    def from_state_dict(cls, state: dict[str, torch.Tensor]) -> TensorDataset:
        return cls(SubproblemBatch(**state))


class StoredUniformOP(UniformOPDataset):
    """A uniform OP evaluation set that a baseline stores whole in its checkpoint.

    The lower layer's evaluation set is uniform OP until the upper layer has
    produced allocations, and allocation-based after; which one the k-th set is
    depends on *when* it was drawn, so it cannot be redrawn from k on resume.
    """

    def state_dict(self) -> dict[str, Any]:
        return {"coords": torch.from_numpy(self.coords), "max_distance": self.max_distance}


def restore_eval_set(state: dict[str, Any], device: str) -> Dataset[Any]:
    if "max_distance" in state:
        return StoredUniformOP(state["coords"].numpy(), float(state["max_distance"]), device)
    return TensorDataset.from_state_dict({k: v.to(device) for k, v in state.items()})


def _batch_tensors(b: SubproblemBatch) -> dict[str, torch.Tensor]:
    return {
        "coords": b.coords,
        "prizes": b.prizes,
        "node_valid": b.node_valid,
        "choosable": b.choosable,
        "max_length": b.max_length,
        "task_ids": b.task_ids,
    }


@dataclass
class ITSRun:
    """Both layers, their trainers, and where the schedule stands."""

    config: ITSRunConfig
    upper: AllocationPolicy
    lower: AttentionModel
    policy: DLDRLPolicy
    upper_trainer: ReinforceTrainer[Any]
    lower_trainer: ReinforceTrainer[Any]
    cursor: int = 0
    lower_data: SubproblemBatch | None = None
    history: list[dict[str, Any]] = field(default_factory=list)
    wall_s: float = 0.0
    #: The MLflow run this training logs to, kept so that a resume continues it.
    tracking_run_id: str = ""

    # -- construction --------------------------------------------------------
    @classmethod
    def create(cls, config: ITSRunConfig) -> ITSRun:
        if config.threads:
            torch.set_num_threads(config.threads)
        require_device(config.device, "device")
        torch.manual_seed(config.seed)
        dev = config.device
        upper = AllocationPolicy(config.upper_model).to(dev)
        lower = AttentionModel(config.lower_model).to(dev)
        if config.lower_init:
            from pipeline.pretrain_lower import load_lower_model

            init = load_lower_model(config.lower_init, dev)
            if init.config != config.lower_model:
                raise CheckpointError(
                    f"lower_init {config.lower_init}: its architecture {init.config} differs "
                    f"from lower_model {config.lower_model}"
                )
            lower.load_state_dict(init.state_dict())
        policy = DLDRLPolicy(upper, lower, config.layout)
        p = config.problem
        holder: list[ITSRun] = []  # the run, once built (the closures need it later)

        def upper_eval(k: int) -> UniformInstanceDataset:
            return UniformInstanceDataset.generate(
                p.n_tasks,
                config.upper.baseline.eval_size,
                derive_seed(config.seed, UPPER_EVAL, k),
                p.max_distance,
                dev,
            )

        def lower_eval(k: int) -> Dataset[Any]:
            # Before the first allocation-driven phase, and for DL-DRL-I, the lower
            # layer is evaluated on uniform OP; afterwards on the upper's allocations.
            if not holder or holder[0].lower_data is None:
                return StoredUniformOP.generate(
                    p.lower_tasks,
                    config.lower.baseline.eval_size,
                    derive_seed(config.seed, LOWER_EVAL, k),
                    p.max_distance,
                    dev,
                )
            return TensorDataset(
                holder[0].allocate_subsets(upper_eval(10_000 + k), config.lower.baseline.eval_size)
            )

        upper_trainer: ReinforceTrainer[Any] = ReinforceTrainer(
            policy,
            build_baseline(config.upper.baseline, policy, upper_eval, 256),
            config.upper.optim,
            config.seed,
            parameters=policy.trainable_parameters(),
        )
        lower_trainer: ReinforceTrainer[Any] = ReinforceTrainer(
            lower,
            build_baseline(
                config.lower.baseline,
                lower,
                lower_eval,
                1024,
                lambda state: restore_eval_set(state, dev),
            ),
            config.lower.optim,
            config.seed + 1,
        )
        holder.append(cls(config, upper, lower, policy, upper_trainer, lower_trainer))
        return holder[0]

    # -- data ------------------------------------------------------------------
    def upper_epoch_data(self, epoch: int) -> UniformInstanceDataset:
        p = self.config.problem
        return UniformInstanceDataset.generate(
            p.n_tasks,
            self.config.upper.epoch_size,
            derive_seed(self.config.seed, UPPER, epoch),
            p.max_distance,
            self.config.device,
        )

    def upper_validation(self) -> UniformInstanceDataset:
        p = self.config.problem
        return UniformInstanceDataset.generate(
            p.n_tasks,
            self.config.upper.val_size,
            self.config.val_seed,
            p.max_distance,
            self.config.device,
        )

    def allocate_subsets(
        self,
        data: UniformInstanceDataset,
        limit: int | None = None,
        decode: str = "greedy",
        seed: int = 0,
    ) -> SubproblemBatch:
        """Roll the upper policy over ``data`` and return the V*len(data) UAV subsets."""
        gen = torch.Generator(device=self.config.device).manual_seed(seed)
        self.upper.eval()
        parts = []
        with torch.no_grad():
            for start in range(0, len(data), 256):
                b = data.batch(np.arange(start, min(start + 256, len(data))))
                alloc = self.upper(b.coords, decode, 1, gen)
                parts.append(
                    subproblems_from_allocation(
                        b.coords,
                        b.prizes,
                        b.max_length,
                        alloc.uav[:, 0],
                        self.upper.n_uavs,
                        self.config.layout,
                    )
                )
        merged = _concat(parts, self.config.layout, self.config.problem.n_tasks)
        if limit is not None and merged.size > limit:
            merged = merged.index(torch.arange(limit, device=merged.coords.device))
        return merged

    # -- steps -----------------------------------------------------------------
    def run_step(self, step: Step) -> dict[str, float]:
        cfg = self.config
        p = cfg.problem
        metrics: dict[str, float] = {}
        if step.kind == "pretrain_lower":
            data = UniformOPDataset.generate(
                p.lower_tasks,
                cfg.lower.epoch_size,
                derive_seed(cfg.seed, PRETRAIN, step.lower_epoch),
                p.max_distance,
                cfg.device,
            )
            metrics = self._lower_epoch(data)
        elif step.kind == "train_upper":
            stats = self.upper_trainer.train_epoch(
                self.upper_epoch_data(step.epoch),
                self._per_step(cfg.upper.batch_size, self.upper_trainer),
            )
            metrics = stats.metrics("upper")
            metrics["upper/val_greedy_objective"] = -float(
                greedy_costs(self.policy, self.upper_validation(), 256).mean()
            )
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
            metrics = self._lower_epoch(TensorDataset(part))
        elif step.kind == "refresh_baseline":
            bl = self.upper_trainer.baseline
            rollout = bl.rollout if isinstance(bl, WarmupBaseline) else bl
            if isinstance(rollout, RolloutBaseline):
                rollout.policy.load_lower(self.lower.state_dict())  # type: ignore[attr-defined]
                rollout.revalue()
                metrics = {"baseline/upper_eval_cost": float(rollout.values.mean())}
        return metrics

    def _per_step(self, batch_size: int, trainer: ReinforceTrainer[Any]) -> int:
        return max(1, batch_size // trainer.baseline.samples)

    def _lower_epoch(self, data: Dataset[Any]) -> dict[str, float]:
        stats: EpochStats = self.lower_trainer.train_epoch(
            data, self._per_step(self.config.lower.batch_size, self.lower_trainer)
        )
        self.lower.eval()
        return stats.metrics("lower")

    # -- persistence -------------------------------------------------------------
    def checkpoint_payload(self) -> dict[str, Any]:
        ld = self.lower_data
        return {
            "layer": "dldrl",
            "run_config": to_dict(self.config),
            "upper_config": to_dict(self.config.upper_model),
            "lower_config": to_dict(self.config.lower_model),
            "upper": self.upper.state_dict(),
            "lower": self.lower.state_dict(),
            "upper_trainer": self.upper_trainer.state_dict(),
            "lower_trainer": self.lower_trainer.state_dict(),
            "cursor": self.cursor,
            "lower_data": None if ld is None else _batch_tensors(ld),
            "history": self.history,
            "wall_s": self.wall_s,
            "tracking_run_id": self.tracking_run_id,
        }

    @classmethod
    def resume(cls, path: str | Path) -> ITSRun:
        ckpt = load_checkpoint(path)
        if ckpt.get("layer") != "dldrl" or "cursor" not in ckpt:
            raise CheckpointError(f"{path}: not a DL-DRL training checkpoint")
        run = cls.create(from_dict(ITSRunConfig, ckpt["run_config"], "checkpoint.run_config"))
        run.lower_data = (
            None
            if ckpt["lower_data"] is None
            else SubproblemBatch(**ckpt["lower_data"]).to(run.config.device)
        )
        run.history = list(ckpt["history"])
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


def _concat(parts: list[SubproblemBatch], layout: Layout, n_tasks: int) -> SubproblemBatch:
    """Concatenate padded batches, re-padding compact ones to a common width."""
    width = max(p.n_slots for p in parts)

    def pad(t: torch.Tensor, w: int, value: float | int | bool) -> torch.Tensor:
        extra = w - t.shape[1]
        if extra == 0:
            return t
        fill = torch.full((t.shape[0], extra, *t.shape[2:]), value, dtype=t.dtype, device=t.device)
        return torch.cat([t, fill], dim=1)

    return SubproblemBatch(
        coords=torch.cat([pad(p.coords, width + 1, 0.0) for p in parts]),
        prizes=torch.cat([pad(p.prizes, width + 1, 0.0) for p in parts]),
        node_valid=torch.cat([pad(p.node_valid, width + 1, layout == "nslot") for p in parts]),
        choosable=torch.cat([pad(p.choosable, width + 1, False) for p in parts]),
        max_length=torch.cat([p.max_length for p in parts]),
        task_ids=torch.cat([pad(p.task_ids, width, -1) for p in parts]),
    )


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
        if config is not None and config != run.config:
            grown = dataclasses.replace(
                run.config, its=dataclasses.replace(run.config.its, epochs=config.its.epochs)
            )
            if grown != config or config.its.epochs < run.config.its.epochs:
                given, kept = flatten(config), flatten(run.config)
                diff = sorted(k for k in given if given[k] != kept.get(k))
                raise ConfigError(
                    f"{out}: the config differs from the checkpoint's in {diff}; only "
                    "its.epochs may change on resume, and only upwards"
                )
            run.config = config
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
