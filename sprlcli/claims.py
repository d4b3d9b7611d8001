"""Claim statistics over seeds: final values, mean ± standard error, IQM, and the tests.

Pure functions of numbers (no files): :mod:`sprlcli.report` applies them to an experiment.

Per run, the final value of a metric is the mean of its last K evaluations (``evaluation.
final_last`` in the spec), over those where the metric is defined (not NaN). Per target and
curriculum: mean +- standard error over seeds.
Claims are checked over seeds with the test the spec names (stated in every output):

* ``welch``: Welch's t-test, ``scipy.stats.ttest_ind(a, b, equal_var=False,
  alternative="greater")``; ``greater`` passes when p < alpha, ``not_greater`` when p >= alpha;
* ``ttest_1samp``: one-sided one-sample t-test of a against ``value`` (p < alpha passes);
* ``mean``: the mean alone against ``value`` (``approx``: within ``tol``).

When both samples have zero variance the t statistic is undefined; the comparison of the
means then decides (p = 0 if the direction holds strictly, else 1).
"""

from __future__ import annotations

import math
from typing import Literal, TypedDict

import numpy as np

from sprlcli.specs import ClaimSpec

TEST_NAMES = {
    "welch": "one-sided Welch t-test (scipy.stats.ttest_ind, equal_var=False)",
    "ttest_1samp": "one-sided one-sample t-test (scipy.stats.ttest_1samp)",
    "mean": "the mean over seeds, no test",
}

ClaimStatus = Literal["pass", "fail", "not_checked"]


class ClaimCheck(TypedDict):
    """What :func:`check_claim` found: the claim, its test, the samples' sizes and means, the
    statistic and p-value (None where the test has none), and the verdict with its reason."""

    id: str
    text: str
    kind: str
    a: str
    b: str | None
    value: float | None
    tol: float | None
    test: str | None
    test_description: str
    alpha: float
    n_a: int
    n_b: int | None
    mean_a: float | None
    mean_b: float | None
    statistic: float | None
    p_value: float | None
    status: ClaimStatus
    reason: str


def final_value(rows: list[dict[str, str]], metric: str, last: int) -> float | None:
    """Mean of the last ``last`` evaluations of ``metric`` that have a value (None: never
    evaluated; NaN: none of them has one).

    A NaN evaluation is one where the metric is undefined, e.g. ``eval_success_length`` of an
    evaluation without a successful episode: it is left out of the mean rather than making
    the run's final value NaN, which would drop the seed from its row and its claims."""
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
    defined = [v for v in vals[-last:] if not math.isnan(v)]
    return float(np.mean(defined)) if defined else float("nan")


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


def _needs(given: float | None, claim: ClaimSpec, name: str) -> float:
    """A number the claim's kind needs (a validated ClaimSpec always has it)."""
    if given is None:
        raise ValueError(f"claim {claim.id}: a '{claim.kind}' claim needs {name}")
    return float(given)


def _degenerate_p(holds: bool) -> float:
    return 0.0 if holds else 1.0


def check_claim(claim: ClaimSpec, a: list[float], b: list[float] | None = None) -> ClaimCheck:
    """Evaluate ``claim`` on final values of curriculum a (and b); a JSON-ready record.

    ``status`` is 'pass', 'fail' or 'not_checked' (too few seeds for the test).
    """
    from scipy import stats

    a_all = len(a)
    xa = np.asarray([v for v in a if v is not None and math.isfinite(v)], dtype=float)
    xb = np.asarray([v for v in (b or []) if v is not None and math.isfinite(v)], dtype=float)
    out: ClaimCheck = {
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
        out["status"], out["reason"] = "fail", f"no finite value of the metric for {claim.a}"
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
        out["statistic"], out["p_value"] = None if math.isnan(t) else t, p
    elif claim.kind in ("above", "below"):
        value = _needs(claim.value, claim, "value")
        alt = "greater" if claim.kind == "above" else "less"
        holds = (
            (float(np.mean(xa)) > value if claim.kind == "above" else float(np.mean(xa)) < value)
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
                res = stats.ttest_1samp(xa, value, alternative=alt)
                t, p = float(res.statistic), float(res.pvalue)
            passed = p < claim.alpha
            out["statistic"], out["p_value"] = None if math.isnan(t) else t, p
    else:  # approx
        if not len(xa):
            out["reason"] = "no runs"
            return out
        value, tol = _needs(claim.value, claim, "value"), _needs(claim.tol, claim, "tol")
        passed = abs(float(np.mean(xa)) - value) <= tol
    out["status"] = "pass" if passed else "fail"
    return out
