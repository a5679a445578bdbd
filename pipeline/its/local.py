"""Run the whole ITS schedule in one process (tests, laptops, users without a cluster).

The executor walks :func:`models.training.its_schedule.its_schedule` step by step with
the shared step runner (:mod:`pipeline.its.runner`), and keeps both layers' trainers
in memory. After every step it writes one checkpoint (both trainers, the current
lower dataset's shards, the step cursor, the learning curves) atomically, so a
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

import pyarrow as pa
import pyarrow.parquet as pq
import torch

from models.configs import from_dict
from models.dldrl import DLDRLPolicy, UpperPolicy
from models.lower.attention_model import AttentionModel, LowerModelConfig
from models.lower.dataset import OnDevice, SubproblemDataset
from models.lower.subproblems import Layout
from models.training.its_schedule import Step, its_schedule
from models.training.layers import (
    LowerLayer,
    UpperLayer,
    build_models,
)
from models.training.lower_data import rollout_subsets
from models.training.metrics import migrate_row
from models.training.reinforce import ReinforceTrainer
from models.training.stored_instances import StoredInstances
from models.upper.allocation_model import AllocationPolicy, UpperModelConfig
from models.upper.fleet_model import build_upper
from pipeline.config import ITSRunConfig, resumed_config
from pipeline.its.checkpoints import solver_payload
from pipeline.its.imitation_plan import (
    check_imitation,
    generate,
    lower_label_run,
    upper_label_run,
)
from pipeline.its.runner import Metrics, progress_line, run_step, step_row
from pipeline.its.shard_plan import shard_plan, slice_shards
from pipeline.labels.generate import LabelRun, generate_local
from storage.checkpoints import CheckpointError, load_checkpoint, save_checkpoint
from storage.instance_source import (
    check_same_instance_set,
    instance_set_record,
    open_training_instances,
)
from storage.label_store import read_lower_labels, read_upper_labels
from storage.model_files import init_weights
from storage.subset_store import shard_table, table_to_subproblems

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


def _table_bytes(table: pa.Table) -> torch.Tensor:
    """A shard as Parquet bytes in a uint8 tensor (checkpoints hold tensors only)."""
    sink = pa.BufferOutputStream()
    pq.write_table(table, sink)
    return torch.frombuffer(bytearray(sink.getvalue().to_pybytes()), dtype=torch.uint8)


def _bytes_table(data: torch.Tensor) -> pa.Table:
    return pq.read_table(pa.BufferReader(data.numpy().tobytes()))


@dataclass
class ITSRun:
    """Both layers, sharing one lower model, and where the schedule stands."""

    config: ITSRunConfig
    upper_layer: UpperLayer
    lower_layer: LowerLayer
    cursor: int = 0
    #: The current lower dataset, one Parquet-ready table per shard.
    lower_shards: list[pa.Table] = field(default_factory=list)
    history: list[dict[str, Any]] = field(default_factory=list)
    wall_s: float = 0.0
    #: The MLflow run this training logs to, kept so that a resume continues it.
    tracking_run_id: str = ""
    #: The stored set of ``problem.instances`` (None: the uniform generator) and
    #: what the checkpoint records of it (URI, sha256), checked on resume.
    instances: StoredInstances | None = None
    instance_set: dict[str, Any] = field(default_factory=dict)
    #: Where the imitation phase's label shards go, and the tag of this run's own.
    label_root: str = ""
    label_tag: str = "local"

    # -- construction --------------------------------------------------------
    @classmethod
    def create(cls, config: ITSRunConfig, load_init: bool = True) -> ITSRun:
        """A fresh run; ``load_init=False`` when a checkpoint overwrites the weights."""
        setup = config.training
        p = setup.problem
        # Opened before any model is built: a bad set fails before any training.
        stored = (
            open_training_instances(p.instances, p.n_tasks, setup.upper.val_size)
            if p.instances
            else None
        )
        upper, lower = build_models(setup, *(init_weights(setup) if load_init else (None, None)))
        # One lower model, trained by the lower layer and routing for the upper one.
        return cls(
            config,
            UpperLayer(setup, upper, lower, instances=stored),
            LowerLayer(setup, lower, upper, instances=stored),
            instances=stored,
        )

    @property
    def upper(self) -> UpperPolicy:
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

    # -- the steps (pipeline.its.runner.Backend) ------------------------------
    def pretrain_lower(self, step: Step) -> Metrics:
        return self.lower_layer.pretrain_epoch(step.lower_epoch)

    def train_upper(self, step: Step) -> Metrics:
        return self.upper_layer.train_epoch(step.epoch)

    def generate_lower_data(self, step: Step) -> Metrics:
        """The epoch's shards, planned and rolled exactly as the Ray workers do."""
        t0 = time.perf_counter()
        stored = self.instances
        specs = shard_plan(self.config, step, stored.count if stored else 0)
        layout, read = self.config.layout, stored.read if stored else None
        self.lower_shards = [
            shard_table(
                rollout_subsets(self.upper, spec, layout, read),
                spec.start,
                self.config.problem.n_uavs,  # V rows per instance (a mission pads to V_max)
            )
            for spec in specs
        ]
        self.lower_layer.use_allocations = True
        dt = time.perf_counter() - t0
        instances = sum(s.count for s in specs)
        return {
            "rollout/planned_shards": float(len(specs)),
            "rollout/instances": float(instances),
            "rollout/subsets": float(sum(t.num_rows for t in self.lower_shards)),
            "rollout/seconds": dt,
            "rollout/instances_per_s": instances / max(dt, 1e-9),
        }

    def train_lower(self, step: Step) -> Metrics:
        """One lower epoch over the step's slice of whole shards, in index order, each
        shuffled within itself (what the Ray lower learner does as shards land)."""
        if not self.lower_shards:
            raise RuntimeError("train_lower step without generated lower data")
        cfg = self.config
        n_slots = cfg.problem.n_tasks if cfg.layout == "nslot" else None
        shards = slice_shards(len(self.lower_shards), step)
        chunks = [
            OnDevice(
                SubproblemDataset(
                    table_to_subproblems(self.lower_shards[k], f"lower data shard {k}"),
                    cfg.layout,
                    n_slots,
                ),
                cfg.device,
            )
            for k in shards
        ]
        metrics = self.lower_layer.train_chunks(chunks)
        metrics["lower/shards"] = float(len(shards))
        metrics["lower/subsets"] = float(sum(len(c) for c in chunks))
        return metrics

    def refresh_baseline(self, step: Step) -> Metrics:
        if step.phase == "imitate":
            return self.upper_layer.adopt_baseline()
        return self.upper_layer.refresh_baseline()

    # -- the imitation phase (imitation_plan: the label datasets) -------------------
    def generate_labels(self, step: Step) -> Metrics:
        run = upper_label_run(self.config, self.label_root)
        return generate(run, lambda r: generate_local(r, progress=None), step, "labels")

    def imitate_upper(self, step: Step) -> Metrics:
        run = upper_label_run(self.config, self.label_root)
        labels = read_upper_labels(run.root, run.dataset_id)
        return self.upper_layer.imitate_epoch(labels, self.config.imitate.settings)

    def _lower_labels(self) -> LabelRun:
        weights = {k: v.detach().cpu() for k, v in self.upper.state_dict().items()}
        return lower_label_run(self.config, self.label_root, weights, self.label_tag)

    def generate_lower_labels(self, step: Step) -> Metrics:
        run = self._lower_labels()
        return generate(run, lambda r: generate_local(r, progress=None), step, "lower_labels")

    def imitate_lower(self, step: Step) -> Metrics:
        run = self._lower_labels()
        teacher = None
        if self.config.imitate.lower_teacher_subsets:  # the upper labels' subsets too
            upper = upper_label_run(self.config, self.label_root)
            generate(upper, lambda r: generate_local(r, progress=None), step, "labels")
            teacher = upper.dataset_id
        labels = read_lower_labels(run.root, run.dataset_id, teacher)
        return self.lower_layer.imitate_epoch(labels, self.config.imitate.settings)

    # -- persistence -------------------------------------------------------------
    def checkpoint_payload(self) -> dict[str, Any]:
        return {
            **solver_payload(self.config, self.upper.state_dict(), self.lower.state_dict()),
            "upper_trainer": self.upper_trainer.state_dict(),
            "lower_trainer": self.lower_trainer.state_dict(),
            "upper_imitation": self.upper_layer.imitation.state_dict(),
            "lower_imitation": self.lower_layer.imitation.state_dict(),
            "cursor": self.cursor,
            "lower_shards": [_table_bytes(table) for table in self.lower_shards],
            "history": self.history,
            "wall_s": self.wall_s,
            "tracking_run_id": self.tracking_run_id,
            "instance_set": self.instance_set,
        }

    @classmethod
    def resume(cls, path: str | Path) -> ITSRun:
        ckpt = load_checkpoint(path)
        if ckpt.get("layer") != "dldrl" or "cursor" not in ckpt:
            raise CheckpointError(f"{path}: not a DL-DRL training checkpoint")
        config = from_dict(ITSRunConfig, ckpt["run_config"], "checkpoint.run_config")
        run = cls.create(config, load_init=False)
        if ckpt.get("lower_data") is not None:
            raise CheckpointError(
                f"{path}: written by an older dldrl its (one in-memory lower dataset, not "
                "shards); finish it with that version, or start the run again"
            )
        run.lower_shards = [_bytes_table(b) for b in ckpt.get("lower_shards", [])]
        run.lower_layer.use_allocations = bool(run.lower_shards)
        run.history = [migrate_row(r) for r in ckpt["history"]]
        run.upper_trainer.load_state_dict(ckpt["upper_trainer"])
        run.lower_trainer.load_state_dict(ckpt["lower_trainer"])
        run.upper_layer.imitation.load_state_dict(ckpt.get("upper_imitation"))
        run.lower_layer.imitation.load_state_dict(ckpt.get("lower_imitation"))
        run.policy.lower.eval()
        run.cursor = int(ckpt["cursor"])
        run.wall_s = float(ckpt["wall_s"])
        run.tracking_run_id = str(ckpt.get("tracking_run_id", ""))
        run.instance_set = dict(ckpt.get("instance_set", {}))
        return run


def load_dldrl_models(
    path: str | Path, device: str = "cpu"
) -> tuple[UpperPolicy, AttentionModel, Layout]:
    """The upper and lower models of a DL-DRL checkpoint, in eval mode (the upper one
    of the kind its config names: the paper's or the V-agnostic one)."""
    ckpt = load_checkpoint(path, device)
    if ckpt.get("layer") != "dldrl":
        raise CheckpointError(
            f"{path}: not a DL-DRL checkpoint (layer={ckpt.get('layer')!r}); "
            "--method am takes lower-layer checkpoints"
        )
    try:
        upper = build_upper(from_dict(UpperModelConfig, ckpt["upper_config"])).to(device)
        lower = AttentionModel(from_dict(LowerModelConfig, ckpt["lower_config"])).to(device)
        upper.load_state_dict(ckpt["upper"])
        lower.load_state_dict(ckpt["lower"])
        layout = ckpt["run_config"]["layout"]
    except (KeyError, RuntimeError, ValueError) as exc:
        msg = " ".join(str(exc).split())[:300]
        raise CheckpointError(f"{path}: DL-DRL checkpoint does not fit its config: {msg}") from None
    return upper.eval(), lower.eval(), layout


def load_paper_models(
    path: str | Path, device: str = "cpu"
) -> tuple[AllocationPolicy, AttentionModel, Layout]:
    """:func:`load_dldrl_models` for the paper's fixed-V upper model only (the
    benchmarks of the paper's settings); a V-agnostic checkpoint is refused."""
    upper, lower, layout = load_dldrl_models(path, device)
    if not isinstance(upper, AllocationPolicy):
        raise CheckpointError(f"{path}: a V-agnostic model; this needs the paper's fixed-V model")
    return upper, lower, layout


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
    checkpoint's history, which is written first and so is the authority. A run on
    a stored instance set records its sha256, and a resume refuses a changed set.
    """
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)  # the curve is written before the checkpoint
    curve = out.with_suffix(".curve.jsonl")
    if resume and out.exists():
        run = ITSRun.resume(out)
        if config is not None:
            run.config = resumed_config(config, run.config, str(out))
        uri = run.config.problem.instances
        run.instance_set = check_same_instance_set(
            run.instance_set, instance_set_record(uri) if uri else {}, str(out)
        )
        if callbacks is None:
            curve.write_text("".join(json.dumps(row) + "\n" for row in run.history))
    else:
        if config is None:
            raise ValueError("a config is needed to start a new ITS run")
        run = ITSRun.create(config)
        uri = config.problem.instances
        run.instance_set = instance_set_record(uri) if uri else {}
        if callbacks is None:
            curve.write_text("")
    check_imitation(run.config)
    run.label_root = run.config.imitate.label_store or str(out.with_suffix(".labels"))
    run.label_tag = out.stem
    steps = list(its_schedule(run.config.its))
    if make_callbacks is not None:  # e.g. MLflow, which needs the run (and its run id)
        callbacks = make_callbacks(run)
    cbs = callbacks or JsonlCallbacks(curve)
    for done, step in enumerate(steps[run.cursor :], start=1):
        metrics = run_step(run, step)
        run.wall_s += metrics[f"time/{step.kind}_s"]
        run.history.append(step_row(step, metrics))
        run.cursor = step.index + 1
        save_checkpoint(out, run.checkpoint_payload())
        cbs.on_step(step, metrics)
        if progress:
            print(progress_line(step, len(steps), metrics), flush=True)
        if max_steps is not None and done >= max_steps:
            break
    return run
