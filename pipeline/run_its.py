"""Train DL-DRL under ITS on a Ray cluster: ``ray job submit -- python pipeline/run_its.py``.

    python pipeline/run_its.py --config configs/its_u4_n20_tiny.toml \
        [--store /abs/store] [--tracking-uri sqlite:////abs/mlflow.db] [--resume RUN]

Flags override the config's ``[pipeline]`` section, which overrides the environment
(``DLDRL_STORE``, ``MLFLOW_TRACKING_URI``); the defaults are ``$DLDRL_HOME/store``
and the project's MLflow store (``~/.dldrl``). Both must be absolute: a Ray job runs
in a temporary copy of the working directory. The script joins the running
cluster (``ray.init(address="auto")``) or, when there is none, starts an embedded
local Ray on 127.0.0.1; then it creates the ITS coordinator actor and waits for
it, printing a line every 30 s. Ctrl-C (or SIGTERM) stops it, keeping every
finished step, and prints how to resume; ``--resume RUN`` continues run RUN from its
progress record in the store (the config comes from the record; ``--config`` may
only raise ``its.epochs``). A run whose ``[pipeline] model_name`` is a shipped
model's name is refused while ``models:/<name>@champion`` is the shipped checkpoint
(``--replace-shipped-champion`` lets it take the alias).
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import socket
import sys
import tempfile
import threading
import time
from collections.abc import Sequence
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

if __package__ in (None, ""):  # run as a script: make the project importable
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
if __name__ == "__main__":  # before torch loads: an allocator is chosen at exec
    from models.allocator import reexec_with_jemalloc

    reexec_with_jemalloc()

from models import allocator
from models.configs import from_dict, load_config
from models.errors import InputError
from pipeline.config import ITSRunConfig, resumed_config


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="run_its.py", description=__doc__.split("\n")[0])
    p.add_argument("--config", type=Path, help="TOML config (configs/its_*.toml)")
    p.add_argument("--store", help="shard store: absolute path or filesystem URI")
    p.add_argument("--tracking-uri", help="MLflow store, sqlite:////abs/path.db")
    p.add_argument("--resume", metavar="RUN", help="continue run RUN from the store")
    p.add_argument("--run-id", help="name of a new run (default: config name + time)")
    p.add_argument("--max-steps", type=int, help="stop after this many steps (resume later)")
    p.add_argument("--address", default="auto", help="Ray address (default: auto)")
    p.add_argument(
        "--replace-shipped-champion",
        action="store_true",
        help="let a run whose [pipeline] model_name is a shipped model's name move "
        "that model's @champion to its own versions (refused by default)",
    )
    return p.parse_args(argv)


def resolve_store(flag: str | None, config: ITSRunConfig) -> str:
    from storage.filesystem import default_store

    store = flag or config.pipeline.store or default_store()
    if "://" not in store and not os.path.isabs(store):
        raise InputError(
            f"store {store!r} must be an absolute path or a URI: a Ray job runs in a "
            "temporary copy of the working directory"
        )
    if "://" in store and not store.startswith("file://"):
        # Checkpoints are written with torch.save to a path; remote stores hold shards only.
        raise InputError(f"store {store!r}: checkpoints need a local or shared filesystem path")
    return store.removeprefix("file://")


def resolve_tracking(flag: str | None, config: ITSRunConfig) -> str:
    from pipeline.tracking.mlflow_run import check_tracking_uri, default_tracking_uri

    uri = flag or config.pipeline.tracking_uri
    return check_tracking_uri(uri) if uri else default_tracking_uri()


def load_run(args: argparse.Namespace, store_flag: str | None) -> tuple[ITSRunConfig, str, str]:
    """The config, store and run id of a new or resumed run. Its ``lower_init`` and
    ``upper_init`` are absolute paths, a ``models:/`` URI resolved in the run's MLflow
    registry (:func:`pipeline.its.inits.located_inits`): the actors may run elsewhere."""
    from pipeline.its.inits import located_inits
    from storage.progress import list_runs, load_progress

    def located(config: ITSRunConfig) -> ITSRunConfig:
        return located_inits(config, resolve_tracking(args.tracking_uri, config))

    if args.resume:
        given = located(load_config(args.config, ITSRunConfig)) if args.config else None
        probe = given or ITSRunConfig()
        store = resolve_store(store_flag, probe)
        found = load_progress(store, args.resume)
        if found is None:
            runs = ", ".join(list_runs(store)) or "none"
            raise InputError(f"--resume {args.resume}: no such run in {store} (runs: {runs})")
        stored = from_dict(ITSRunConfig, found.config, "progress.config")
        if given is not None:
            stored = resumed_config(given, stored, f"--resume {args.resume}")
        return stored, store, args.resume
    if args.config is None:
        raise InputError("--config is needed for a new run (or --resume RUN)")
    config = located(load_config(args.config, ITSRunConfig))
    store = resolve_store(store_flag, config)
    stamp = datetime.now(UTC).strftime("%Y%m%d-%H%M%S")
    run_id = args.run_id or f"{args.config.stem}-{stamp}"
    if load_progress(store, run_id) is not None:
        raise InputError(f"run {run_id!r} already exists in {store}; use --resume {run_id}")
    return config, store, run_id


def check_instance_set(config: ITSRunConfig, store: str, run_id: str) -> dict[str, Any]:
    """Open and fingerprint ``[problem] instances`` before any actor starts (a bad
    URI fails here, naming the key); a resumed run's set must be the one it started
    on. Returns the record the coordinator keeps in the progress record."""
    uri, p = config.problem.instances, config.problem
    if not uri:
        return {}
    from storage.instance_source import (
        check_same_instance_set,
        instance_set_record,
        open_training_instances,
    )
    from storage.progress import load_progress

    open_training_instances(uri, p.n_tasks, config.upper.val_size)
    record = instance_set_record(uri)
    found = load_progress(store, run_id)
    if found is not None:
        check_same_instance_set(found.instance_set, record, f"--resume {run_id}")
    return record


def _already_finished(store: str, run_id: str, config: ITSRunConfig) -> bool:
    """A finished run whose schedule did not grow (``--config`` may raise its.epochs)."""
    from models.training.its_schedule import its_schedule
    from storage.progress import load_progress

    found = load_progress(store, run_id)
    return (
        found is not None
        and found.status == "finished"
        and found.cursor >= len(list(its_schedule(config.its)))
    )


def cluster_file_is_live(temp_root: str | None = None) -> bool:
    """Whether the cluster that ``address="auto"`` would join is listening.

    Ray finds it through ``<temp>/ray/ray_current_cluster``, a file a killed head
    leaves behind; joining its dead address retries for minutes with pages of
    connection warnings, so a stale file counts as no cluster.
    """
    root = temp_root or os.environ.get("RAY_TMPDIR") or tempfile.gettempdir()
    try:
        text = (Path(root) / "ray" / "ray_current_cluster").read_text(encoding="utf-8")
        host, _, port = text.strip().rpartition(":")
        with socket.create_connection((host, int(port)), timeout=1.0):
            return True
    except (OSError, ValueError):
        return False


def connect(address: str) -> None:
    import ray

    if ray.is_initialized():
        return
    if not sys.stdout.isatty():
        # Ray colours the actors' line prefixes even into a log file or a pipe, where
        # the escape codes are noise around every progress line.
        os.environ.setdefault("RAY_COLOR_PREFIX", "0")
    if address == "auto" and not os.environ.get("RAY_ADDRESS") and not cluster_file_is_live():
        address = "local"
    if address != "local":
        try:
            ray.init(address=address, logging_level=logging.WARNING, log_to_driver=True)
            print(f"joined the Ray cluster at {address}", flush=True)
            return
        except ConnectionError:
            print(f"no Ray cluster at {address!r}", flush=True)
    ray.init(
        address="local",  # not a cluster that auto-detection half-found
        include_dashboard=False,
        _node_ip_address="127.0.0.1",
        logging_level=logging.WARNING,
    )
    print("no running Ray cluster: started an embedded local one", flush=True)


def check_resources(config: ITSRunConfig) -> None:
    """Fail fast with a message instead of actors waiting forever for resources."""
    import ray

    pc = config.pipeline
    total = ray.cluster_resources()
    learners = pc.upper_replicas + pc.lower_replicas
    need_cpu = pc.rollout_workers + learners * pc.learner_cpus
    need_gpu = learners * pc.learner_gpus
    have_cpu, have_gpu = total.get("CPU", 0.0), total.get("GPU", 0.0)
    autoscaling = bool(os.environ.get("DLDRL_AUTOSCALING"))
    if not autoscaling and (need_cpu > have_cpu + 1e-9 or need_gpu > have_gpu + 1e-9):
        raise InputError(
            f"the config needs {need_cpu:g} CPUs and {need_gpu:g} GPUs "
            f"({pc.rollout_workers} rollout workers, {learners} learners) but the cluster has "
            f"{have_cpu:g} CPUs and {have_gpu:g} GPUs; lower [pipeline] rollout_workers / "
            "learner_cpus / learner_gpus (set DLDRL_AUTOSCALING=1 on an autoscaling cluster)"
        )


def _stop_on_signal(signum: int, frame: object) -> None:
    raise KeyboardInterrupt


#: How long a stopped run's Ray shutdown may take before the driver leaves anyway.
SHUTDOWN_GRACE_S = 60.0


def _leave_now(*_: object) -> None:
    os._exit(130)


def shutdown_within(seconds: float) -> None:
    """Shut Ray down after a stop; if that stalls (a worker busy mid-step on a loaded
    machine), exit anyway after ``seconds``, because a stop must never hang. A second
    Ctrl-C or SIGTERM during the shutdown exits at once."""
    import ray

    signal.signal(signal.SIGINT, _leave_now)
    signal.signal(signal.SIGTERM, _leave_now)
    timer = threading.Timer(seconds, _leave_now)
    timer.daemon = True
    timer.start()
    try:
        ray.shutdown()
    finally:
        timer.cancel()


def _out_of_memory(run_id: str, store: str, exc: BaseException) -> int:
    """Ray's memory monitor ended the run: say so in two lines, not a traceback."""
    first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
    print(
        f"run_its.py: error: run {run_id} stopped, out of memory: {first}\n"
        f"every finished step is kept in {store}; lower the batch sizes or free memory, "
        f"then resume with: python pipeline/run_its.py --resume {run_id}",
        file=sys.stderr,
        flush=True,
    )
    return 1


def main(argv: Sequence[str] | None = None) -> int:
    from pipeline.its.imitation_plan import check_imitation

    args = parse_args(argv)
    try:
        allocator.choice()  # the actors' DLDRL_ALLOCATOR: refused here, not in an actor
        config, store, run_id = load_run(args, args.store)
        tracking = resolve_tracking(args.tracking_uri, config)
        if _already_finished(store, run_id, config):
            print(f"run {run_id} is already finished in {store}; nothing to do", flush=True)
            return 0
        if config.pipeline.register:
            from pipeline.tracking.run_tracker import model_name
            from pipeline.tracking.shipped_guard import check_champion_is_not_shipped

            check_champion_is_not_shipped(
                tracking, model_name(config), args.replace_shipped_champion
            )
        instance_set = check_instance_set(config, store, run_id)
        check_imitation(config)
        connect(args.address)
        check_resources(config)
    except InputError as exc:
        print(f"run_its.py: error: {exc}", file=sys.stderr)
        return 2
    import ray

    from models.configs import to_dict
    from pipeline.its.coordinator import ITSCoordinator

    print(f"run {run_id}: store {store}, MLflow {tracking}", flush=True)
    coordinator = ITSCoordinator.remote(  # type: ignore[attr-defined]
        to_dict(config), store, run_id, tracking, instance_set
    )
    ref = coordinator.run.remote(args.max_steps)
    # SIGTERM (a scheduler's stop) ends the run like Ctrl-C. This also replaces the
    # handler Ray installs, which dumps a C++ stack trace at the user.
    signal.signal(signal.SIGTERM, _stop_on_signal)
    # SIGINT too, explicitly: a shell starts background jobs with SIGINT ignored, and
    # Python then installs no KeyboardInterrupt handler, so `kill -INT` did nothing.
    signal.signal(signal.SIGINT, _stop_on_signal)
    t0 = time.perf_counter()
    try:
        while True:
            done, _ = ray.wait([ref], timeout=30.0)
            if done:
                break
            elapsed = time.perf_counter() - t0
            print(f"run {run_id}: still training after {elapsed:.0f} s", flush=True)
    except KeyboardInterrupt:
        # The coordinator records each step as it finishes; the one in flight is
        # redone on resume. Ray ends the run's actors when this driver exits.
        print(
            f"run {run_id}: stopped; every finished step is kept in {store}\n"
            f"resume with: python pipeline/run_its.py --resume {run_id}",
            flush=True,
        )
        sys.stderr.flush()
        shutdown_within(SHUTDOWN_GRACE_S)
        return 130
    try:
        summary = ray.get(ref, timeout=60)
    except ray.exceptions.RayTaskError as exc:
        cause = exc.cause if hasattr(exc, "cause") else exc
        if isinstance(cause, InputError):
            print(f"run_its.py: error: {cause}", file=sys.stderr)
            return 2
        if isinstance(cause, ray.exceptions.OutOfMemoryError):
            return _out_of_memory(run_id, store, cause)
        raise
    except ray.exceptions.OutOfMemoryError as exc:
        return _out_of_memory(run_id, store, exc)
    print(
        f"run {run_id}: {summary['status']} at step {summary['cursor']}/{summary['total_steps']} "
        f"in {summary['wall_s']:.1f} s; MLflow run {summary['tracking_run_id']}; "
        f"model {summary['model_path']}; registered {summary['registered'][-1:]}",
        flush=True,
    )
    if summary["status"] != "finished":
        print(f"resume with: python pipeline/run_its.py --resume {run_id}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
