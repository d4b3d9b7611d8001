"""The report of an experiment folder written by ``sprl reproduce``: rows, claims, files.

:func:`build_report` reads an :class:`~sprlcli.experiment.Experiment` into a typed
:class:`Report`: one :class:`Row` per target and curriculum (final value of every metric,
mean ± standard error over seeds, its rank within the target, and with ``aggregate="iqm"``
the interquartile mean), one :class:`ClaimResult` per claim and target (the statistics are
:mod:`sprlcli.claims`), and with ``iqm`` one :class:`CurriculumIqm` per curriculum over all
targets. :func:`write_outputs` writes it into the folder (report.json, report.md, results.csv,
claims.csv, rendered by :mod:`sprlcli.report_render`; the figures of :mod:`sprlcli.figures`),
only when a run changed since (:func:`inputs_digest`). ``Report.as_dict`` is the JSON of
``--json`` and report.json.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

from sprlcli.claims import ClaimCheck, ClaimStatus, check_claim, final_value, iqm_ci, mean_sem
from sprlcli.errors import ConfigError
from sprlcli.experiment import Experiment, ExperimentDir, RunRecord

AGGREGATES = ("mean", "iqm")


@dataclass
class MetricSummary:
    """A metric's final values over the seeds of a row (None: no finite value)."""

    mean: float | None
    sem: float | None
    n: int  # seeds with a finite final value


@dataclass
class Interval:
    """A point estimate with its 95 % stratified-bootstrap interval (None: no values)."""

    point: float | None
    low: float | None
    high: float | None


@dataclass
class Row:
    """One target and curriculum of the report."""

    target: str
    curriculum: str
    seeds: int
    complete: int  # runs of those seeds that are complete
    metrics: dict[str, MetricSummary]  # the spec's metric first, then its extra metrics
    iqm: Interval | None = None  # of the spec's metric; with aggregate "iqm" only
    rank: int | None = None  # within the target, 1 for the best (:func:`rank_rows`)

    def as_dict(self) -> dict[str, Any]:
        """The row as report.json and results.csv hold it (``<metric>_mean`` / ``_sem`` /
        ``_n`` per metric, the IQM columns, then ``rank``)."""
        out: dict[str, Any] = {
            "target": self.target,
            "curriculum": self.curriculum,
            "seeds": self.seeds,
            "complete": self.complete,
        }
        for m, s in self.metrics.items():
            out.update({f"{m}_mean": s.mean, f"{m}_sem": s.sem, f"{m}_n": s.n})
        if self.iqm is not None:
            main = next(iter(self.metrics))
            out.update(
                {
                    f"{main}_iqm": self.iqm.point,
                    "iqm_ci_low": self.iqm.low,
                    "iqm_ci_high": self.iqm.high,
                }
            )
        out["rank"] = self.rank
        return out


@dataclass
class CurriculumIqm:
    """A curriculum's IQM of the final metric over all targets (aggregate "iqm")."""

    curriculum: str
    targets: int
    iqm: float | None
    ci_low: float | None
    ci_high: float | None


@dataclass
class ClaimResult:
    """A claim of the spec checked on one target: what the test found, where, on which metric."""

    check: ClaimCheck
    target: str
    metric: str

    @property
    def id(self) -> str:
        return self.check["id"]

    @property
    def status(self) -> ClaimStatus:
        return self.check["status"]

    def as_dict(self) -> dict[str, Any]:
        return {**self.check, "target": self.target, "metric": self.metric}


@dataclass
class Report:
    """Rows (target x curriculum) and claim results of an experiment."""

    experiment: str
    spec: str
    profile: str
    metric: str
    final: str  # how a run's final value is taken, in words
    runs: int
    runs_complete: int
    complete: bool
    claims_enforced: bool
    aggregate: str
    rows: list[Row] = field(default_factory=list)
    # Runs experiment.json lists whose target or curriculum the spec copy no longer has (an
    # edited spec, run again into the same folder): not in the rows nor in the counts above.
    unreported: list[str] = field(default_factory=list)
    iqm_all: list[CurriculumIqm] = field(default_factory=list)
    claims: list[ClaimResult] = field(default_factory=list)

    @property
    def extra_metrics(self) -> list[str]:
        """The rows' metrics besides the spec's own, in the spec's order."""
        return [m for m in self.rows[0].metrics if m != self.metric] if self.rows else []

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready: the ``--json`` output and report.json (without its digest)."""
        out = {f.name: getattr(self, f.name) for f in fields(self)}
        out["rows"] = [r.as_dict() for r in self.rows]
        out["iqm_all"] = [asdict(a) for a in self.iqm_all]
        out["claims"] = [c.as_dict() for c in self.claims]
        return out


def build_report(exp: Experiment, aggregate: str = "mean") -> Report:
    """Rows (target x curriculum) and claim results of an experiment.

    ``aggregate="iqm"`` adds the interquartile mean of the main metric with a 95 %
    stratified-bootstrap interval to every row, and one row per curriculum over all targets
    (``iqm_all``).
    """
    spec = exp.spec
    ev = spec.evaluation
    metrics = [ev.metric, *ev.extra_metrics]
    spec_targets = {t.name for t in spec.targets}
    in_spec = [r.target in spec_targets and r.curriculum in spec.curricula for r in exp.runs]
    reported = [r for r, keep in zip(exp.runs, in_spec, strict=True) if keep]
    unreported = [r.run_id for r, keep in zip(exp.runs, in_spec, strict=True) if not keep]
    targets = [t.name for t in spec.targets if any(r.target == t.name for r in reported)]
    curricula = [c for c in spec.curricula if any(r.curriculum == c for r in reported)]
    finals: dict[tuple[str, str, str], list[float]] = {}
    rows = []
    for t in targets:
        for c in curricula:
            runs = [r for r in reported if r.target == t and r.curriculum == c]
            if not runs:
                continue
            summaries = {}
            for m in metrics:
                vals = [_run_final(r, m, ev.final_last) for r in runs]
                finals[(t, c, m)] = found = [v for v in vals if v is not None]
                mean, sem = mean_sem(found)
                n = sum(math.isfinite(v) for v in found)
                summaries[m] = MetricSummary(_num(mean), _num(sem), n)
            row = Row(t, c, len(runs), sum(r.complete for r in runs), summaries)
            if aggregate == "iqm":
                row.iqm = Interval(*map(_num, iqm_ci([finals[(t, c, ev.metric)]])))
            rows.append(row)
    iqm_all = []
    if aggregate == "iqm":
        for c in curricula:
            groups = [finals[(t, c, ev.metric)] for t in targets if (t, c, ev.metric) in finals]
            point, lo, hi = map(_num, iqm_ci(groups))
            iqm_all.append(CurriculumIqm(c, len(groups), point, lo, hi))
    rank_rows(rows, ev.metric)
    claims = []
    for claim in spec.claims:
        metric = claim.metric or ev.metric
        for t in claim.targets or [x.name for x in spec.targets]:
            a = _finals_for(exp, finals, t, claim.a, metric, ev.final_last)
            b = _finals_for(exp, finals, t, claim.b, metric, ev.final_last) if claim.b else None
            check = check_claim(claim, a, b)
            if (
                t not in targets
                or claim.a not in curricula
                or (claim.b and claim.b not in curricula)
            ):
                check["status"] = "not_checked"
                check["reason"] = "the runs it compares are not in this experiment"
            claims.append(ClaimResult(check, t, metric))
    return Report(
        experiment=str(exp.path),
        spec=spec.name,
        profile=exp.profile,
        metric=ev.metric,
        final=f"mean of the last (up to) {ev.final_last} evaluations of each run",
        runs=len(reported),
        runs_complete=sum(r.complete for r in reported),
        complete=all(r.complete for r in reported),
        claims_enforced=exp.enforce_claims,
        aggregate=aggregate,
        rows=rows,
        iqm_all=iqm_all,
        claims=claims,
        unreported=unreported,
    )


def rank_rows(rows: list[Row], metric: str) -> None:
    """Set each row's ``rank`` within its target: 1 for the highest mean of ``metric`` (every
    spec's metric is higher-is-better: returns, success rates, the mastered share); ties share
    a rank (1, 2, 2, 4); a row without a value gets None."""
    for target in dict.fromkeys(r.target for r in rows):
        mine = [r for r in rows if r.target == target]
        scored = [v for r in mine if (v := r.metrics[metric].mean) is not None]
        for r in mine:
            mean = r.metrics[metric].mean
            r.rank = None if mean is None else 1 + sum(v > mean for v in scored)


def _run_final(run: RunRecord, metric: str, last: int) -> float | None:
    try:
        value = final_value(run.rows, metric, last)
    except ValueError as exc:
        raise ConfigError(f"{run.path / 'metrics.csv'}: {exc}.") from None
    if value is None and run.complete:
        # A complete run was evaluated at its end: dropping it would quietly change the seed
        # count, and a claim it decided could flip.
        raise ConfigError(
            f"{run.path / 'metrics.csv'} has no {metric} value, but the run is complete: the "
            "file is missing, emptied or lacks the column. `sprl train --resume "
            f"{run.path}` writes it again from the run's last checkpoint."
        )
    return value


def _finals_for(
    exp: Experiment,
    finals: dict[tuple[str, str, str], list[float]],
    target: str,
    curriculum: str,
    metric: str,
    last: int,
) -> list[float]:
    if (target, curriculum, metric) in finals:
        return finals[(target, curriculum, metric)]
    runs = [r for r in exp.runs if r.target == target and r.curriculum == curriculum]
    vals = [_run_final(r, metric, last) for r in runs]
    return [v for v in vals if v is not None]


def _num(x: float | None) -> float | None:
    return None if x is None or not math.isfinite(x) else float(x)


def claims_failed(report: Report) -> list[ClaimResult]:
    """The failed claims that count (exit 5): only once the experiment is complete, and only
    where its profile enforces claims (a smoke budget is too small for them)."""
    if not (report.claims_enforced and report.complete):
        return []
    return [c for c in report.claims if c.status == "fail"]


# --------------------------------------------------------------------------- the files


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

    folder = ExperimentDir(exp.path)
    h = hashlib.sha256(f"sprl {__version__} plots={plots} aggregate={aggregate}".encode())
    parts = [stat(folder.record_path), stat(folder.spec_copy)]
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
    # A file named plots is not read-only: write_outputs names it (check_outputs).
    return ok and (not plots.is_dir() or os.access(plots, os.W_OK | os.X_OK))


REPORT_FILES = ("report.md", "results.csv", "claims.csv", "report.json")


def check_outputs(folder: Path, plots: bool) -> None:
    """A ConfigError, before anything is written, where a report file is a folder or the
    plots folder is a file: the report would otherwise fail half-way."""
    for name in REPORT_FILES:
        if (folder / name).is_dir():
            raise ConfigError(
                f"{folder / name} is a folder; the report writes a file there. Move it aside."
            )
    pdir = folder / "plots"
    if plots and pdir.exists() and not pdir.is_dir():
        raise ConfigError(
            f"{pdir} is not a folder; the report draws its figures into {pdir}/. Move it "
            "aside, or pass --no-plots."
        )


def write_outputs(
    exp: Experiment, report: Report, plots: bool = True, force: bool = False
) -> list[Path]:
    """report.json, report.md, results.csv, claims.csv and the figures (PNG, PDF).

    Nothing is written (and ``[]`` returned) when report.json records the same
    :func:`inputs_digest`, i.e. no run changed since, unless ``force``.
    """
    from sprlcli.atomic import atomic_write
    from sprlcli.report_render import render_claims_csv, render_csv, render_markdown

    d = exp.path
    digest = inputs_digest(exp, plots, report.aggregate)
    if not force and _stored_digest(d / "report.json") == digest:
        return []
    check_outputs(d, plots)
    atomic_write(d / "report.md", render_markdown(report))
    atomic_write(d / "results.csv", render_csv(report))
    atomic_write(d / "claims.csv", render_claims_csv(report))
    written = [d / "report.md", d / "results.csv", d / "claims.csv"]
    if plots:
        from sprlcli.figures import plot_contexts, plot_curves

        pdir = d / "plots"
        pdir.mkdir(exist_ok=True)
        written += plot_curves(exp, pdir)
        written += plot_contexts(exp, pdir)
    # report.json carries the digest that says "these files are current": it goes last, so a
    # report cut short (a full disk, a plot that failed) is written again by the next call.
    data = {**report.as_dict(), "inputs_digest": digest}
    atomic_write(d / "report.json", json.dumps(data, indent=2))
    return [d / "report.json", *written]
