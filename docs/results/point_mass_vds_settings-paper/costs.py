"""Per-run cost of each VDS setting, from the runs' own metrics.csv.

Usage: python costs.py EXPERIMENTS_DIR. The runs ran two at a time on 2 cores, so the seconds
are a loaded machine's; the ratios are each run's own (benchmarks/run_cost.py measures the
same settings one run at a time on a quiet machine).
"""

import csv
import sys
from pathlib import Path

import numpy as np
from compare import SETTINGS  # this folder's compare.py: the settings and their labels


def main() -> None:
    root = Path(sys.argv[1])
    print(
        "| VDS settings | runs | learn s / run | curriculum s / run | eval s / run "
        "| sum time_s / sum learn_s | median update / median learn |"
    )
    print("|---|---:|---:|---:|---:|---:|---:|")
    for tag in SETTINGS:
        runs = sorted((root / tag / "runs").glob("*/vds/seed*"))
        if not runs:
            continue
        learn, update, evals, total, ratio = [], [], [], [], []
        for r in runs:
            rows = list(csv.DictReader((r / "metrics.csv").open()))
            lr = np.array([float(x["learn_s"]) for x in rows])
            up = np.array([float(x["update_s"]) for x in rows])
            learn.append(lr.sum())
            update.append(up.sum())
            evals.append(sum(float(x["eval_s"] or 0) for x in rows))
            total.append(sum(float(x["time_s"]) for x in rows))
            ratio.append(np.median(up[up > 0]) / np.median(lr))
        print(
            f"| {tag} | {len(runs)} | {np.mean(learn):.1f} | {np.mean(update):.1f} "
            f"| {np.mean(evals):.1f} | {np.sum(total) / np.sum(learn):.2f} "
            f"| {np.median(ratio):.2f} |"
        )


if __name__ == "__main__":
    main()
