"""Paired per-instance differences between the columns of one ``dldrl evaluate`` run.

Two columns' means hide how noisy their difference is; on the same instances the
per-instance difference has a much smaller spread. This reads the solution files
of a ``dldrl evaluate --out`` folder, recomputes every objective with the checker,
and prints each column's mean difference against one column with its standard
error (a file that solves other instances than the grid's is left out)::

    .venv/bin/python -m benchmarks.paired --solutions docs/results/lower_decode/solutions \\
        --against u4-n200-or-tools --grid 200 4 100 1234
"""

from __future__ import annotations

import argparse
from pathlib import Path

from benchmarks.continuation_split import paired_differences


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--solutions", type=Path, required=True, metavar="DIR")
    ap.add_argument("--against", required=True, metavar="COLUMN", help="a file stem in DIR")
    ap.add_argument(
        "--grid",
        nargs=4,
        type=int,
        required=True,
        metavar=("N", "V", "COUNT", "SEED"),
        help="the grid's instances (dldrl generate --tasks N --uavs V --count COUNT --seed SEED)",
    )
    args = ap.parse_args(argv)
    if not args.solutions.is_dir():
        raise SystemExit(f"--solutions {args.solutions}: not a folder")
    if not (args.solutions / f"{args.against}.jsonl").is_file():
        raise SystemExit(f"--against {args.against}: no {args.against}.jsonl in {args.solutions}")
    print(f"| column | mean difference against {args.against} | standard error |")
    print("|---|---:|---:|")
    for column, mean, se in paired_differences(args.solutions, args.against, *args.grid):
        print(f"| {column} | {mean:+.3f} | {se:.3f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
