"""The ``Learner`` Ray actor: one per layer (or per data-parallel replica of a layer).

A thin shell over :mod:`models.training.layers`. It holds its layer's model,
optimiser and baseline across epochs, reads the lower layer's epoch from the shard
store as the rollout workers write it (training starts on the first finished
shard), and saves its checkpoint into the store when the coordinator asks.

Resources are the coordinator's choice (``num_gpus=1`` on a GPU cluster, CPUs
otherwise); Ray then sets ``CUDA_VISIBLE_DEVICES`` so ``cuda`` is this actor's GPU.
Several replicas of one layer train data-parallel through torch.distributed
(DistributedDataParallel; gloo on CPU, NCCL on GPU), rank 0 owning checkpoints.
"""

from __future__ import annotations

import os
import socket
import time
from collections.abc import Iterator
from typing import Any, Literal

import ray
import torch

from models import allocator
from models.lower.dataset import OnDevice, SubproblemDataset
from models.training.config import TrainingSetup
from models.training.imitation import ImitationSettings
from models.training.layers import LowerLayer, UpperLayer, build_models
from storage.checkpoints import load_checkpoint, save_checkpoint
from storage.datasets import DatasetReader
from storage.instance_source import open_training_instances
from storage.label_store import read_lower_labels, read_upper_labels
from storage.model_files import init_weights
from storage.subset_store import SUBSETS, table_to_subproblems

LayerName = Literal["upper", "lower"]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("", 0))
        return int(s.getsockname()[1])


@ray.remote(max_restarts=0)
class Learner:
    """``setup`` is what the layer trains with; ``run_config`` (the whole run's
    config as a dict) only goes into the checkpoints, for ``dldrl solve`` and resume.
    ``threads`` (0: ``setup.threads``) are torch's intra-op threads in this actor;
    ``shard_timeout_s`` is how long the lower learner waits for a shard."""

    def __init__(
        self,
        layer: LayerName,
        setup: TrainingSetup,
        run_config: dict[str, Any],
        rank: int = 0,
        world: int = 1,
        threads: int = 0,
        shard_timeout_s: float = 900.0,
    ):
        self.layer_name = layer
        self.config = setup
        self.run_config = run_config
        self.shard_timeout_s = shard_timeout_s
        if threads or setup.threads:
            torch.set_num_threads(threads or setup.threads)
        self.rank, self.world = rank, world
        self.layer: UpperLayer | LowerLayer | None = None

    # -- set-up ------------------------------------------------------------------
    def address(self) -> tuple[str, int]:
        """This node's address and a free port: the rendezvous when this is rank 0."""
        return ray.util.get_node_ip_address(), _free_port()  # type: ignore[no-untyped-call]

    def setup(
        self, master: tuple[str, int] | None = None, load_init: bool = True
    ) -> dict[str, Any]:
        """Build the layer; with ``world > 1`` join the process group first (all
        replicas must call this concurrently) and wrap the model in DDP."""
        cfg = self.config
        p = cfg.problem
        # problem.instances is opened here, by URI: the learner reads its own epochs.
        stored = (
            open_training_instances(p.instances, p.n_tasks, cfg.upper.val_size)
            if p.instances
            else None
        )
        upper, lower = build_models(cfg, *(init_weights(cfg) if load_init else (None, None)))
        wrap = None
        if self.world > 1:
            import torch.distributed as dist
            from torch.nn.parallel import DistributedDataParallel

            if master is None:
                raise ValueError("a data-parallel learner needs the rank-0 address")
            if master[0].startswith("127."):
                # gloo would otherwise connect through the host name's outward IP.
                os.environ.setdefault("GLOO_SOCKET_IFNAME", "lo")
            if not dist.is_initialized():
                backend = "nccl" if cfg.device.startswith("cuda") else "gloo"
                dist.init_process_group(
                    backend,
                    init_method=f"tcp://{master[0]}:{master[1]}",
                    rank=self.rank,
                    world_size=self.world,
                )

            def wrap(module: torch.nn.Module) -> torch.nn.Module:
                # The upper policy holds the lower model, which gets no gradient there.
                return DistributedDataParallel(module, find_unused_parameters=True)

        if self.layer_name == "upper":
            self.layer = UpperLayer(cfg, upper, lower, wrap, self.rank, self.world, stored)
        else:
            self.layer = LowerLayer(cfg, lower, upper, wrap, self.rank, self.world, stored)
        return self.placement()

    def placement(self) -> dict[str, Any]:
        """Where this replica runs: for tests of GPU placement on CPU machines."""
        return {
            "layer": self.layer_name,
            "rank": self.rank,
            "pid": os.getpid(),
            "node_id": ray.get_runtime_context().get_node_id(),
            "cuda_visible_devices": os.environ.get("CUDA_VISIBLE_DEVICES", ""),
            "gpu_ids": [str(g) for g in ray.get_gpu_ids()],
            "allocator": allocator.active(),
        }

    def _upper(self) -> UpperLayer:
        if not isinstance(self.layer, UpperLayer):
            raise RuntimeError(f"the {self.layer_name} learner was asked for upper work")
        return self.layer

    def _lower(self) -> LowerLayer:
        if not isinstance(self.layer, LowerLayer):
            raise RuntimeError(f"the {self.layer_name} learner was asked for lower work")
        return self.layer

    # -- checkpoints -----------------------------------------------------------------
    def save(self, path: str) -> str:
        """Write this layer's full training state (rank 0 only) and return ``path``."""
        if self.layer is None:
            raise RuntimeError("learner not set up")
        if self.rank == 0:
            save_checkpoint(
                path,
                {
                    "layer": f"its-{self.layer_name}",
                    "run_config": self.run_config,
                    "state": self.layer.state_dict(),
                },
            )
        return path

    def restore(self, path: str) -> int:
        """Load a checkpoint written by :meth:`save`; returns the trainer's epoch."""
        if self.layer is None:
            raise RuntimeError("learner not set up")
        ckpt = load_checkpoint(path, self.config.device)
        if ckpt.get("layer") != f"its-{self.layer_name}":
            raise ValueError(f"{path}: not a {self.layer_name} learner checkpoint")
        self.layer.load_state_dict(ckpt["state"])
        return self.layer.trainer.epoch

    def weights(self, which: str = "model") -> dict[str, torch.Tensor]:
        """The trained model's state dict, on the CPU (sent by object reference).

        ``which="baseline"``: the upper learner's rollout-baseline policy instead (the
        last upper policy the baseline accepted).
        """
        if self.layer is None:
            raise RuntimeError("learner not set up")
        if which not in ("model", "baseline"):
            raise ValueError(f"weights: which must be 'model' or 'baseline', got {which!r}")
        if which == "baseline":
            model = self._upper().baseline_upper()
        else:
            model = self.layer.upper if self.layer_name == "upper" else self.layer.lower
        return {k: v.detach().cpu() for k, v in model.state_dict().items()}

    # -- upper work -------------------------------------------------------------------
    def train_upper(self, epoch: int) -> dict[str, float]:
        return self._upper().train_epoch(epoch)

    def refresh_baseline(self, lower_state: dict[str, torch.Tensor]) -> dict[str, float]:
        """Take the lower layer's new weights (resolved from their object reference)."""
        layer = self._upper()
        layer.set_lower(lower_state)
        return layer.refresh_baseline()

    def imitate_upper(
        self, store: str, dataset_id: str, settings: ImitationSettings
    ) -> dict[str, float]:
        """One imitation epoch on the instance labels of ``dataset_id`` in ``store``."""
        return self._upper().imitate_epoch(read_upper_labels(store, dataset_id), settings)

    def adopt_baseline(self, lower_state: dict[str, torch.Tensor]) -> dict[str, float]:
        """After imitation: the lower layer's weights, and the pair as the baseline."""
        layer = self._upper()
        layer.set_lower(lower_state)
        return layer.adopt_baseline()

    # -- lower work -------------------------------------------------------------------
    def imitate_lower(
        self,
        store: str,
        dataset_id: str,
        settings: ImitationSettings,
        teacher_dataset: str | None = None,
    ) -> dict[str, float]:
        """One imitation epoch on the subset labels of ``dataset_id`` in ``store`` (and
        on the subsets of ``teacher_dataset``'s own allocations, when given)."""
        labels = read_lower_labels(store, dataset_id, teacher_dataset)
        return self._lower().imitate_epoch(labels, settings)

    def pretrain_lower(self, lower_epoch: int) -> dict[str, float]:
        return self._lower().pretrain_epoch(lower_epoch)

    def set_upper(self, upper_state: dict[str, torch.Tensor]) -> None:
        layer = self._lower()
        layer.set_upper(upper_state)
        layer.use_allocations = True

    def train_lower_shards(
        self, store: str, dataset_id: str, shards: list[int], poll_s: float = 0.2
    ) -> dict[str, float]:
        """One lower epoch over ``shards`` of a dataset, in index order, each read as
        soon as its worker has written it; the returned metrics say how long the
        learner waited for data."""
        waited = [0.0]
        rows = [0]
        stream = self._shard_stream(store, dataset_id, shards, poll_s, waited, rows)
        metrics = self._lower().train_chunks(stream)
        metrics["lower/waited_for_shards_s"] = waited[0]
        metrics["lower/shards"] = float(len(shards))
        metrics["lower/subsets"] = float(rows[0])
        return metrics

    def _shard_stream(
        self,
        store: str,
        dataset_id: str,
        shards: list[int],
        poll_s: float,
        waited: list[float],
        rows: list[int],
    ) -> Iterator[OnDevice]:
        deadline_s = self.shard_timeout_s
        for index in shards:
            t0 = time.perf_counter()
            while True:
                reader = DatasetReader(store, dataset_id, SUBSETS, allow_incomplete=True)
                if any(r.index == index for r in reader.shards):
                    break
                if time.perf_counter() - t0 > deadline_s:
                    raise TimeoutError(
                        f"dataset {dataset_id!r}: shard {index} not written within "
                        f"{deadline_s:.0f} s"
                    )
                time.sleep(poll_s)
            waited[0] += time.perf_counter() - t0
            table = reader.read_shard(index)  # a corrupt shard raises ShardCorruptError
            subs = table_to_subproblems(table, f"{dataset_id}/shard {index}")
            rows[0] += len(subs)
            n_slots = self.config.problem.n_tasks if self.config.layout == "nslot" else None
            data = SubproblemDataset(subs, self.config.layout, n_slots)
            yield OnDevice(data, self.config.device)

    def pid(self) -> int:
        return os.getpid()
