"""``dldrl demo`` (the README's ``make run``): the whole pipeline, small, on this machine.

1. ``pipeline/run_its.py`` trains U4-N20 under ITS (``configs/its_u4_n20_tiny.toml``)
   on a local Ray: the coordinator actor, a rollout worker writing Parquet shards,
   one learner per layer. The shard store is ``runs/demo/store``; the MLflow run
   and the registered model ``dldrl-u4-n20@champion`` go to the project's MLflow
   store (``~/.dldrl/mlflow.db`` unless ``MLFLOW_TRACKING_URI`` says otherwise).
2. Fresh test instances are solved by the registered model (greedy and sampling),
   by K-means+VND and by OR-Tools, and every solution goes through the checker.
3. A table of checked objectives and times per instance closes the run.

A second ``make run`` resumes (or reuses) the same run instead of starting over.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from models.problem.checker import check_all
from models.problem.io import load_instances, load_solutions
from pipeline import run_its
from pipeline.cli.argtypes import int_at_least
from pipeline.cli.main import main as dldrl

ROOT = Path(__file__).resolve().parents[2]
OUT = ROOT / "runs" / "demo"
CONFIG = ROOT / "configs" / "its_u4_n20_tiny.toml"
RUN_ID = "demo"


def _methods(model: str, tracking: str) -> list[tuple[str, list[str]]]:
    reg = ["--model", model, "--tracking-uri", tracking]
    return [
        ("DL-DRL greedy", ["--method", "dl-drl", *reg]),
        ("DL-DRL sampling(128)", ["--method", "dl-drl", *reg, "--decode", "sampling"]),
        ("K-means+VND", ["--method", "kmeans-vnd"]),
        ("OR-Tools", ["--method", "ortools"]),
    ]


def add_parser(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = subparsers.add_parser(
        "demo",
        help="train U4-N20 on a local Ray, then solve, check and tabulate (make run)",
        description=(__doc__ or "").split("\n")[0],
    )
    p.add_argument("--out", type=Path, default=OUT, help="where the run and its files go")
    p.add_argument("--count", type=int_at_least(1), default=20, help="test instances")
    p.add_argument("--tracking-uri", help="MLflow store (default: the project's)")


def run(args: argparse.Namespace) -> int:
    return demo(args.out, CONFIG, args.count, args.tracking_uri)


def demo(
    out: Path = OUT, config: Path = CONFIG, count: int = 20, tracking_uri: str | None = None
) -> int:
    """Train, solve, check and tabulate under ``out``; 0 or the first failing status."""
    from pipeline.tracking.mlflow_run import default_tracking_uri

    out = out.resolve()
    out.mkdir(parents=True, exist_ok=True)
    tracking = tracking_uri or default_tracking_uri()
    store = out / "store"
    started = (store / "runs" / RUN_ID / "progress.json").exists()
    argv = ["--store", str(store), "--tracking-uri", tracking]
    argv += ["--resume", RUN_ID] if started else ["--config", str(config), "--run-id", RUN_ID]
    print(f"$ python pipeline/run_its.py {' '.join(argv)}", flush=True)
    rc = run_its.main(argv)
    if rc != 0:
        return rc
    from models.configs import load_config
    from pipeline.config import ITSRunConfig

    cfg = load_config(config, ITSRunConfig)
    p = cfg.problem
    name = cfg.pipeline.model_name or f"dldrl-u{p.n_uavs}-n{p.n_tasks}"
    instances = out / f"u{p.n_uavs}-n{p.n_tasks}-test.json"
    gen = ["generate", "--tasks", str(p.n_tasks), "--uavs", str(p.n_uavs), "--count"]
    gen += [str(count), "--seed", "1234", "--out", str(instances)]
    print(f"$ dldrl {' '.join(gen)}", flush=True)
    if (rc := dldrl(gen)) != 0:
        return rc
    rows: list[tuple[str, float, float]] = []
    for label, method in _methods(f"models:/{name}@champion", tracking):
        sols = out / f"solutions-{label.split()[0].lower()}-{len(rows)}.json"
        cmd = ["solve", str(instances), *method, "--out", str(sols)]
        print(f"$ dldrl {' '.join(cmd)}", flush=True)
        if (rc := dldrl(cmd)) != 0:
            return rc
        insts, solutions = load_instances(instances), load_solutions(sols)
        checked = check_all(insts, solutions)
        bad = [c for c in checked if not c.feasible]
        if bad:
            print(f"checker rejected {label}: {bad[0].errors[0]}", file=sys.stderr)
            return 1
        objective = sum(c.objective for c in checked) / len(checked)
        seconds = sum(s.time_s for s in solutions) / len(solutions)
        rows.append((label, objective, seconds))
    best = max(r[1] for r in rows)
    print(f"\nU{p.n_uavs}-N{p.n_tasks}, {count} instances (seed 1234), checked objectives:")
    print("| method | objective | gap | s/instance |\n|---|---:|---:|---:|")
    for label, objective, seconds in rows:
        print(
            f"| {label} | {objective:.2f} | {100 * (best - objective) / best:.2f}% "
            f"| {seconds:.3f} |"
        )
    return 0


if __name__ == "__main__":
    sys.exit(demo())
