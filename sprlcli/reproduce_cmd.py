"""``sprl reproduce`` and ``sprl report``: run a paper experiment, then tabulate and check it.

Parsing and rendering only: the experiment folder and the plan of its runs are
:mod:`sprlcli.experiment`, running them :mod:`sprlcli.launch`, the report :mod:`sprlcli.report`
(rendered by :mod:`sprlcli.report_render`).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Literal

import typer
from rich.console import Console
from rich.table import Table

from sprlcli.cli_types import path
from sprlcli.errors import (
    EXIT_CLAIM_FAILED,
    EXIT_RUNTIME,
    ConfigError,
    Interrupted,
    UsageError,
)

if TYPE_CHECKING:  # the command modules import the library only when a command runs
    from sprlcli.experiment import Plan
    from sprlcli.launch import LaunchState

# Tables keep their columns when piped (rich would otherwise assume 80 columns).
out = Console(width=None if sys.stdout.isatty() else 140)
err = Console(stderr=True, soft_wrap=True)

ClaimOption = Annotated[
    list[str] | None,
    typer.Option(help="Also check 'A > B' (one-sided Welch t-test over seeds); repeatable."),
]


def _print_plan(p: Plan, json_out: bool) -> None:
    rows = [
        {
            "run_id": r.run.run_id,
            "state": str(r.state),
            "iterations_done": r.done,
            "iterations": r.run.config.train.iterations,
            "path": str(r.path),
            "results": [v.run.run_id for v in r.views],
        }
        for r in p.runs
    ]
    if json_out:
        from sprlcli.output import emit

        emit(
            json.dumps(
                {"experiment": str(p.folder.path), "profile": p.profile, "runs": rows}, indent=2
            )
        )
        return
    table = Table(title=f"{p.spec.name} (profile {p.profile}) -> {p.folder.path} (dry run)")
    for col in ("run", "state", "iterations"):
        table.add_column(col)
    for r in p.runs:
        table.add_row(r.run.run_id, str(r.state), f"{r.done}/{r.run.config.train.iterations}")
    out.print(table)
    from sprlcli.runs import RunState

    to_start = p.count(RunState.RESTART) + p.count(RunState.NEW)
    missing = p.count(RunState.MISSING)
    out.print(
        f"{len(p.runs)} runs{_results_note(p)}: {p.count(RunState.COMPLETE)} complete (skipped), "
        f"{p.count(RunState.RESUME)} to resume, {to_start} to start"
        + (f", {missing} missing a plugin" if missing else "")
        + "."
    )


def _results_note(p: Plan) -> str:
    """`` (N results)`` when shared runs stand for more results than there are runs."""
    shared = sum(len(r.views) > 1 for r in p.runs)
    if not shared:
        return ""
    return f" for {p.results} results ({shared} shared: trained once, evaluated on each target)"


def _stopping(state: LaunchState) -> None:
    c = state.counts()
    err.print(
        f"stopping: {c['pending']} queued run(s) cancelled; {c['running']} running run(s) stop "
        "after their next checkpoint. Press Ctrl-C again to stop them at once."
    )


def reproduce(
    name_or_file: Annotated[
        str, typer.Argument(help="A bundled spec (point_mass, maze, ...) or a spec YAML file.")
    ],
    profile: Annotated[
        str,
        typer.Option(
            help="Budget profile: paper (the paper's), quick (paper budget, fewer seeds and "
            "curricula), short or smoke (reduced budgets, claims not enforced), or one the spec "
            "defines (sprl reproduce NAME --dry-run lists the runs)."
        ),
    ] = "paper",
    seeds: Annotated[
        str | None, typer.Option(help="Seeds instead of the profile's: 0-2 or 0,3,5-6.")
    ] = None,
    only: Annotated[
        str | None, typer.Option(help="Only these curricula, comma separated: wb_sprl,g_sprl.")
    ] = None,
    jobs: Annotated[int, typer.Option(help="Runs in parallel (one core each).", min=1)] = 2,
    launcher: Annotated[
        Literal["local", "ray"],
        typer.Option(help="local (a process pool) or ray (Ray tasks; the ray extra)."),
    ] = "local",
    address: Annotated[
        str | None, typer.Option(help="Ray cluster address (default: start a local Ray).")
    ] = None,
    out_dir: Annotated[
        Path | None,
        typer.Option("--out", help="Experiment folder (experiments/NAME-PROFILE).", parser=path),
    ] = None,
    dry_run: Annotated[
        bool, typer.Option("--dry-run", help="List the runs and their state; run nothing.")
    ] = False,
    json_out: Annotated[bool, typer.Option("--json", help="JSON on stdout, no progress.")] = False,
    skip_missing: Annotated[
        bool, typer.Option(help="Run the rest when the spec names a plugin not installed.")
    ] = False,
    plots: Annotated[bool, typer.Option(help="Write the PNG plots at the end.")] = True,
    with_: Annotated[
        list[str] | None,
        typer.Option(
            "--with",
            help="Add an installed curriculum with its params: mycur[:key=value,...] "
            "(repeatable). Its runs get their own folder (experiments/SPEC+mycur-PROFILE).",
        ),
    ] = None,
    base: Annotated[
        Path | None,
        typer.Option(
            help="With --with: experiment folder whose complete runs of the spec's curricula "
            "are reused where their configs match. \\[default: experiments/SPEC-PROFILE]",
            parser=path,
        ),
    ] = None,
    claim: ClaimOption = None,
) -> int:
    """Reproduce a paper experiment: run every missing run, then tabulate and check claims.

    Exit 0: all runs complete and every enforced claim holds (or was not checked);
    1: some runs failed (see their log.txt); 5: all runs complete but a claim failed.
    """
    from sprlcli import benchmark, launch
    from sprlcli import report as rep
    from sprlcli.experiment import default_folder, plan
    from sprlcli.progress import ExperimentProgress
    from sprlcli.report_render import render_tables
    from sprlcli.runs import RunState

    if base is not None and not with_:
        raise UsageError("--base only applies with --with (it says where to reuse runs from).")
    p = plan(name_or_file, profile, seeds, only, out_dir, skip_missing, with_, claim, base)
    for planned in p.runs:
        if planned.state is RunState.MISSING:
            err.print(f"skipping {planned.run.run_id}: {planned.reason}")

    def reuse() -> None:
        if not with_:
            return
        default, found = default_folder(p.base_name, profile), p.base
        reused = benchmark.reuse_base_runs(p, found, p.additions, dry_run) if found else []
        if not json_out:
            err.print(
                f"{'would reuse' if dry_run else 'reusing'} {len(reused)} complete runs of "
                f"{found} (same resolved configs)"
                if found
                else f"no base experiment at {default}: the spec's curricula run here too "
                "(--base names another folder)."
            )

    if dry_run:
        reuse()
        _print_plan(p, json_out)
        return 0
    exp = p.folder.path
    with p.folder.lock():
        reuse()  # links runs into the folder: only while this process holds it
        p.folder.write_record(p)
        tasks = p.tasks(sys.argv)
        skipped = p.count(RunState.COMPLETE)
        if not json_out:
            err.print(
                f"experiment {exp}: {len(p.runs)} runs{_results_note(p)}, {skipped} already "
                f"complete, {len(tasks)} to run with {jobs} {launcher} worker(s)."
            )
        show = not json_out and err.is_terminal
        try:
            with ExperimentProgress(err, show) as view:
                if launcher == "ray":
                    results = launch.launch_ray(tasks, jobs, address, view.update)
                else:
                    results = launch.launch_local(tasks, jobs, view.update, _stopping)
        except KeyboardInterrupt as exc:
            how = (
                "running runs were stopped at once"
                if getattr(exc, "at_once", True)
                else "running runs stopped at their last checkpoint"
            )
            raise Interrupted(
                f"interrupted: queued runs were cancelled and {how}; finished runs and every "
                f"run's last checkpoint are kept in {exp}. Run the same command again to "
                "finish only what is missing."
            ) from None
        failed = [r for r in results.values() if r.status == "failed"]
        exp_obj = p.folder.load()
        report = rep.build_report(exp_obj)
        written = rep.write_outputs(exp_obj, report, plots=plots)
    if json_out:
        from sprlcli.output import emit

        emit(
            json.dumps(
                {
                    "experiment": str(exp),
                    "results": [r.as_dict() for r in results.values()],
                    "report": report.as_dict(),
                },
                indent=2,
            )
        )
    else:
        render_tables(report, out)
        for r in failed:
            err.print(f"[red]failed[/] {r.run_id}: {r.error} (log: {r.log})")
        if written:
            err.print(f"wrote {len(written)} files to {exp} (report.md, plots/)")
        else:
            err.print(f"no run changed; the report files in {exp} are current.")
    if failed:
        return EXIT_RUNTIME
    missing = p.count(RunState.MISSING) > 0
    failed_claims = rep.claims_failed(report)
    if failed_claims:
        if not json_out:
            ids = ", ".join(f"{c.id} ({c.target})" for c in failed_claims)
            err.print(f"claims that failed: {ids}")
        return EXIT_CLAIM_FAILED
    if missing and not json_out:
        err.print("some runs were skipped (missing plugins); their claims were not checked.")
    return 0


def report(
    exp_dir: Annotated[
        Path, typer.Argument(help="An experiment folder of sprl reproduce.", parser=path)
    ],
    json_out: Annotated[
        bool, typer.Option("--json", help="Print the report as JSON (not with --format).")
    ] = False,
    format_: Annotated[
        Literal["table", "md", "csv"] | None,
        typer.Option("--format", help="Print as a table, markdown or CSV. \\[default: table]"),
    ] = None,
    plots: Annotated[bool, typer.Option(help="Draw the plots (PNG and PDF) when writing.")] = True,
    write: Annotated[
        bool,
        typer.Option(
            "--write",
            help="Rewrite report files and plots even if no run changed since the last report.",
        ),
    ] = False,
    aggregate: Annotated[
        Literal["mean", "iqm"],
        typer.Option(
            help="mean: mean ± s.e. over seeds; iqm: also the interquartile mean with a 95% "
            "stratified-bootstrap CI."
        ),
    ] = "mean",
    no_write: Annotated[
        bool,
        typer.Option(
            "--no-write", help="Only print; write no report files (for read-only folders)."
        ),
    ] = False,
    claim: ClaimOption = None,
) -> int:
    """Tables (curricula ranked on the spec's metric), claim checks and plots of an
    experiment folder, at any time.

    report.json, report.md, results.csv, claims.csv and plots/ are rewritten only when a run
    changed since they were written (or with --write); with --no-write, or when the folder is
    read-only (an archived experiment), nothing is written and the report is only printed.
    Exit 5 when the experiment is complete and an enforced claim failed, else 0.
    """
    from sprlcli import report as rep
    from sprlcli import report_render as render
    from sprlcli.experiment import ExperimentDir
    from sprlcli.output import emit

    if json_out and format_ is not None:
        raise UsageError(f"--json and --format {format_} both choose the output; give one.")
    if write and no_write:
        raise UsageError("--write and --no-write contradict each other; give one.")
    format_ = format_ or "table"
    exp = ExperimentDir(exp_dir).load()
    if claim:
        from sprlcli.benchmark import extend_spec

        exp.spec = extend_spec(exp.spec, [], claim)
    result = rep.build_report(exp, aggregate=aggregate)
    if not no_write and not rep.writable(exp.path):
        if write:
            raise ConfigError(f"--write: {exp.path} is read-only; use --no-write to only print.")
        err.print(f"note: {exp.path} is read-only; printing the report without writing files.")
        no_write = True
    # Asked claims change the report though no run changed: its files are rewritten then.
    if not no_write and not rep.write_outputs(exp, result, plots=plots, force=write or bool(claim)):
        err.print(f"no run changed since the last report; its files in {exp_dir} are current.")
    if json_out:
        emit(json.dumps(result.as_dict(), indent=2))
    elif format_ == "md":
        print(render.render_markdown(result))
    elif format_ == "csv":
        print(render.render_csv(result), end="")
    else:
        render.render_tables(result, out)
        if not result.complete:
            err.print(
                f"{result.runs_complete}/{result.runs} runs complete; the numbers cover "
                "the evaluations written so far."
            )
    if rep.claims_failed(result):
        return EXIT_CLAIM_FAILED
    return 0
