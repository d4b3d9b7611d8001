"""VDS at cheaper settings against the paper's, at the paper's point-mass budget (issue 13).

Usage: python compare.py EXPERIMENTS_DIR PAPER_RESULTS_CSV OUT_CSV

EXPERIMENTS_DIR holds one `sprl reproduce` folder per setting (paper, e1, h64x2, e1h64x2),
each reported with `sprl report DIR --write --aggregate iqm`. PAPER_RESULTS_CSV is the
committed point-mass paper profile (docs/results/point_mass-paper/results.csv), whose VDS
rows are 20 separate runs at the paper's settings. Each cheaper setting is compared with both
paper-settings sets by a two-sided Welch t-test from the summary statistics
(scipy.stats.ttest_ind_from_stats; sem * sqrt(n) is the seeds' sample std, ddof 1). Prints a
markdown table and writes the rows to OUT_CSV.
"""

from __future__ import annotations

import csv
import sys
from pathlib import Path

import numpy as np
from scipy import stats

SETTINGS = {
    "paper": "the paper's: n_ep 3, 3 x 128",
    "e1": "n_ep 1, 3 x 128",
    "h64x2": "n_ep 3, 2 x 64",
    "e1h64x2": "n_ep 1, 2 x 64",
}
METRICS = ("eval_discounted_return", "eval_success_rate")


def vds_rows(path: Path) -> dict[str, dict[str, str]]:
    return {r["target"]: r for r in csv.DictReader(path.open()) if r["curriculum"] == "vds"}


def stat(row: dict[str, str], metric: str) -> tuple[float, float, int]:
    n = int(row[f"{metric}_n"])
    return float(row[f"{metric}_mean"]), float(row[f"{metric}_sem"]) * np.sqrt(n), n


def welch_p(a: dict[str, str], b: dict[str, str], metric: str) -> float:
    (ma, sa, na), (mb, sb, nb) = stat(a, metric), stat(b, metric)
    return float(stats.ttest_ind_from_stats(ma, sa, na, mb, sb, nb, equal_var=False).pvalue)


def main() -> None:
    root, paper_csv, out_csv = Path(sys.argv[1]), Path(sys.argv[2]), Path(sys.argv[3])
    committed = vds_rows(paper_csv)
    found = {
        t: vds_rows(root / t / "results.csv")
        for t in SETTINGS
        if (root / t / "results.csv").exists()
    }
    out = []
    print(
        "| target | VDS settings | runs | return | success | IQM [95% CI] "
        "| return: diff, p vs committed | vs same-commit | success: p vs committed |"
    )
    print("|---|---|---|---:|---:|---:|---:|---:|---:|")
    for target in ("mu1", "mu2"):
        sets = [("committed", "the paper's (committed point_mass-paper)", committed[target])]
        sets += [(t, SETTINGS[t], rows[target]) for t, rows in found.items()]
        for tag, label, row in sets:
            ret, ret_sem = (
                float(row["eval_discounted_return_mean"]),
                row["eval_discounted_return_sem"],
            )
            suc, suc_sem = float(row["eval_success_rate_mean"]), row["eval_success_rate_sem"]
            iqm = f"{float(row['eval_discounted_return_iqm']):.2f} "
            iqm += f"[{float(row['iqm_ci_low']):.2f}, {float(row['iqm_ci_high']):.2f}]"
            cells = ["", "", ""]
            record = {"target": target, "settings": label, "seeds": row["seeds"]}
            if tag not in ("committed", "paper"):
                d = ret - float(committed[target]["eval_discounted_return_mean"])
                p_c = welch_p(row, committed[target], METRICS[0])
                cells[0] = f"{d:+.2f}, p = {p_c:.2g}"
                record.update(diff_vs_committed=d, p_vs_committed=p_c)
                if "paper" in found:
                    same = found["paper"][target]
                    p_s = welch_p(row, same, METRICS[0])
                    d_s = ret - float(same["eval_discounted_return_mean"])
                    cells[1] = f"{d_s:+.2f}, p = {p_s:.2g}"
                    record.update(diff_vs_same_commit=d_s, p_vs_same_commit=p_s)
                p_succ = welch_p(row, committed[target], METRICS[1])
                cells[2] = f"p = {p_succ:.2g}"
                record.update(success_p_vs_committed=p_succ)
            runs = f"{row['seeds']} {'separate' if tag == 'committed' else 'shared'}"
            print(
                f"| {target} | {label} | {runs} | {ret:.2f} ± {float(ret_sem):.2f} "
                f"| {suc:.2f} ± {float(suc_sem):.2f} | {iqm} | " + " | ".join(cells) + " |"
            )
            record.update(
                return_mean=ret, return_sem=float(ret_sem), success_mean=suc,
                success_sem=float(suc_sem), iqm=row["eval_discounted_return_iqm"],
                iqm_ci_low=row["iqm_ci_low"], iqm_ci_high=row["iqm_ci_high"],
            )  # fmt: skip
            out.append(record)
    keys = list(dict.fromkeys(k for r in out for k in r))
    with out_csv.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=keys)
        w.writeheader()
        w.writerows(out)


if __name__ == "__main__":
    main()
