"""A :class:`~sprlcli.report.Report` as people and programs read it: rich tables on the
terminal, markdown (report.md), CSV (results.csv, claims.csv).

Rows are shown best first within each target (their rank; unranked rows last); numbers as
``mean ± s.e.`` with three significant digits, an IQM as ``point [low, high]``, and a missing
value as ``–``.
"""

from __future__ import annotations

import csv
import io
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from rich.console import Console

    from sprlcli.report import ClaimResult, Report, Row

CLAIM_COLUMNS = (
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
)


def _fmt(mean: float | None, sem: float | None) -> str:
    if mean is None:
        return "–"
    return f"{mean:.3g} ± {sem:.2g}" if sem is not None else f"{mean:.3g}"


def _fmt_iqm(point: float | None, low: float | None, high: float | None) -> str:
    if point is None:
        return "–"
    return f"{point:.3g} [{low:.3g}, {high:.3g}]"


def _row_iqm(row: Row) -> str:
    return "–" if row.iqm is None else _fmt_iqm(row.iqm.point, row.iqm.low, row.iqm.high)


def _cell(row: Row, metric: str) -> str:
    summary = row.metrics[metric]
    return _fmt(summary.mean, summary.sem)


def _ranked(rows: list[Row]) -> list[Row]:
    """Rows best first (by ``rank``; unranked last), else in the spec's order."""
    return sorted(rows, key=lambda r: (r.rank is None, r.rank or 0))


def _claim_mark(c: ClaimResult) -> str:
    return {"pass": "pass", "fail": "FAIL", "not_checked": "not checked"}[c.status]


def _claim_short(c: ClaimResult) -> str:
    return {"pass": "✓", "fail": "✗", "not_checked": "?"}[c.status]


def _claim_test(c: ClaimResult) -> str:
    check = c.check
    alpha = f", alpha={check['alpha']:g}" if check["test"] != "mean" else ""
    return check["test_description"] + alpha


def _claim_detail(c: ClaimResult) -> str:
    check = c.check
    p = f"p={check['p_value']:.3g}" if check["p_value"] is not None else ""
    ma = "–" if check["mean_a"] is None else f"{check['mean_a']:.3g}"
    if check["kind"] in ("greater", "not_greater"):
        mb = "–" if check["mean_b"] is None else f"{check['mean_b']:.3g}"
        cmp = f"{check['a']} {ma} vs {check['b']} {mb}"
    else:
        tol = f" ± {check['tol']:g}" if check["kind"] == "approx" else ""
        cmp = f"{check['a']} {ma} vs {check['value']:g}{tol}"
    return ", ".join(x for x in (cmp, p, check["reason"]) if x)


def render_tables(report: Report, console: Console) -> None:
    """Per target: the ranked table and the claims checked on it; then the IQM over all
    targets (aggregate "iqm") and, where a profile does not enforce claims, a note saying so."""
    from rich.table import Table

    metric = report.metric
    extra = report.extra_metrics
    iqm_col = report.aggregate == "iqm"
    for t in dict.fromkeys(r.target for r in report.rows):
        claims = [c for c in report.claims if c.target == t]
        table = Table(
            title=f"{report.spec} (profile {report.profile}) target {t}: final {metric} "
            f"({report.final}; mean ± standard error over seeds)"
        )
        table.add_column("rank", justify="right")
        table.add_column("curriculum")
        table.add_column(metric, justify="right")
        table.add_column("seeds", justify="right")
        for m in extra:
            table.add_column(m, justify="right")
        if iqm_col:
            table.add_column("IQM [95% CI]", justify="right")
        table.add_column("claims")
        for r in _ranked([r for r in report.rows if r.target == t]):
            mine = [c for c in claims if r.curriculum in (c.check["a"], c.check["b"])]
            marks = " ".join(f"{c.id} {_claim_short(c)}" for c in mine)
            seeds = f"{r.metrics[metric].n}" + (
                f" ({r.complete}/{r.seeds} done)" if r.complete < r.seeds else ""
            )
            table.add_row(
                "–" if r.rank is None else str(r.rank),
                r.curriculum,
                _cell(r, metric),
                seeds,
                *[_cell(r, m) for m in extra],
                *([_row_iqm(r)] if iqm_col else []),
                marks,
            )
        console.print(table)
        if claims:
            ct = Table(title=f"paper claims, target {t}")
            for col in ("claim", "result", "test", "detail"):
                ct.add_column(col)
            for c in claims:
                style = {"pass": "green", "fail": "red", "not_checked": "yellow"}[c.status]
                ct.add_row(
                    f"{c.id}: {c.check['text']}",
                    f"[{style}]{_claim_mark(c)}[/]",
                    _claim_test(c),
                    _claim_detail(c),
                )
            console.print(ct)
    if report.iqm_all:
        agg = Table(
            title=f"IQM of the final {metric} over all targets (95 % stratified-bootstrap CI)"
        )
        for col in ("curriculum", "targets", "IQM [95% CI]"):
            agg.add_column(col, justify="left" if col == "curriculum" else "right")
        for a in report.iqm_all:
            agg.add_row(a.curriculum, str(a.targets), _fmt_iqm(a.iqm, a.ci_low, a.ci_high))
        console.print(agg)
    if not report.claims_enforced:
        console.print(
            f"claims are shown but not enforced in profile '{report.profile}' "
            "(its budget is too small for them)."
        )
    if report.unreported:
        console.print(unreported_note(report))


def unreported_note(report: Report) -> str:
    """Why runs the folder lists are missing from the tables, naming them."""
    runs = report.unreported
    shown = ", ".join(runs[:3]) + (f" and {len(runs) - 3} more" if len(runs) > 3 else "")
    return (
        f"{len(runs)} run(s) of this folder are not reported ({shown}): their target or "
        "curriculum is not in its spec.yaml, which the last `sprl reproduce` into the folder "
        "wrote. Reproduce with a spec that has them to report them again."
    )


def render_markdown(report: Report) -> str:
    """report.md: per target a ranked table and its claims, then the IQM over all targets."""
    metric = report.metric
    lines = [
        f"## {report.spec} (profile {report.profile})",
        "",
        f"Final {metric}: {report.final}; mean ± standard error over seeds.",
        "",
    ]
    iqm_col = report.aggregate == "iqm"
    extra = report.extra_metrics
    for t in dict.fromkeys(r.target for r in report.rows):
        head = [metric, "seeds", *extra, *(["IQM [95% CI]"] if iqm_col else []), "rank"]
        lines += [
            f"### target {t}",
            "",
            "| curriculum | " + " | ".join(head) + " |",
            "|---" * (len(head) + 1) + "|",
        ]
        for r in _ranked([r for r in report.rows if r.target == t]):
            cells = [_cell(r, metric), str(r.metrics[metric].n), *[_cell(r, m) for m in extra]]
            if iqm_col:
                cells.append(_row_iqm(r))
            cells.append("–" if r.rank is None else str(r.rank))
            lines.append(f"| {r.curriculum} | " + " | ".join(cells) + " |")
        claims = [c for c in report.claims if c.target == t]
        if claims:
            lines += ["", "| claim | result | test | detail |", "|---|---|---|---|"]
            for c in claims:
                lines.append(
                    f"| {c.id}: {c.check['text']} | {_claim_mark(c)} | {_claim_test(c)} "
                    f"| {_claim_detail(c)} |"
                )
        lines.append("")
    if report.iqm_all:
        lines += [
            f"### IQM of the final {metric} over all targets (95 % stratified-bootstrap CI)",
            "",
            "| curriculum | targets | IQM [95% CI] |",
            "|---|---|---|",
        ]
        for a in report.iqm_all:
            iq = _fmt_iqm(a.iqm, a.ci_low, a.ci_high)
            lines.append(f"| {a.curriculum} | {a.targets} | {iq} |")
        lines.append("")
    if report.unreported:
        lines += [unreported_note(report), ""]
    return "\n".join(lines)


def render_csv(report: Report) -> str:
    """results.csv: one line per row, every column any row has (in first-seen order)."""
    buf = io.StringIO()
    rows = [r.as_dict() for r in report.rows]
    columns: list[str] = []
    for r in rows:
        columns.extend(k for k in r if k not in columns)
    writer = csv.DictWriter(buf, fieldnames=columns, restval="")
    writer.writeheader()
    writer.writerows(rows)
    return buf.getvalue()


def render_claims_csv(report: Report) -> str:
    """claims.csv: one line per claim and target."""
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=CLAIM_COLUMNS, extrasaction="ignore")
    writer.writeheader()
    writer.writerows(c.as_dict() for c in report.claims)
    return buf.getvalue()
