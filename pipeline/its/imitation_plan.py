"""The imitation phase's label datasets, planned alike by both executors.

The upper labels are the teacher's solutions of ``imitate.instances`` uniform
instances of ``imitate.seed``; their dataset id depends on those settings only
(:func:`~pipeline.labels.teacher.label_dataset_id`), so labels that ``dldrl labels``
wrote into the same store are reused, and a resumed run finds its own. The lower
labels route the subsets of the current upper policy's greedy allocations; their
id is tagged with the run, since the weights differ from run to run.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import torch

from models.errors import InputError
from models.training.its_schedule import Step
from pipeline.config import ITSRunConfig
from pipeline.labels.generate import LabelRun
from pipeline.labels.teacher import InstanceLabelShard, SubsetLabelShard, label_dataset_id
from storage.label_store import INSTANCE_LABELS, SUBSET_LABELS
from storage.manifest import Manifest, load_manifest

Metrics = dict[str, float]


def upper_label_run(config: ITSRunConfig, root: str) -> LabelRun:
    im, p = config.imitate, config.problem
    build = InstanceLabelShard(
        im.teacher,
        im.seed,
        im.instances,
        im.shard_instances,
        p.n_tasks,
        p.n_uavs,
        p.max_distance,
    )
    ds = label_dataset_id("instance-labels", build)
    return LabelRun(root, ds, INSTANCE_LABELS, build.shards, build, im.seed)


def lower_label_run(
    config: ITSRunConfig, root: str, upper_weights: dict[str, torch.Tensor], tag: str
) -> LabelRun:
    im, p = config.imitate, config.problem
    build = SubsetLabelShard(
        im.subset_teacher,
        config.upper_model,
        upper_weights,
        im.seed + 1,  # other instances than the upper labels'
        im.lower_instances,
        im.shard_instances,
        p.n_tasks,
        p.max_distance,
        "greedy",
    )
    # The subsets are the weights' allocations: labels of other weights never match.
    ds = label_dataset_id("subset-labels", build, f"{tag}-{weights_digest(upper_weights)}")
    return LabelRun(root, ds, SUBSET_LABELS, build.shards, build, im.seed + 1)


def weights_digest(weights: dict[str, torch.Tensor]) -> str:
    import hashlib

    h = hashlib.sha256()
    for name in sorted(weights):
        h.update(name.encode())
        h.update(weights[name].detach().cpu().contiguous().numpy().tobytes())
    return h.hexdigest()[:12]


def check_imitation(config: ITSRunConfig) -> None:
    """Refuse, before any work, what the imitation phase cannot do."""
    its = config.its
    if its.imitate_upper_epochs + its.imitate_lower_epochs == 0:
        return
    p = config.problem
    if p.instances or getattr(p, "mission", None) is not None:
        raise InputError(
            "imitate: the imitation phase labels uniform instances of the generator; "
            "it does not support problem.instances or missions yet"
        )
    if its.imitate_upper_epochs and config.upper_model.kind != "paper":
        raise InputError("imitate: upper imitation trains the paper's allocation policy only")


def generate(
    run: LabelRun, write: Callable[[LabelRun], Manifest], step: Step, prefix: str
) -> Metrics:
    """Write ``run``'s missing shards with ``write`` (an executor); the step's metrics."""
    before = load_manifest(run.root, run.dataset_id)
    t0 = time.perf_counter()
    manifest = write(run)
    dt = time.perf_counter() - t0
    reused = before is not None and before.complete
    rows = manifest.total_rows
    out: dict[str, Any] = {
        f"{prefix}/rows": float(rows),
        f"{prefix}/shards": float(len(manifest.shards)),
        f"{prefix}/seconds": dt,
        f"{prefix}/reused": float(reused),
    }
    if not reused:
        out[f"{prefix}/rows_per_s"] = rows / max(dt, 1e-9)
    return out
