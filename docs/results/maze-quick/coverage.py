"""Where the maze curricula put their contexts: the evidence behind RUN.md's reading of the claims.

Usage: python coverage.py EXPERIMENT_FOLDER [OLD_WB_SPRL_RUN ...] > coverage.md

For every run (seed) of G-SPRL, NP-SPRL and WB-SPRL it reads the curriculum snapshots
(``snapshots/iter_NNNNN.npz``) and ``updates.jsonl`` and prints, as a markdown table:

- the feasible mass: the share of p's mass on goals the sphere can reach (its centre's free
  space [-1, 13]^2 minus the inner block (1, 11)^2; REFERENCE section 3);
- ring coverage: the ring is cut into 8 equal angles around the maze's centre (6, 6); an octant
  counts as covered when it holds at least 2 % of p's mass. The start region [-1, 1]^2 is the
  octant at -135 degrees; covering all 8 means the curriculum reached the far side of the maze;
- the share of updates that kept or recovered the old distribution instead of moving it towards
  mu (WB-SPRL: phase 'recover'; G-SPRL: not accepted);
- the run's final success rate on mu and on the feasible goals (mean of the last 3 evaluations).

Extra arguments are WB-SPRL runs made with the estimator's default kernel bandwidth (1.8 on the
maze), before the spec pinned 0.3: ``~/sprl-experiments/maze-quick-wb-bandwidth1.8/runs/uniform/
wb_sprl/seed*``.
"""

from __future__ import annotations

import csv
import json
import sys
from pathlib import Path

import numpy as np

CENTRE = 6.0


def feasible(x: np.ndarray) -> np.ndarray:
    """True where a goal lies in the sphere centre's free space."""
    in_box = (x[:, 0] >= -1) & (x[:, 0] <= 13) & (x[:, 1] >= -1) & (x[:, 1] <= 13)
    in_block = (x[:, 0] > 1) & (x[:, 0] < 11) & (x[:, 1] > 1) & (x[:, 1] < 11)
    return in_box & ~in_block


def masses(snapshot: Path) -> tuple[float, np.ndarray]:
    """Feasible mass and the mass in each of the 8 ring octants."""
    d = np.load(snapshot, allow_pickle=False)
    x = d["particles"]
    w = d["weights"] if "weights" in d.files else np.ones(len(x))
    w = w / w.sum()
    m = feasible(x)
    angle = np.degrees(np.arctan2(x[m, 1] - CENTRE, x[m, 0] - CENTRE))
    octants = np.histogram(angle, bins=8, range=(-180, 180), weights=w[m])[0]
    return float(w[m].sum()), octants


def held_share(updates: Path) -> float | None:
    """Share of updates that did not move p towards mu (recover / rejected)."""
    rows = [json.loads(line) for line in updates.read_text().splitlines() if line.strip()]
    if not rows:
        return None
    if "phase" in rows[0] and "beta" in rows[0]:  # WB-SPRL
        held = [r.get("phase") == "recover" for r in rows]
    elif "accepted" in rows[0]:  # G-SPRL
        held = [not r.get("accepted", True) for r in rows]
    else:
        return None
    return float(np.mean(held))


def final(metrics: Path, column: str, last: int = 3) -> float:
    with metrics.open() as f:
        values = [float(r[column]) for r in csv.DictReader(f) if r.get(column)]
    return float(np.mean(values[-last:]))


def row(name: str, run: Path) -> str:
    snaps = sorted((run / "snapshots").glob("iter_*.npz"))
    by_iter = {int(s.stem.split("_")[1]): s for s in snaps}
    marks = [it for it in (100, 200, 300, 400) if it in by_iter]
    fm = [f"{masses(by_iter[it])[0]:.2f}" for it in marks]
    cover = int((masses(snaps[-1])[1] >= 0.02).sum())
    held = held_share(run / "updates.jsonl")
    u = final(run / "metrics.csv", "eval_success_rate")
    f = final(run / "metrics.csv", "eval_feasible_success_rate")
    held_s = "–" if held is None else f"{held:.2f}"
    return (
        f"| {name} | {' / '.join(fm)} | {cover} of 8 (iteration {int(snaps[-1].stem[5:])}) "
        f"| {held_s} | {u:.2f} | {f:.2f} |"
    )


def main(exp: Path, old_wb: list[Path]) -> None:
    print(
        "| run | feasible mass at iterations 100 / 200 / 300 / 400 | ring octants covered "
        "| updates that held p | final success, mu | final success, feasible |"
    )
    print("|---|---|---|---|---|---|")
    for curriculum in ("g_sprl", "np_sprl", "wb_sprl"):
        for run in sorted((exp / "runs" / "uniform" / curriculum).glob("seed*")):
            print(row(f"{curriculum} {run.name}", run))
    for run in old_wb:
        print(row(f"wb_sprl, default bandwidth 1.8, {run.name}", run))


if __name__ == "__main__":
    main(Path(sys.argv[1]), [Path(a) for a in sys.argv[2:]])
