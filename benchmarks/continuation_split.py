"""Where a continuation's CPU time goes: alternate ITS epochs against upper epochs alone.

Two ``pipeline/run_its.py`` runs start from the same shipped model; one trains
both layers (every epoch alternate), the other only the upper layer (the
schedule's ``independent`` variant: the lower layer stays the start's). This reads
their progress records from the run store and reports their greedy validation
curves against a *normalised* time axis: each step counts the median time of its
kind in a reference run (``--reference``, a run of the same shapes measured with
nothing else on the machine). On a VM whose speed changes from hour to hour (CPU
steal) the runs' own wall times would compare the host's load, not the schedules.
The measured wall times are reported as well::

    .venv/bin/python -m benchmarks.continuation_split \\
        --runs u4-n80-c3:40 u4-n80-c3u:37 --labels "alternate" "upper only" \\
        --reference u4-n80-c2 --out docs/results/continuation_split \\
        --solutions docs/results/n80_continued3/solutions \\
        --against u4-n80-dl-drl-u4-n80-continued-twice-the-start-sampling

It writes ``curves.png`` and ``curves.csv`` (one row per upper epoch and run) and
prints a Markdown table. ``RUN:STEPS`` compares a run's first STEPS steps only. Test-set
figures come from ``dldrl evaluate``; ``--solutions`` adds, for its per-instance
solutions, each column's mean paired difference against one column and its standard
error (objectives recomputed by the checker).
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import statistics
from pathlib import Path

from benchmarks.run_curves import curve, plot_validation, pooled_medians
from models.problem.checker import check_all
from models.problem.generate import generate_instances
from models.problem.instance import Instance
from models.problem.io import load_solutions
from storage.filesystem import default_store
from storage.progress import RunProgress, load_progress

TITLE = "A continuation's CPU time: both layers or the upper layer alone"


def load(store: str, spec: str) -> RunProgress:
    """The run ``RUN``, or with ``RUN:STEPS`` its first STEPS steps only (a run that
    was trained on after the comparison)."""
    run, _, steps = spec.partition(":")
    progress = load_progress(store, run)
    if progress is None:
        raise SystemExit(f"no run {run!r} in the store {store}")
    if not steps:
        return progress
    if not steps.isdigit() or not 0 < int(steps) <= len(progress.history):
        raise SystemExit(f"{spec}: STEPS must be 1..{len(progress.history)}, got {steps!r}")
    return dataclasses.replace(progress, history=progress.history[: int(steps)])


def summary(label: str, progress: RunProgress, medians: dict[str, float]) -> dict[str, object]:
    measured, normalised = curve(progress), curve(progress, medians)
    values = [p[2] for p in measured]
    kinds = [str(r["kind"]) for r in progress.history]
    tail = values[-min(5, len(values)) :]
    return {
        "arm": label,
        "run": progress.run_id,
        "upper_epochs": kinds.count("train_upper"),
        "lower_epochs": kinds.count("train_lower"),
        "wall_s": round(measured[-1][1], 1),
        "normalised_s": round(normalised[-1][1], 1),
        "first_val": values[0],
        "best_val": max(values),
        "best_epoch": measured[values.index(max(values))][0],
        "mean_last_5_val": round(statistics.fmean(tail), 3),
    }


def checked_objectives(path: Path, instances: list[Instance]) -> list[float] | None:
    """Per-instance objectives of a solution file, recomputed by the checker, in the
    order of ``instances``; None when the file does not solve exactly those instances
    (a column run on a subset, as PyVRP on the first 100)."""
    by_name = {s.name: s for s in load_solutions(path)}
    if set(by_name) != {i.name for i in instances}:
        return None
    results = check_all(instances, [by_name[i.name] for i in instances])
    bad = [r for r in results if not r.feasible]
    if bad:
        raise SystemExit(f"{path}: {len(bad)} solutions fail the checker: {bad[0].errors}")
    return [r.objective for r in results]


def paired_differences(
    solutions: Path, against: str, n_tasks: int, n_uavs: int, count: int, seed: int
) -> list[tuple[str, float, float]]:
    """(column, mean difference, its standard error) of every solution file of a
    ``dldrl evaluate --out`` folder against the file ``against``, instance by instance:
    the noise of a difference between two columns, which their means do not show.
    Files that solve other instances than the grid's are left out."""
    instances = generate_instances(n_tasks, n_uavs, count, seed)
    base = checked_objectives(solutions / f"{against}.jsonl", instances)
    if base is None:
        raise SystemExit(f"{against}: does not solve the grid's {count} instances")
    out = []
    for path in sorted(solutions.glob("*.jsonl")):
        values = None if path.stem == against else checked_objectives(path, instances)
        if values is None:
            continue
        diff = [a - b for a, b in zip(values, base, strict=True)]
        out.append((path.stem, statistics.fmean(diff), statistics.stdev(diff) / len(diff) ** 0.5))
    return out


def write_curves(
    runs: dict[str, RunProgress], medians: dict[str, float], out: Path, title: str
) -> None:
    """``curves.csv`` (one row per upper epoch and run) and ``curves.png``."""
    with (out / "curves.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["arm", "upper_epoch", "wall_s", "normalised_s", "val_greedy_objective"])
        for label, progress in runs.items():
            measured, normalised = curve(progress), curve(progress, medians)
            for (epoch, wall, val), (_, norm, _) in zip(measured, normalised, strict=True):
                w.writerow([label, epoch, round(wall, 1), round(norm, 1), val])
    plot_validation(
        runs,
        medians,
        out / "curves.png",
        title,
        "reference median per step kind",
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--runs", nargs="+", required=True, metavar="RUN[:STEPS]")
    ap.add_argument("--labels", nargs="+", metavar="LABEL", help="one per run (default: run ids)")
    ap.add_argument("--reference", required=True, metavar="RUN", help="run giving step medians")
    ap.add_argument("--store", default=default_store())
    ap.add_argument("--title", default=TITLE, help="the figure's title")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument(
        "--solutions",
        type=Path,
        metavar="DIR",
        help="a `dldrl evaluate --out` folder's solutions/: paired differences per instance",
    )
    ap.add_argument("--against", metavar="COLUMN", help="with --solutions: the column to subtract")
    ap.add_argument(
        "--grid",
        nargs=4,
        type=int,
        default=(80, 4, 500, 1234),
        metavar=("N", "V", "COUNT", "SEED"),
        help="with --solutions: the grid's instances (default 80 4 500 1234)",
    )
    args = ap.parse_args()
    if (args.solutions is None) != (args.against is None):
        raise SystemExit("give --solutions and --against together")
    labels = args.labels or args.runs
    if len(labels) != len(args.runs):
        raise SystemExit("give one --labels entry per --runs entry")
    medians = pooled_medians({args.reference: load(args.store, args.reference)})
    runs = {label: load(args.store, run) for label, run in zip(labels, args.runs, strict=True)}
    missing = {str(r["kind"]) for p in runs.values() for r in p.history} - set(medians)
    if missing:
        raise SystemExit(f"the reference run has no step of kind {sorted(missing)}")
    args.out.mkdir(parents=True, exist_ok=True)
    rows = [summary(label, p, medians) for label, p in runs.items()]
    write_curves(runs, medians, args.out, args.title)
    print("reference medians (s): " + ", ".join(f"{k} {v:.1f}" for k, v in medians.items()))
    print(
        "| arm | upper epochs | lower epochs | normalised time | measured wall time "
        "| first val. | best val. (epoch) | mean of the last 5 |"
    )
    print("|---|---:|---:|---:|---:|---:|---:|---:|")
    for r in rows:
        print(
            f"| {r['arm']} | {r['upper_epochs']} | {r['lower_epochs']} "
            f"| {float(str(r['normalised_s'])) / 60:.1f} min "
            f"| {float(str(r['wall_s'])) / 60:.1f} min | {r['first_val']:.2f} "
            f"| {r['best_val']:.2f} ({r['best_epoch']}) | {r['mean_last_5_val']:.2f} |"
        )
    if args.solutions is not None:
        print(f"\npaired differences against {args.against} (mean, standard error):")
        for column, mean, se in paired_differences(args.solutions, args.against, *args.grid):
            print(f"| {column} | {mean:+.3f} | {se:.3f} |")


if __name__ == "__main__":
    main()
