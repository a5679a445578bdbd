"""``dldrl ship``: copy a finished ``pipeline/run_its.py`` run into ``checkpoints/``.

    dldrl ship --store /abs/store --run u6-n80-cpu \\
        --name dldrl-u6-n80 --config-file configs/its_u6_n80_cpu.toml

writes ``<out>/<name>.pt`` (the run's exported solver checkpoint), ``<name>.json``
(config, data seen, wall time, device, final greedy validation objective: what
``dldrl register --shipped`` and ``checkpoints/README.md`` read) and
``<name>.curve.jsonl`` (the progress record's per-step history). Maintainers run it
after a training run; users never need it.
"""

from __future__ import annotations

import argparse
import datetime
import json
import platform
import shutil
from pathlib import Path
from typing import Any

import torch

from models.errors import InputError
from models.training.metrics import migrate_row
from storage.checkpoints import load_checkpoint
from storage.progress import load_progress, run_best_val_path, run_dir, run_model_path

REPO = Path(__file__).resolve().parents[2]
#: Which of a run's exports ``--pick`` ships: the last registered one (``model.pt``,
#: ``@champion``) or the one with the best greedy validation (``@best-val``).
PICKS = ("last", "best-val")


def _relative(path: str) -> str:
    """``path`` relative to the repository when it lies inside it, or the registry
    version it was downloaded from (metadata stays portable)."""
    from pipeline.tracking.registry import cached_model_uri

    uri = cached_model_uri(path)
    if uri is not None:
        return uri
    try:
        return str(Path(path).resolve().relative_to(REPO))
    except ValueError:
        return path


def default_device() -> str:
    if torch.cuda.is_available():
        return f"{torch.cuda.get_device_name(0)}, torch {torch.__version__}"
    return f"{torch.get_num_threads()}-thread {platform.machine()} CPU, torch {torch.__version__}"


def metadata(
    progress: dict[str, Any],
    name: str,
    config_file: str,
    device: str,
    trained_by: str,
    upper_from: str = "model",
) -> dict[str, Any]:
    """The shipped model's metadata, computed from its run's progress record.

    ``upper_from="baseline"``: the model holds the rollout baseline's upper policy
    (registered for a retrained lower layer), not the one in training. Its upper
    policy is then the one of the last accepted upper epoch, and its objective is
    the last refresh's on the baseline's evaluation set: no validation run scored
    that pair.
    """
    config = dict(progress["config"])
    for key in ("lower_init", "upper_init"):
        if config.get(key):
            config[key] = _relative(config[key])
    history = progress["history"]
    upper = [h for h in history if h["kind"] == "train_upper"]
    lower = [h for h in history if h["kind"] in ("train_lower", "pretrain_lower")]
    vals = [h["upper/val_greedy_objective"] for h in upper if "upper/val_greedy_objective" in h]
    problem = config["problem"]
    mission = problem.get("mission")
    kind = (
        f"U{problem['n_uavs']}-N{problem['n_tasks']} instances"
        if mission is None
        else f"missions of N = {problem['n_tasks']}, fleets of {mission['fleet'][0]} to "
        f"{mission['fleet'][1]} UAVs"
    )
    meta = {
        "name": name,
        "checkpoint": f"{name}.pt",
        # A V-agnostic model allocates to any fleet (it trained on mission.fleet).
        "n_uavs": problem["n_uavs"] if mission is None else "any",
        "n_tasks": problem["n_tasks"],
        "config_file": config_file,
        "trained_by": trained_by,
        "device": device,
        "date": datetime.date.today().isoformat(),
        "its_variant": config["its"]["variant"],
        "upper_epochs": len(upper),
        "upper_instances_seen": len(upper) * config["upper"]["epoch_size"],
        "lower_epochs": len(lower),
        # Each lower epoch records what it trained on: an intensive epoch trains on
        # one of E_c slices of V x upper epoch_size subsets, not on epoch_size.
        "lower_subsets_seen": int(
            sum(h.get("lower/subsets", config["lower"]["epoch_size"]) for h in lower)
        ),
        "lower_start": config.get("lower_init") or "random",
        "upper_start": config.get("upper_init") or "random",
        "wall_s": round(float(progress["wall_s"]), 1),
        "final_val_greedy_objective": vals[-1] if vals else None,
        "val_set": f"{config['upper']['val_size']} {kind}, seed {config['val_seed']}",
        "run_id": progress["run_id"],
        "config": config,
    }
    if upper_from == "baseline":
        accepted = [h["epoch"] for h in upper if h.get("upper/baseline_updated", 0.0) >= 1.0]
        refreshes = [h for h in history if "baseline/upper_eval_objective" in h]
        meta["upper_policy"] = (
            f"the rollout baseline's, accepted at upper epoch {accepted[-1]}"
            if accepted
            else "the rollout baseline's: the starting upper policy"
        )
        meta["final_val_greedy_objective"] = None
        meta["final_eval_objective"] = (
            refreshes[-1]["baseline/upper_eval_objective"] if refreshes else None
        )
        meta["eval_set"] = (
            f"{config['upper']['baseline']['eval_size']} instances of the rollout "
            "baseline's evaluation set"
        )
    return meta


def ship(
    store: Path,
    run: str,
    name: str,
    config_file: str,
    out: Path,
    device: str,
    trained_by: str,
    stopped: bool = False,
    pick: str = "last",
) -> dict[str, Any]:
    """Copy run ``run`` into ``out``. ``stopped`` accepts a run that was stopped
    before its schedule ended: its exported model is then its last registered
    version, shipped with that version's history (the metadata says which step).
    ``pick="best-val"`` ships the version with the best greedy validation instead
    (``@best-val``), with its own history."""
    root = str(store.resolve())
    record = load_progress(root, run)  # StorageError is an InputError
    if record is None:
        raise InputError(f"--run {run}: no progress record under {run_dir(root, run)}")
    progress = record.to_json()
    if progress["status"] != "finished" and not stopped:
        raise InputError(
            f"--run {run}: status is {progress['status']!r} at step "
            f"{progress['cursor']}/{progress['total_steps']}; resume it until it finishes "
            "(or pass --stopped to ship it as it stands)"
        )
    if pick not in PICKS:
        raise InputError(f"--pick {pick!r}: choose one of {', '.join(PICKS)}")
    best = pick == "best-val"
    model = Path(run_best_val_path(root, run) if best else run_model_path(root, run))
    if not model.is_file():
        raise InputError(
            f"--run {run}: no best-validation export at {model} (a run registers one "
            "with MLflow tracking and [pipeline] register_best_val = true)"
            if best
            else f"--run {run}: finished but has no exported model at {model}"
        )
    upper_from = "model"
    if progress["status"] != "finished" or best:
        # The exported model of a stopped run is its last registered version, and a
        # best-validation export is the version of its step: ship what that
        # checkpoint holds, with its own history, not the record's.
        ckpt = load_checkpoint(model)
        progress = {**progress, **{k: ckpt[k] for k in ("history", "wall_s", "cursor")}}
        upper_from = ckpt.get("upper_from", "model")
    meta = metadata(progress, name, config_file, device, trained_by, upper_from)
    meta["steps_done"] = f"{progress['cursor']} of {progress['total_steps']}"
    if best:
        meta["picked"] = "the pair with the run's best greedy validation (@best-val)"
    out.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(model, out / f"{name}.pt")
    (out / f"{name}.json").write_text(json.dumps(meta, indent=1) + "\n", encoding="utf-8")
    with (out / f"{name}.curve.jsonl").open("w", encoding="utf-8") as f:
        for row in progress["history"]:
            f.write(json.dumps(migrate_row(row), sort_keys=True) + "\n")
    return meta


def add_parser(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = subparsers.add_parser(
        "ship",
        help="copy a finished ITS run into checkpoints/ as a shipped model (maintainers)",
        description=(__doc__ or "").split("\n")[0],
    )
    p.add_argument("--store", type=Path, required=True, help="the run's store folder")
    p.add_argument("--run", required=True, help="run id (a folder under <store>/runs)")
    p.add_argument("--name", required=True, help="model name, e.g. dldrl-u6-n80")
    p.add_argument("--config-file", required=True, help="config the run was started with")
    p.add_argument("--out", type=Path, default=REPO / "checkpoints")
    p.add_argument("--device", default=default_device(), help="what trained it, in words")
    p.add_argument(
        "--trained-by",
        default="pipeline/run_its.py (embedded local Ray: coordinator, 1 rollout worker, "
        "2 learners)",
    )
    p.add_argument(
        "--stopped",
        action="store_true",
        help="ship a run that was stopped before its schedule ended, as it stands",
    )
    p.add_argument(
        "--pick",
        choices=PICKS,
        default="last",
        help="the last registered version (default) or the best greedy validation",
    )


def run(args: argparse.Namespace) -> int:
    meta = ship(
        args.store, args.run, args.name, args.config_file, args.out, args.device,
        args.trained_by, args.stopped, args.pick,
    )  # fmt: skip
    print(
        f"shipped {args.name}: {meta['upper_epochs']} upper / {meta['lower_epochs']} lower "
        f"epochs, {meta['wall_s']} s, val {meta['final_val_greedy_objective']}"
        + (
            f", baseline eval {meta['final_eval_objective']}"
            if "final_eval_objective" in meta
            else ""
        )
        + f" -> {args.out}"
    )
    return 0
