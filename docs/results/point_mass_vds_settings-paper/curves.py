"""Learning curves of the VDS settings on both targets: mean ± standard error over seeds of
the evaluation's discounted return (50 target episodes every 5 iterations)."""

import csv
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from compare import SETTINGS  # this folder's compare.py: the settings and their labels

ROOT = Path(sys.argv[1])
OUT = Path(sys.argv[2])
fig, axes = plt.subplots(1, 2, figsize=(9, 3.4), sharey=True)
COLUMNS = [("mu1", "eval_discounted_return"), ("mu2", "eval_mu2_discounted_return")]
for ax, (target, col) in zip(axes, COLUMNS, strict=True):
    for tag, label in SETTINGS.items():
        runs = sorted((ROOT / tag / "runs").glob("*/vds/seed*"))
        curves = []
        for r in runs:
            rows = [x for x in csv.DictReader((r / "metrics.csv").open()) if x[col]]
            curves.append([(int(x["iteration"]), float(x[col])) for x in rows])
        if not curves or len({len(c) for c in curves}) != 1:
            continue
        it = np.array([i for i, _ in curves[0]])
        y = np.array([[v for _, v in c] for c in curves])
        m, s = y.mean(0), y.std(0, ddof=1) / np.sqrt(len(y))
        ax.plot(it, m, label=f"{label} ({len(y)} seeds)")
        ax.fill_between(it, m - s, m + s, alpha=0.2)
    ax.set_title(f"point-mass, target {target}")
    ax.set_xlabel("iteration (4096 steps)")
    ax.grid(alpha=0.3)
axes[0].set_ylabel("discounted return on the target")
axes[1].legend(fontsize=7, loc="lower right")
fig.tight_layout()
fig.savefig(OUT, dpi=90)
print(OUT)
