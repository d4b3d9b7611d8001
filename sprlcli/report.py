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
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from sprlcli.errors import ConfigError
from sprlcli.specs import ClaimSpec, Spec

EXPERIMENT_FILE = "experiment.json"
SPEC_COPY = "spec.yaml"
SPRL_VARIANTS = ("g_sprl", "np_sprl", "wb_sprl", "currot")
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


# --------------------------------------------------------------------------- the experiment


@dataclass
class RunRecord:
    run_id: str
    target: str
    curriculum: str
    seed: int
    path: Path
    complete: bool
    rows: list[dict[str, str]] = field(default_factory=list)


@dataclass
class Experiment:
    path: Path
    spec: Spec
    profile: str
    runs: list[RunRecord]
    meta: dict[str, Any]

    @property
    def enforce_claims(self) -> bool:
        prof = self.spec.profiles.get(self.profile)
        return prof.enforce_claims if prof else True


def read_experiment_json(path: Path) -> dict[str, Any]:
    """The experiment record, or a ConfigError naming the file if it is not valid JSON."""
    try:
        meta = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ConfigError(
            f"{path} cannot be read ({exc}); it is written by `sprl reproduce` and can be "
            "recreated by running the same command again."
        ) from None
    if not isinstance(meta, dict) or not isinstance(meta.get("runs", []), list):
        raise ConfigError(f"{path} is not an experiment record (expected a mapping with 'runs').")
    return meta


def load_experiment(exp_dir: Path) -> Experiment:
    from sprlcli.runs import RunDir
    from sprlcli.specs import load_spec

    exp_dir = Path(exp_dir)
    meta_path = exp_dir / EXPERIMENT_FILE
    if not meta_path.exists():
        raise ConfigError(
            f"{exp_dir} is not an experiment folder (no {EXPERIMENT_FILE}); "
            "`sprl reproduce` writes one."
        )
    meta = read_experiment_json(meta_path)
    spec = load_spec(exp_dir / SPEC_COPY)
    runs = []
    for r in meta["runs"]:
        path = exp_dir / r["path"]
        run = RunDir(path)
        runs.append(
            RunRecord(
                r["run_id"],
                r["target"],
                r["curriculum"],
                int(r["seed"]),
                path,
                run.is_complete,
                run.read_metrics(),
            )
        )
    return Experiment(exp_dir, spec, meta["profile"], runs, meta)


def build_report(exp: Experiment) -> dict[str, Any]:
    """Rows (target x curriculum) and claim results of an experiment, JSON-ready."""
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
            rows.append(row)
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
        "rows": rows,
        "claims": claims,
    }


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
        table.add_column("curriculum")
        table.add_column(metric, justify="right")
        table.add_column("seeds", justify="right")
        for m in extra:
            table.add_column(m, justify="right")
        table.add_column("claims")
        for r in (r for r in report["rows"] if r["target"] == t):
            mine = [c for c in claims if r["curriculum"] in (c["a"], c["b"])]
            marks = " ".join(f"{c['id']} {_claim_short(c)}" for c in mine)
            n = r[f"{metric}_n"]
            seeds = f"{n}" + (
                f" ({r['complete']}/{r['seeds']} done)" if r["complete"] < r["seeds"] else ""
            )
            table.add_row(
                r["curriculum"],
                _fmt(r[f"{metric}_mean"], r[f"{metric}_sem"]),
                seeds,
                *[_fmt(r[f"{m}_mean"], r[f"{m}_sem"]) for m in extra],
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
    for t in dict.fromkeys(r["target"] for r in report["rows"]):
        lines += [f"### target {t}", "", f"| curriculum | {metric} | seeds |", "|---|---|---|"]
        for r in (r for r in report["rows"] if r["target"] == t):
            lines.append(
                f"| {r['curriculum']} | {_fmt(r[f'{metric}_mean'], r[f'{metric}_sem'])} "
                f"| {r[f'{metric}_n']} |"
            )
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


# --------------------------------------------------------------------------- plots


def _curve(runs: list[RunRecord], metric: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(env steps, mean, sem) of ``metric`` at every evaluated iteration, over seeds."""
    by_it: dict[int, list[tuple[float, float]]] = {}
    for r in runs:
        for row in r.rows:
            raw = row.get(metric, "")
            if raw in ("", None):
                continue
            v = float(raw)
            if math.isfinite(v):
                by_it.setdefault(int(row["iteration"]), []).append((float(row["env_steps"]), v))
    its = sorted(by_it)
    steps = np.array([np.mean([s for s, _ in by_it[i]]) for i in its])
    stats = [mean_sem([v for _, v in by_it[i]]) for i in its]
    mean = np.array([m for m, _ in stats])
    sem = np.nan_to_num(np.array([s for _, s in stats]))
    return steps, mean, sem


def plot_curves(exp: Experiment, out_dir: Path) -> list[Path]:
    """Learning curves, mean ± standard error per curriculum (the paper's Figures 2, 3, 8)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ev = exp.spec.evaluation
    metrics = [ev.metric, *ev.extra_metrics]
    written = []
    for t in dict.fromkeys(r.target for r in exp.runs):
        fig, axes = plt.subplots(1, len(metrics), figsize=(5.5 * len(metrics), 4), squeeze=False)
        for ax, m in zip(axes[0], metrics, strict=True):
            for c in dict.fromkeys(r.curriculum for r in exp.runs if r.target == t):
                runs = [r for r in exp.runs if r.target == t and r.curriculum == c]
                steps, mean, sem = _curve(runs, m)
                if len(steps) == 0:
                    continue
                (line,) = ax.plot(steps, mean, marker="o" if len(steps) < 4 else None, label=c)
                ax.fill_between(steps, mean - sem, mean + sem, alpha=0.2, color=line.get_color())
            ax.set_xlabel("env steps")
            ax.set_ylabel(m)
            ax.set_title(f"{exp.spec.name} {t}: {m}")
            ax.grid(alpha=0.3)
        if axes[0][0].get_legend_handles_labels()[0]:
            axes[0][0].legend(fontsize=8)
        fig.tight_layout()
        path = out_dir / f"curves_{t}.png"
        fig.savefig(path, dpi=100)
        plt.close(fig)
        written.append(path)
    return written


def _snapshots(run_path: Path) -> list[tuple[int, Path]]:
    out = []
    for f in sorted((run_path / "snapshots").glob("iter_*.npz")):
        try:
            out.append((int(f.stem.split("_")[1]), f))
        except ValueError:
            continue
    return out


def pick_iterations(available: list[int], k: int = 5) -> list[int]:
    """``k`` iterations spread evenly over ``available`` (first and last included)."""
    if len(available) <= k:
        return list(available)
    idx = np.unique(np.round(np.linspace(0, len(available) - 1, k)).astype(int))
    return [available[i] for i in idx]


def _context_names(env_name: str) -> tuple[str, ...]:
    """Axis names from the env plugin's context space; none if the plugin cannot load."""
    from sprlcli import registry
    from sprlcli.errors import SprlError

    try:
        cls = registry.load("envs", env_name)
        return tuple(cls(cls.Params()).context_space.names)
    except (SprlError, Exception):  # a report must still draw without the plugin
        return ()


def plot_contexts(exp: Experiment, out_dir: Path, k: int = 5) -> list[Path]:
    """The SPRL variants' context distributions over iterations (Figures 4, 5, 7).

    Seed of the lowest number per (target, curriculum). 2-D contexts: scatter (marker area by
    weight); 1-D: weighted histogram.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = _context_names(exp.spec.env.name)
    written = []
    for t in dict.fromkeys(r.target for r in exp.runs):
        for c in SPRL_VARIANTS:
            runs = sorted(
                (r for r in exp.runs if r.target == t and r.curriculum == c), key=lambda r: r.seed
            )
            runs = [r for r in runs if _snapshots(r.path)]
            if not runs:
                continue
            run = runs[0]
            snaps = dict(_snapshots(run.path))
            its = pick_iterations(sorted(snaps), k)
            data = []
            for it in its:
                with np.load(snaps[it]) as z:
                    p = np.asarray(z["particles"], dtype=float)
                    w = np.asarray(z["weights"], dtype=float) if "weights" in z else None
                data.append((it, p.reshape(len(p), -1), w))
            allp = np.concatenate([d[1] for d in data])
            lo, hi = allp.min(0), allp.max(0)
            pad = np.maximum(0.05 * (hi - lo), 1e-3)
            lo, hi = lo - pad, hi + pad
            fig, axes = plt.subplots(1, len(data), figsize=(3.2 * len(data), 3.2), squeeze=False)
            for ax, (it, p, w) in zip(axes[0], data, strict=True):
                if p.shape[1] >= 2:
                    if w is not None and w.max() > 0:
                        keep = w > 1e-3 * w.max()
                        sizes = 2 + 60 * w[keep] / w.max()
                        ax.scatter(p[keep, 0], p[keep, 1], s=sizes, alpha=0.5)
                    else:
                        ax.scatter(p[:, 0], p[:, 1], s=4, alpha=0.5)
                    ax.set_xlim(lo[0], hi[0])
                    ax.set_ylim(lo[1], hi[1])
                    if len(names) >= 2:
                        ax.set_xlabel(names[0])
                        ax.set_ylabel(names[1])
                else:
                    ax.hist(p[:, 0], bins=30, range=(lo[0], hi[0]), weights=w, color="C1")
                    ax.set_xlim(lo[0], hi[0])
                    if names:
                        ax.set_xlabel(names[0])
                        ax.set_ylabel("probability" if w is not None else "particles")
                ax.set_title(f"iteration {it}", fontsize=9)
            fig.suptitle(f"{exp.spec.name} {t}: {c} contexts (seed {run.seed})", fontsize=10)
            fig.tight_layout()
            path = out_dir / f"contexts_{t}_{c}.png"
            fig.savefig(path, dpi=90)
            plt.close(fig)
            written.append(path)
    return written


def inputs_digest(exp: Experiment, plots: bool) -> str:
    """A digest of everything a report is made from: the experiment and spec files, each run's
    metrics, completion and snapshots (sizes and modification times), the sprl version and
    whether plots are drawn. Equal digests mean the written report is still current."""
    from sprlcli import __version__

    def stat(path: Path) -> str:
        try:
            st = path.stat()
        except OSError:
            return f"{path.name}:absent"
        return f"{path.name}:{st.st_size}:{st.st_mtime_ns}"

    h = hashlib.sha256(f"sprl {__version__} plots={plots}".encode())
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


def write_outputs(
    exp: Experiment, report: dict[str, Any], plots: bool = True, force: bool = False
) -> list[Path]:
    """report.json, report.md, results.csv, claims.csv and the PNGs into the folder.

    Nothing is written (and ``[]`` returned) when report.json records the same
    :func:`inputs_digest`, i.e. no run changed since, unless ``force``.
    """
    from sprlcli.runs import atomic_write_text

    d = exp.path
    digest = inputs_digest(exp, plots)
    if not force and _stored_digest(d / "report.json") == digest:
        return []
    atomic_write_text(d / "report.json", json.dumps({**report, "inputs_digest": digest}, indent=2))
    atomic_write_text(d / "report.md", render_markdown(report))
    atomic_write_text(d / "results.csv", render_csv(report))
    atomic_write_text(d / "claims.csv", render_claims_csv(report))
    written = [d / "report.json", d / "report.md", d / "results.csv", d / "claims.csv"]
    if plots:
        pdir = d / "plots"
        pdir.mkdir(exist_ok=True)
        written += plot_curves(exp, pdir)
        written += plot_contexts(exp, pdir)
    return written
