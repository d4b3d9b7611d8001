"""Tables, claim checks and plots of an experiment folder written by ``sprl reproduce``.

Per run, the final value of a metric is the mean of its last K evaluations (``evaluation.
final_last`` in the spec). Per target and curriculum: mean +- standard error over seeds.
Claims are checked over seeds with the test the spec names (stated in every output):

* ``welch``: Welch's t-test, ``scipy.stats.ttest_ind(a, b, equal_var=False,
  alternative="greater")``; ``greater`` passes when p < alpha, ``not_greater`` when p >= alpha;
* ``ttest_1samp``: one-sided one-sample t-test of a against ``value`` (p < alpha passes);
* ``mean``: the mean alone against ``value`` (``approx``: within ``tol``).

When both samples have zero variance the t statistic is undefined; the comparison of the
means then decides (p = 0 if the direction holds strictly, else 1).
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from sprlcli.errors import ConfigError
from sprlcli.experiment import EXPERIMENT_FILE, SPEC_COPY, Experiment
from sprlcli.specs import ClaimSpec

TEST_NAMES = {
    "welch": "one-sided Welch t-test (scipy.stats.ttest_ind, equal_var=False)",
    "ttest_1samp": "one-sided one-sample t-test (scipy.stats.ttest_1samp)",
    "mean": "the mean over seeds, no test",
}


# --------------------------------------------------------------------------- pure math


def final_value(rows: list[dict[str, str]], metric: str, last: int) -> float | None:
    """Mean of the last ``last`` evaluations of ``metric`` (None: never evaluated)."""
    vals = []
    for row in rows:
        raw = row.get(metric, "")
        if raw not in ("", None):
            try:
                vals.append(float(raw))
            except ValueError:
                raise ValueError(
                    f"metric {metric} at iteration {row.get('iteration', '?')} is not a number "
                    f"({raw!r})"
                ) from None
    if not vals:
        return None
    return float(np.mean(vals[-last:]))


def mean_sem(values: list[float]) -> tuple[float, float]:
    x = np.asarray([v for v in values if v is not None and math.isfinite(v)], dtype=float)
    if len(x) == 0:
        return float("nan"), float("nan")
    sem = float(np.std(x, ddof=1) / np.sqrt(len(x))) if len(x) > 1 else float("nan")
    return float(np.mean(x)), sem


def iqm(values: np.ndarray) -> float:
    """Interquartile mean: the mean of the middle 50 % (``scipy.stats.trim_mean(x, 0.25)``)."""
    from scipy import stats

    return float(stats.trim_mean(np.asarray(values, dtype=float), 0.25))


def iqm_ci(
    groups: list[list[float]],
    confidence: float = 0.95,
    n_resamples: int = 2000,
    seed: int = 0,
) -> tuple[float, float, float]:
    """IQM over the pooled ``groups`` with a stratified-bootstrap percentile interval.

    Each group is one task (a target) with one final value per seed; a bootstrap sample
    draws seeds with replacement within every group, as rliable's stratified bootstrap does
    (Agarwal et al. 2021). Returns (iqm, low, high); NaNs when there are no values.
    """
    xs = [np.asarray([v for v in g if v is not None and math.isfinite(v)], float) for g in groups]
    xs = [x for x in xs if len(x)]
    if not xs:
        return float("nan"), float("nan"), float("nan")
    point = iqm(np.concatenate(xs))
    rng = np.random.default_rng(seed)
    boots = np.empty(n_resamples)
    for b in range(n_resamples):
        boots[b] = iqm(np.concatenate([x[rng.integers(0, len(x), len(x))] for x in xs]))
    alpha = (1.0 - confidence) / 2
    lo, hi = np.quantile(boots, [alpha, 1.0 - alpha])
    return point, float(lo), float(hi)


def _degenerate_p(holds: bool) -> float:
    return 0.0 if holds else 1.0


def check_claim(claim: ClaimSpec, a: list[float], b: list[float] | None = None) -> dict[str, Any]:
    """Evaluate ``claim`` on final values of curriculum a (and b); a JSON-ready dict.

    ``status`` is 'pass', 'fail' or 'not_checked' (too few seeds for the test).
    """
    from scipy import stats

    a_all = len(a)
    xa = np.asarray([v for v in a if v is not None and math.isfinite(v)], dtype=float)
    xb = np.asarray([v for v in (b or []) if v is not None and math.isfinite(v)], dtype=float)
    out: dict[str, Any] = {
        "id": claim.id,
        "text": claim.text,
        "kind": claim.kind,
        "a": claim.a,
        "b": claim.b,
        "value": claim.value,
        "tol": claim.tol,
        "test": claim.test,
        "test_description": TEST_NAMES[claim.test or "mean"],
        "alpha": claim.alpha,
        "n_a": int(len(xa)),
        "n_b": int(len(xb)) if b is not None else None,
        "mean_a": float(np.mean(xa)) if len(xa) else None,
        "mean_b": float(np.mean(xb)) if len(xb) else None,
        "statistic": None,
        "p_value": None,
        "status": "not_checked",
        "reason": "",
    }
    if a_all and not len(xa):
        out.update(status="fail", reason=f"no finite value of the metric for {claim.a}")
        return out
    if claim.kind in ("greater", "not_greater"):
        if len(xa) < 2 or len(xb) < 2:
            out["reason"] = "Welch's t-test needs at least 2 seeds per curriculum"
            return out
        if np.var(xa) == 0 and np.var(xb) == 0:
            t, p = float("nan"), _degenerate_p(float(np.mean(xa)) > float(np.mean(xb)))
        else:
            res = stats.ttest_ind(xa, xb, equal_var=False, alternative="greater")
            t, p = float(res.statistic), float(res.pvalue)
        significant = p < claim.alpha
        passed = significant if claim.kind == "greater" else not significant
        out.update(statistic=None if math.isnan(t) else t, p_value=p)
    elif claim.kind in ("above", "below"):
        alt = "greater" if claim.kind == "above" else "less"
        holds = (
            (
                float(np.mean(xa)) > claim.value
                if claim.kind == "above"
                else float(np.mean(xa)) < claim.value
            )
            if len(xa)
            else False
        )
        if claim.test == "mean":
            if not len(xa):
                out["reason"] = "no runs"
                return out
            passed = holds
        else:
            if len(xa) < 2:
                out["reason"] = "the one-sample t-test needs at least 2 seeds"
                return out
            if np.var(xa) == 0:
                t, p = float("nan"), _degenerate_p(holds)
            else:
                res = stats.ttest_1samp(xa, claim.value, alternative=alt)
                t, p = float(res.statistic), float(res.pvalue)
            passed = p < claim.alpha
            out.update(statistic=None if math.isnan(t) else t, p_value=p)
    else:  # approx
        if not len(xa):
            out["reason"] = "no runs"
            return out
        passed = abs(float(np.mean(xa)) - float(claim.value)) <= float(claim.tol)
    out["status"] = "pass" if passed else "fail"
    return out


AGGREGATES = ("mean", "iqm")


def build_report(exp: Experiment, aggregate: str = "mean") -> dict[str, Any]:
    """Rows (target x curriculum) and claim results of an experiment, JSON-ready.

    ``aggregate="iqm"`` adds the interquartile mean of the main metric with a 95 %
    stratified-bootstrap interval to every row, and one row per curriculum over all targets
    (``iqm_all``).
    """
    spec = exp.spec
    ev = spec.evaluation
    metrics = [ev.metric, *ev.extra_metrics]
    targets = [t.name for t in spec.targets if any(r.target == t.name for r in exp.runs)]
    curricula = [c for c in spec.curricula if any(r.curriculum == c for r in exp.runs)]
    finals: dict[tuple[str, str, str], list[float]] = {}
    rows = []
    for t in targets:
        for c in curricula:
            runs = [r for r in exp.runs if r.target == t and r.curriculum == c]
            if not runs:
                continue
            row: dict[str, Any] = {
                "target": t,
                "curriculum": c,
                "seeds": len(runs),
                "complete": sum(r.complete for r in runs),
            }
            for m in metrics:
                vals = [_run_final(r, m, ev.final_last) for r in runs]
                vals = [v for v in vals if v is not None]
                finals[(t, c, m)] = vals
                mean, sem = mean_sem(vals)
                row[f"{m}_mean"] = _num(mean)
                row[f"{m}_sem"] = _num(sem)
                row[f"{m}_n"] = sum(math.isfinite(v) for v in vals)
            if aggregate == "iqm":
                point, lo, hi = iqm_ci([finals[(t, c, ev.metric)]])
                row.update(
                    {
                        f"{ev.metric}_iqm": _num(point),
                        "iqm_ci_low": _num(lo),
                        "iqm_ci_high": _num(hi),
                    }
                )
            rows.append(row)
    iqm_all = []
    if aggregate == "iqm":
        for c in curricula:
            groups = [finals[(t, c, ev.metric)] for t in targets if (t, c, ev.metric) in finals]
            point, lo, hi = iqm_ci(groups)
            iqm_all.append(
                {
                    "curriculum": c,
                    "targets": len(groups),
                    "iqm": _num(point),
                    "ci_low": _num(lo),
                    "ci_high": _num(hi),
                }
            )
    rank_rows(rows, f"{ev.metric}_mean")
    claims = []
    for claim in spec.claims:
        metric = claim.metric or ev.metric
        for t in claim.targets or [x.name for x in spec.targets]:
            a = _finals_for(exp, finals, t, claim.a, metric, ev.final_last)
            b = _finals_for(exp, finals, t, claim.b, metric, ev.final_last) if claim.b else None
            res = check_claim(claim, a, b)
            res.update(target=t, metric=metric)
            if (
                t not in targets
                or claim.a not in curricula
                or (claim.b and claim.b not in curricula)
            ):
                res.update(
                    status="not_checked", reason="the runs it compares are not in this experiment"
                )
            claims.append(res)
    complete = all(r.complete for r in exp.runs)
    return {
        "experiment": str(exp.path),
        "spec": spec.name,
        "profile": exp.profile,
        "metric": ev.metric,
        "final": f"mean of the last (up to) {ev.final_last} evaluations of each run",
        "runs": len(exp.runs),
        "runs_complete": sum(r.complete for r in exp.runs),
        "complete": complete,
        "claims_enforced": exp.enforce_claims,
        "aggregate": aggregate,
        "rows": rows,
        "iqm_all": iqm_all,
        "claims": claims,
    }


def rank_rows(rows: list[dict[str, Any]], key: str) -> None:
    """Set each row's ``rank`` within its target: 1 for the highest ``key`` (every spec's metric
    is higher-is-better: returns, success rates, the mastered share); ties share a rank (1, 2,
    2, 4); a row without a value gets None."""
    for target in dict.fromkeys(r["target"] for r in rows):
        mine = [r for r in rows if r["target"] == target]
        scored = [r[key] for r in mine if r[key] is not None]
        for r in mine:
            r["rank"] = None if r[key] is None else 1 + sum(v > r[key] for v in scored)


def _ranked(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Rows best first (by ``rank``; unranked last), else in the spec's order."""
    return sorted(rows, key=lambda r: (r.get("rank") is None, r.get("rank") or 0))


def _run_final(run, metric: str, last: int) -> float | None:
    try:
        return final_value(run.rows, metric, last)
    except ValueError as exc:
        raise ConfigError(f"{run.path / 'metrics.csv'}: {exc}.") from None


def _finals_for(exp, finals, target, curriculum, metric, last) -> list[float]:
    if (target, curriculum, metric) in finals:
        return finals[(target, curriculum, metric)]
    runs = [r for r in exp.runs if r.target == target and r.curriculum == curriculum]
    vals = [_run_final(r, metric, last) for r in runs]
    return [v for v in vals if v is not None]


def _num(x: float) -> float | None:
    return None if x is None or not math.isfinite(x) else float(x)


def claims_failed(report: dict[str, Any]) -> list[dict[str, Any]]:
    return [c for c in report["claims"] if c["status"] == "fail"]


# --------------------------------------------------------------------------- rendering


def _fmt(mean: float | None, sem: float | None) -> str:
    if mean is None:
        return "–"
    return f"{mean:.3g} ± {sem:.2g}" if sem is not None else f"{mean:.3g}"


def _fmt_iqm(point: float | None, lo: float | None, hi: float | None) -> str:
    if point is None:
        return "–"
    return f"{point:.3g} [{lo:.3g}, {hi:.3g}]"


def _claim_mark(c: dict[str, Any]) -> str:
    return {"pass": "pass", "fail": "FAIL", "not_checked": "not checked"}[c["status"]]


def _claim_short(c: dict[str, Any]) -> str:
    return {"pass": "✓", "fail": "✗", "not_checked": "?"}[c["status"]]


def _claim_detail(c: dict[str, Any]) -> str:
    p = f"p={c['p_value']:.3g}" if c["p_value"] is not None else ""
    if c["kind"] in ("greater", "not_greater"):
        ma = "–" if c["mean_a"] is None else f"{c['mean_a']:.3g}"
        mb = "–" if c["mean_b"] is None else f"{c['mean_b']:.3g}"
        cmp = f"{c['a']} {ma} vs {c['b']} {mb}"
    else:
        ma = "–" if c["mean_a"] is None else f"{c['mean_a']:.3g}"
        ref = f"{c['value']:g}" + (f" ± {c['tol']:g}" if c["kind"] == "approx" else "")
        cmp = f"{c['a']} {ma} vs {ref}"
    return ", ".join(x for x in (cmp, p, c["reason"]) if x)


def render_tables(report: dict[str, Any], console) -> None:
    from rich.table import Table

    metric = report["metric"]
    extra = [
        k[: -len("_mean")]
        for k in (report["rows"][0] if report["rows"] else {})
        if k.endswith("_mean") and k != f"{metric}_mean"
    ]
    targets = list(dict.fromkeys(r["target"] for r in report["rows"]))
    for t in targets:
        claims = [c for c in report["claims"] if c["target"] == t]
        table = Table(
            title=f"{report['spec']} (profile {report['profile']}) target {t}: final {metric} "
            f"({report['final']}; mean ± standard error over seeds)"
        )
        table.add_column("rank", justify="right")
        table.add_column("curriculum")
        table.add_column(metric, justify="right")
        table.add_column("seeds", justify="right")
        for m in extra:
            table.add_column(m, justify="right")
        iqm_col = report.get("aggregate") == "iqm"
        if iqm_col:
            table.add_column("IQM [95% CI]", justify="right")
        table.add_column("claims")
        for r in _ranked([r for r in report["rows"] if r["target"] == t]):
            mine = [c for c in claims if r["curriculum"] in (c["a"], c["b"])]
            marks = " ".join(f"{c['id']} {_claim_short(c)}" for c in mine)
            n = r[f"{metric}_n"]
            seeds = f"{n}" + (
                f" ({r['complete']}/{r['seeds']} done)" if r["complete"] < r["seeds"] else ""
            )
            table.add_row(
                "–" if r.get("rank") is None else str(r["rank"]),
                r["curriculum"],
                _fmt(r[f"{metric}_mean"], r[f"{metric}_sem"]),
                seeds,
                *[_fmt(r[f"{m}_mean"], r[f"{m}_sem"]) for m in extra],
                *(
                    [_fmt_iqm(r.get(f"{metric}_iqm"), r["iqm_ci_low"], r["iqm_ci_high"])]
                    if iqm_col
                    else []
                ),
                marks,
            )
        console.print(table)
        if claims:
            ct = Table(title=f"paper claims, target {t}")
            for col in ("claim", "result", "test", "detail"):
                ct.add_column(col)
            for c in claims:
                style = {"pass": "green", "fail": "red", "not_checked": "yellow"}[c["status"]]
                test = c["test_description"] + (
                    f", alpha={c['alpha']:g}" if c["test"] != "mean" else ""
                )
                ct.add_row(
                    f"{c['id']}: {c['text']}",
                    f"[{style}]{_claim_mark(c)}[/]",
                    test,
                    _claim_detail(c),
                )
            console.print(ct)
    if report.get("iqm_all"):
        agg = Table(
            title=f"IQM of the final {metric} over all targets (95 % stratified-bootstrap CI)"
        )
        for col in ("curriculum", "targets", "IQM [95% CI]"):
            agg.add_column(col, justify="left" if col == "curriculum" else "right")
        for a in report["iqm_all"]:
            agg.add_row(
                a["curriculum"], str(a["targets"]), _fmt_iqm(a["iqm"], a["ci_low"], a["ci_high"])
            )
        console.print(agg)
    if not report["claims_enforced"]:
        console.print(
            f"claims are shown but not enforced in profile '{report['profile']}' "
            "(its budget is too small for them)."
        )


def render_markdown(report: dict[str, Any]) -> str:
    metric = report["metric"]
    lines = [
        f"## {report['spec']} (profile {report['profile']})",
        "",
        f"Final {metric}: {report['final']}; mean ± standard error over seeds.",
        "",
    ]
    iqm_col = report.get("aggregate") == "iqm"
    extra = [
        k[: -len("_mean")]
        for k in (report["rows"][0] if report["rows"] else {})
        if k.endswith("_mean") and k != f"{metric}_mean"
    ]
    for t in dict.fromkeys(r["target"] for r in report["rows"]):
        head = [metric, "seeds", *extra, *(["IQM [95% CI]"] if iqm_col else []), "rank"]
        lines += [
            f"### target {t}",
            "",
            "| curriculum | " + " | ".join(head) + " |",
            "|---" * (len(head) + 1) + "|",
        ]
        for r in _ranked([r for r in report["rows"] if r["target"] == t]):
            cells = [
                _fmt(r[f"{metric}_mean"], r[f"{metric}_sem"]),
                str(r[f"{metric}_n"]),
                *[_fmt(r[f"{m}_mean"], r[f"{m}_sem"]) for m in extra],
            ]
            if iqm_col:
                cells.append(_fmt_iqm(r.get(f"{metric}_iqm"), r["iqm_ci_low"], r["iqm_ci_high"]))
            cells.append("–" if r.get("rank") is None else str(r["rank"]))
            lines.append(f"| {r['curriculum']} | " + " | ".join(cells) + " |")
        claims = [c for c in report["claims"] if c["target"] == t]
        if claims:
            lines += ["", "| claim | result | test | detail |", "|---|---|---|---|"]
            for c in claims:
                lines.append(
                    f"| {c['id']}: {c['text']} | {_claim_mark(c)} | {c['test_description']}"
                    f"{', alpha=' + format(c['alpha'], 'g') if c['test'] != 'mean' else ''} "
                    f"| {_claim_detail(c)} |"
                )
        lines.append("")
    if report.get("iqm_all"):
        lines += [
            f"### IQM of the final {metric} over all targets (95 % stratified-bootstrap CI)",
            "",
            "| curriculum | targets | IQM [95% CI] |",
            "|---|---|---|",
        ]
        for a in report["iqm_all"]:
            iq = _fmt_iqm(a["iqm"], a["ci_low"], a["ci_high"])
            lines.append(f"| {a['curriculum']} | {a['targets']} | {iq} |")
        lines.append("")
    return "\n".join(lines)


def render_csv(report: dict[str, Any]) -> str:
    buf = io.StringIO()
    rows = report["rows"]
    fields: list[str] = []
    for r in rows:
        fields.extend(k for k in r if k not in fields)
    writer = csv.DictWriter(buf, fieldnames=fields, restval="")
    writer.writeheader()
    writer.writerows(rows)
    return buf.getvalue()


def render_claims_csv(report: dict[str, Any]) -> str:
    buf = io.StringIO()
    cols = [
        "target",
        "id",
        "status",
        "kind",
        "a",
        "b",
        "value",
        "tol",
        "metric",
        "test",
        "alpha",
        "n_a",
        "n_b",
        "mean_a",
        "mean_b",
        "statistic",
        "p_value",
        "reason",
        "text",
    ]
    writer = csv.DictWriter(buf, fieldnames=cols, extrasaction="ignore")
    writer.writeheader()
    writer.writerows(report["claims"])
    return buf.getvalue()


def inputs_digest(exp: Experiment, plots: bool, aggregate: str = "mean") -> str:
    """A digest of everything a report is made from: the experiment and spec files, each run's
    metrics, completion and snapshots (sizes and modification times), the sprl version, the
    aggregate and whether plots are drawn. Equal digests mean the written report is current."""
    from sprlcli import __version__

    def stat(path: Path) -> str:
        try:
            st = path.stat()
        except OSError:
            return f"{path.name}:absent"
        return f"{path.name}:{st.st_size}:{st.st_mtime_ns}"

    h = hashlib.sha256(f"sprl {__version__} plots={plots} aggregate={aggregate}".encode())
    parts = [stat(exp.path / EXPERIMENT_FILE), stat(exp.path / SPEC_COPY)]
    for r in exp.runs:
        parts.append(r.run_id)
        # snapshots/ changes (mtime) whenever an iteration adds a snapshot for the plots.
        parts += [stat(r.path / name) for name in ("metrics.csv", "COMPLETE", "snapshots")]
    h.update("\n".join(parts).encode())
    return h.hexdigest()[:16]


def _stored_digest(path: Path) -> str | None:
    try:
        return json.loads(path.read_text()).get("inputs_digest")
    except (OSError, ValueError, AttributeError):
        return None


def writable(folder: Path) -> bool:
    """Whether the report files and plots can be written into ``folder``."""
    import os

    plots = folder / "plots"
    ok = os.access(folder, os.W_OK | os.X_OK)
    return ok and (not plots.exists() or os.access(plots, os.W_OK | os.X_OK))


def write_outputs(
    exp: Experiment, report: dict[str, Any], plots: bool = True, force: bool = False
) -> list[Path]:
    """report.json, report.md, results.csv, claims.csv and the figures (PNG, PDF).

    Nothing is written (and ``[]`` returned) when report.json records the same
    :func:`inputs_digest`, i.e. no run changed since, unless ``force``.
    """
    from sprlcli.atomic import atomic_write

    d = exp.path
    digest = inputs_digest(exp, plots, report.get("aggregate", "mean"))
    if not force and _stored_digest(d / "report.json") == digest:
        return []
    atomic_write(d / "report.json", json.dumps({**report, "inputs_digest": digest}, indent=2))
    atomic_write(d / "report.md", render_markdown(report))
    atomic_write(d / "results.csv", render_csv(report))
    atomic_write(d / "claims.csv", render_claims_csv(report))
    written = [d / "report.json", d / "report.md", d / "results.csv", d / "claims.csv"]
    if plots:
        from sprlcli.figures import plot_contexts, plot_curves

        pdir = d / "plots"
        pdir.mkdir(exist_ok=True)
        written += plot_curves(exp, pdir)
        written += plot_contexts(exp, pdir)
    return written
