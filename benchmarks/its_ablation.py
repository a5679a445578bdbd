"""The ITS ablation (paper Sec. V-D, Fig. 5) through ``pipeline/run_its.py``.

Runs ``configs/its_u4_n80_ablation.toml`` once per strategy, equal epochs each:

* ``its``: pre-training, intensive and alternate training (the paper's ITS);
* ``no-pretrain``: "ITS/pre-training";
* ``no-intensive``: "ITS/intensive";
* ``no-pretrain-no-intensive``: "ITS/pre-training&intensive".

Each is one ``run_its.py`` job (run id ``ablation-<variant>-s<seed>``) in the
project's store; a run that is finished is skipped and one that stopped half way
is resumed, so the command can be repeated until all four are done. Then every
exported model solves the same 200 seed-1234 U4-N80 instances (greedy, checked
by the project's checker), and the curves, a CSV summary and a Markdown table
are written::

    .venv/bin/python -m benchmarks.its_ablation            # run and report
    .venv/bin/python -m benchmarks.its_ablation --report   # report only
    .venv/bin/python -m benchmarks.its_ablation --compare RUN_A RUN_B  # same rows?

Wall time on the curves is the sum of the steps' own times from each run's
progress record (lower-data generation runs inside the rollout workers and
shows up in the lower steps that wait for it). Because this VM's speed drifts
between runs, a second time axis counts each step at the median time of its kind
over all four runs: then the strategies differ in time only by which steps they
run. Run it with nothing else on the machine.
"""

from __future__ import annotations

import argparse
import csv
import statistics
import subprocess
import sys
import tempfile
import tomllib
from pathlib import Path
from typing import Any

from benchmarks.run_curves import curve, plot_validation, pooled_medians, step_seconds
from models.problem.checker import check_all
from models.problem.generate import generate_instances
from models.training.its_schedule import VARIANTS
from models.training.metrics import migrate_row
from pipeline.solvers import SolveOptions, solve
from storage.filesystem import default_store
from storage.progress import RunProgress, load_progress, run_model_path

ROOT = Path(__file__).resolve().parent.parent
CONFIG = ROOT / "configs" / "its_u4_n80_ablation.toml"
STRATEGIES = {
    "its": "ITS",
    "no-pretrain": "ITS/pre-training",
    "no-intensive": "ITS/intensive",
    "no-pretrain-no-intensive": "ITS/pre-training&intensive",
}
assert set(STRATEGIES) <= set(VARIANTS)
TEST_SEED, TEST_COUNT = 1234, 200


def variant_config(variant: str, out_dir: Path) -> Path:
    """The base config with ``[its] variant`` set; every other line unchanged."""
    text = CONFIG.read_text()
    line = 'variant = "its"'
    if text.count(line) != 1:
        raise SystemExit(f"{CONFIG}: expected exactly one line {line!r}")
    path = out_dir / f"ablation_{variant}.toml"
    path.write_text(text.replace(line, f'variant = "{variant}"'))
    return path


def run_id(variant: str, seed: int) -> str:
    return f"ablation-{variant}-s{seed}"


def run_variant(variant: str, seed: int, store: str, work: Path) -> RunProgress:
    rid = run_id(variant, seed)
    found = load_progress(store, rid)
    if found is not None and found.status == "finished":
        print(f"{rid}: finished before, skipped", flush=True)
        return found
    script = str(ROOT / "pipeline" / "run_its.py")
    if found is None:
        cmd = [sys.executable, script, "--config", str(variant_config(variant, work))]
        cmd += ["--run-id", rid, "--store", store]
    else:
        print(f"{rid}: resuming at step {found.cursor}/{found.total_steps}", flush=True)
        cmd = [sys.executable, script, "--resume", rid, "--store", store]
    subprocess.run(cmd, check=True, cwd=ROOT)
    done = load_progress(store, rid)
    if done is None or done.status != "finished":
        raise SystemExit(f"{rid}: run_its.py returned but the run is not finished")
    return done


def test_objective(model: str, seed: int) -> float:
    """Mean greedy objective of ``model`` on the fixed test set, every solution checked."""
    instances = generate_instances(80, 4, TEST_COUNT, TEST_SEED)
    solutions = solve(instances, SolveOptions(method="dl-drl", model=model, seed=seed))
    bad = [r for r in check_all(instances, solutions) if not r.feasible]
    if bad:
        raise SystemExit(f"{model}: {len(bad)} solutions fail the checker: {bad[0].errors}")
    return sum(s.objective for s in solutions) / len(solutions)


def report(runs: dict[str, RunProgress], store: str, out: Path, seed: int) -> list[dict[str, Any]]:
    medians = pooled_medians(runs)
    rows: list[dict[str, Any]] = []
    for variant, progress in runs.items():
        points = curve(progress)
        kinds = [str(r["kind"]) for r in progress.history]
        rows.append(
            {
                "strategy": STRATEGIES[variant],
                "variant": variant,
                "upper_epochs": points[-1][0],
                "steps": progress.total_steps,
                "generate_steps": kinds.count("generate_lower_data"),
                "lower_epochs": kinds.count("train_lower") + kinds.count("pretrain_lower"),
                "wall_s": round(points[-1][1], 1),
                "normalised_s": round(curve(progress, medians)[-1][1], 1),
                "median_train_upper_s": round(
                    statistics.median(
                        step_seconds(r) for r in progress.history if r["kind"] == "train_upper"
                    ),
                    2,
                ),
                "final_val_objective": points[-1][2],
                "best_val_objective": max(p[2] for p in points),
                "test_greedy_objective": round(
                    test_objective(run_model_path(store, progress.run_id), seed), 3
                ),
            }
        )
    out.mkdir(parents=True, exist_ok=True)
    with (out / "its_ablation.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    plot_validation(
        {STRATEGIES[v]: p for v, p in runs.items()},
        medians,
        out / "its_ablation.png",
        "ITS ablation, U4-N80 from scratch (cf. paper Fig. 5)",
        "pooled median per step kind",
    )
    print(
        "| strategy | steps | datasets generated | lower epochs | wall time | normalised "
        "time | final val. | best val. | test, greedy |"
    )
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|")
    for r in rows:
        print(
            f"| {r['strategy']} | {r['steps']} | {r['generate_steps']} | {r['lower_epochs']} "
            f"| {float(r['wall_s']) / 60:.1f} min | {float(r['normalised_s']) / 60:.1f} min "
            f"| {r['final_val_objective']:.2f} | {r['best_val_objective']:.2f} "
            f"| {r['test_greedy_objective']:.2f} |"
        )
    return rows


def same_rows(a: RunProgress, b: RunProgress) -> tuple[int, int]:
    """(rows that agree, rows compared) over the steps both runs have done, on
    every metric but times and rates (which measure the machine, not the run)."""

    def values(row: dict[str, Any]) -> dict[str, Any]:
        # Older runs logged costs: compare in the current vocabulary.
        return {
            k: v
            for k, v in migrate_row(row).items()
            if not (k.startswith("time/") or "per_s" in k or "waited" in k or "seconds" in k)
        }

    pairs = list(zip(a.history, b.history, strict=False))
    return sum(values(x) == values(y) for x, y in pairs), len(pairs)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--report", action="store_true", help="only report finished runs")
    ap.add_argument("--variants", nargs="+", choices=list(STRATEGIES), default=list(STRATEGIES))
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "results")
    ap.add_argument(
        "--compare",
        nargs=2,
        metavar="RUN",
        help="only say how many history rows two runs in the store share exactly",
    )
    args = ap.parse_args()
    store = default_store()
    if args.compare:
        a, b = (load_progress(store, r) for r in args.compare)
        if a is None or b is None:
            raise SystemExit(f"no such run in {store}: {args.compare}")
        same, total = same_rows(a, b)
        print(f"{same} of {total} history rows agree exactly (times and rates left out)")
        return
    seed = int(tomllib.loads(CONFIG.read_text())["seed"])
    runs: dict[str, RunProgress] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for variant in args.variants:
            if args.report:
                found = load_progress(store, run_id(variant, seed))
                if found is None or found.status != "finished":
                    raise SystemExit(f"{run_id(variant, seed)} is not finished in {store}")
                runs[variant] = found
            else:
                runs[variant] = run_variant(variant, seed, store, Path(tmp))
    report(runs, store, args.out, seed)


if __name__ == "__main__":
    main()
