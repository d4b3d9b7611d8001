"""``sprl reproduce`` and ``sprl report``: run a paper experiment, then tabulate and check it.

Experiment folder (default ``experiments/<spec>-<profile>``)::

    EXP/
      experiment.json        spec name, profile, spec file and digest, every run requested
      spec.yaml              copy of the spec the runs were made with (the report reads it)
      runs/<target>/<curriculum>/seed<n>/   one sprl run directory each (+ log.txt)
      report.json, report.md, results.csv, claims.csv, plots/*.png

Rerunning the same command finishes only what is missing: complete runs are skipped,
interrupted ones resume from their last checkpoint. A run directory whose stored config
differs from what the spec now asks for is an error (it would mix two experiments).
"""

from __future__ import annotations

import contextlib
import json
import sys
import time
from pathlib import Path
from typing import Annotated, Any, Literal

import typer
from rich.console import Console
from rich.table import Table

from sprlcli.errors import ConfigError, PluginError, SprlError, UsageError

# Tables keep their columns when piped (rich would otherwise assume 80 columns).
out = Console(width=None if sys.stdout.isatty() else 140)
err = Console(stderr=True, soft_wrap=True)

EXIT_RUNS_FAILED = 1
EXIT_CLAIM_FAILED = 5


class Interrupted(SprlError):
    exit_code = 130


# --------------------------------------------------------------------------- planning


def _run_state(path: Path) -> tuple[str, int]:
    """('complete' | 'resume' | 'restart' | 'new', finished iterations)."""
    from sprlcli.runs import RunDir

    run = RunDir(path)
    state = run.state()
    return str(state), run.iterations_done() if state in ("complete", "resume") else 0


def _first_difference(a: Any, b: Any, prefix: str = "") -> str:
    if isinstance(a, dict) and isinstance(b, dict):
        for k in list(dict.fromkeys([*a, *b])):
            if a.get(k) != b.get(k):
                return _first_difference(a.get(k), b.get(k), f"{prefix}{k}.")
        return prefix.rstrip(".")
    return f"{prefix.rstrip('.')}: {a!r} on disk, {b!r} in the spec"


def _comparable(cfg: Any) -> dict[str, Any]:
    """A run config as the "same experiment" check compares it.

    Where metrics are mirrored (``train.loggers``) changes no result, so it is left out: a
    spec may add TensorBoard to an experiment that is already running. Fields a stored config
    lacks (written before they existed) compare as their defaults, since validation fills them.
    """
    data = cfg.model_dump(mode="json")
    data["train"].pop("loggers", None)
    return data


def plan(
    name_or_file: str,
    profile: str,
    seeds: str | None,
    only: str | None,
    out_dir: Path | None,
    skip_missing: bool,
    additions: list[str] | None = None,
    claims: list[str] | None = None,
) -> dict[str, Any]:
    """Load the spec, expand and resolve its runs, and decide what each needs.

    ``additions`` (``--with`` items) and ``claims`` (``--claim``) extend the spec first
    (:mod:`sprlcli.benchmark`).
    """
    from sprlcli import benchmark
    from sprlcli import config as cfgmod
    from sprlcli.runs import RunDir
    from sprlcli.specs import expand, find_spec, load_spec, parse_only, parse_seeds, profile_of

    spec_path = find_spec(name_or_file)
    spec = load_spec(spec_path)
    base_name, added = spec.name, [benchmark.parse_with(a) for a in additions or []]
    if added or claims:
        spec = benchmark.extend_spec(spec, added, claims or [])
    profile_of(spec, profile)
    seed_list = parse_seeds(seeds) if seeds else None
    only_list = parse_only(only, spec, profile) if only else None
    runs = expand(spec, profile, seed_list, only_list)
    exp = Path(out_dir) if out_dir else Path("experiments") / f"{spec.name}-{profile}"
    check_experiment_folder(exp)
    where = f"spec {spec_path}"
    # Resolve once per (target, curriculum): the seed changes nothing the plugins check.
    resolved: dict[tuple[str, str], Any] = {}
    missing: dict[tuple[str, str], str] = {}
    for r in runs:
        key = (r.target, r.curriculum)
        if key in resolved or key in missing:
            continue
        probe = r.config.model_copy(deep=True)
        try:
            resolved[key] = cfgmod.resolve(probe, f"{where}, run {r.run_id}")
        except PluginError as exc:
            missing[key] = exc.message
    if missing and not skip_missing:
        lines = []
        for (t, c), msg in missing.items():
            ids = [r.run_id for r in runs if (r.target, r.curriculum) == (t, c)]
            lines.append(f"runs {ids[0]}" + (f" .. {ids[-1]}" if len(ids) > 1 else "") + f": {msg}")
        raise PluginError(
            f"spec {spec_path} names plugins that are not available: "
            + " ".join(lines)
            + " Install them, or pass --skip-missing to run the rest."
        )
    items = []
    for r in runs:
        key = (r.target, r.curriculum)
        path = exp / "runs" / r.run_id
        if key in missing:
            items.append(
                {"run": r, "path": path, "state": "missing", "done": 0, "reason": missing[key]}
            )
            continue
        base = resolved[key]
        cfg = base.model_copy(update={"train": base.train.model_copy(update={"seed": r.seed})})
        state, done = _run_state(path)
        if state in ("complete", "resume"):
            stored = RunDir(path).read_config()
            a, b = _comparable(stored), _comparable(cfg)
            if a != b:
                raise ConfigError(
                    f"run {r.run_id} in {exp} was made with a different configuration "
                    f"({_first_difference(a, b)}). Use another --out, or delete {path} to "
                    "run it again."
                )
        items.append({"run": r, "path": path, "state": state, "done": done, "cfg": cfg})
    return {
        "spec": spec,
        "spec_path": spec_path,
        "profile": profile,
        "exp": exp,
        "items": items,
        # what --with / --claim made of the spec: the folder's spec.yaml is then this one
        "spec_yaml": benchmark.spec_yaml(spec) if (added or claims) else None,
        "base_name": base_name,
        "additions": [a.name for a in added],
    }


def check_experiment_folder(exp: Path) -> None:
    """Refuse an --out that cannot be an experiment folder, before anything is planned."""
    for folder in (exp, *exp.parents):
        if folder.exists():
            if not folder.is_dir():
                raise ConfigError(
                    f"--out {exp}: {folder} exists and is not a folder; give a folder for the "
                    "experiment."
                )
            return


def _write_experiment(p: dict[str, Any]) -> None:
    from sprlcli.atomic import atomic_write
    from sprlcli.report import EXPERIMENT_FILE, SPEC_COPY, read_experiment_json
    from sprlcli.specs import spec_digest

    exp: Path = p["exp"]
    meta_path = exp / EXPERIMENT_FILE
    old = read_experiment_json(meta_path) if meta_path.exists() else {}
    if old and (old.get("spec") != p["spec"].name or old.get("profile") != p["profile"]):
        raise ConfigError(
            f"{exp} holds experiment '{old.get('spec')}' profile '{old.get('profile')}', not "
            f"'{p['spec'].name}' profile '{p['profile']}'. Use another --out."
        )
    runs = {r["run_id"]: r for r in old.get("runs", [])}
    for it in p["items"]:
        if it["state"] == "missing":
            continue
        r = it["run"]
        runs.setdefault(
            r.run_id,
            {
                "run_id": r.run_id,
                "target": r.target,
                "curriculum": r.curriculum,
                "seed": r.seed,
                "path": str(Path("runs") / r.run_id),
            },
        )
    order = {t.name: i for i, t in enumerate(p["spec"].targets)}
    corder = {c: i for i, c in enumerate(p["spec"].curricula)}
    meta = {
        "spec": p["spec"].name,
        "profile": p["profile"],
        "spec_file": str(Path(p["spec_path"]).resolve()),
        "spec_sha256_16": spec_digest(p["spec_path"]),
        "created": old.get("created", time.strftime("%Y-%m-%dT%H:%M:%S%z")),
        "updated": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "runs": sorted(
            runs.values(),
            key=lambda r: (order.get(r["target"], 99), corder.get(r["curriculum"], 99), r["seed"]),
        ),
    }
    atomic_write(exp / SPEC_COPY, p.get("spec_yaml") or Path(p["spec_path"]).read_text())
    atomic_write(meta_path, json.dumps(meta, indent=2))


@contextlib.contextmanager
def _lock(exp: Path):
    """One ``sprl reproduce`` per experiment folder at a time."""
    try:
        import fcntl
    except ImportError:  # not on POSIX: no lock
        yield
        return
    try:
        exp.mkdir(parents=True, exist_ok=True)
        fh = open(exp / ".lock", "a")  # noqa: SIM115 - "a": opening changes nothing
    except OSError as exc:
        raise ConfigError(
            f"cannot write the experiment folder {exp} ({exc.strerror or exc}); choose another "
            "--out."
        ) from None
    try:
        fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        fh.close()
        raise ConfigError(
            f"another `sprl reproduce` is running on {exp}; wait for it or use another --out."
        ) from None
    try:
        yield
    finally:
        fcntl.flock(fh, fcntl.LOCK_UN)
        fh.close()


# --------------------------------------------------------------------------- progress view


class ExperimentProgress:
    """One rich line for the whole experiment: env steps, runs done/running/failed, ETA."""

    def __init__(self, console: Console, enabled: bool) -> None:
        from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

        self.enabled = enabled
        self.progress = Progress(
            TextColumn("[bold]{task.description}"),
            BarColumn(),
            TextColumn("{task.fields[runs]}"),
            TextColumn("{task.fields[speed]}"),
            TimeElapsedColumn(),
            TextColumn("ETA {task.fields[eta]}"),
            console=console,
            disable=not enabled,
        )
        self.task = None

    def __enter__(self) -> ExperimentProgress:
        self.progress.__enter__()
        return self

    def __exit__(self, *exc: Any) -> None:
        self.progress.__exit__(*exc)

    def update(self, state) -> None:
        if not self.enabled:
            return
        if self.task is None:
            self.task = self.progress.add_task(
                "experiment", total=state.total_steps, runs="", speed="", eta="?"
            )
        c = state.counts()
        sps = state.steps_per_second()
        remaining = state.total_steps - state.completed_steps
        eta = time.strftime("%H:%M:%S", time.gmtime(remaining / sps)) if sps > 0 else "?"
        self.progress.update(
            self.task,
            completed=state.completed_steps,
            runs=f"runs {c['done']}/{c['total']} done, {c['running']} running, "
            f"{c['failed']} failed",
            speed=f"{sps:,.0f} steps/s",
            eta=eta,
        )


# --------------------------------------------------------------------------- commands


def _print_plan(p: dict[str, Any], json_out: bool) -> None:
    rows = [
        {
            "run_id": it["run"].run_id,
            "state": it["state"],
            "iterations_done": it["done"],
            "iterations": it["run"].config.train.iterations,
            "path": str(it["path"]),
        }
        for it in p["items"]
    ]
    if json_out:
        from sprlcli.output import emit

        emit(
            json.dumps(
                {"experiment": str(p["exp"]), "profile": p["profile"], "runs": rows}, indent=2
            )
        )
        return
    table = Table(title=f"{p['spec'].name} (profile {p['profile']}) -> {p['exp']} (dry run)")
    for col in ("run", "state", "iterations"):
        table.add_column(col)
    for r in rows:
        table.add_row(r["run_id"], r["state"], f"{r['iterations_done']}/{r['iterations']}")
    out.print(table)
    n = {s: sum(r["state"] == s for r in rows) for s in ("complete", "resume", "restart", "new")}
    out.print(
        f"{len(rows)} runs: {n['complete']} complete (skipped), {n['resume']} to resume, "
        f"{n['restart'] + n['new']} to start"
        + (
            f", {sum(r['state'] == 'missing' for r in rows)} missing a plugin"
            if any(r["state"] == "missing" for r in rows)
            else ""
        )
        + "."
    )


def _stopping(state) -> None:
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
        Path | None, typer.Option("--out", help="Experiment folder (experiments/NAME-PROFILE).")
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
            "are reused where their configs match. \\[default: experiments/SPEC-PROFILE]"
        ),
    ] = None,
    claim: Annotated[
        list[str] | None,
        typer.Option(help="Also check 'A > B' (one-sided Welch t-test over seeds); repeatable."),
    ] = None,
) -> int:
    """Reproduce a paper experiment: run every missing run, then tabulate and check claims.

    Exit 0: all runs complete and every enforced claim holds (or was not checked);
    1: some runs failed (see their log.txt); 5: all runs complete but a claim failed.
    """
    from sprlcli import benchmark, launch
    from sprlcli import report as rep

    if base is not None and not with_:
        raise UsageError("--base only applies with --with (it says where to reuse runs from).")
    p = plan(name_or_file, profile, seeds, only, out_dir, skip_missing, with_, claim)
    for it in p["items"]:
        if it["state"] == "missing":
            err.print(f"skipping {it['run'].run_id}: {it['reason']}")

    def reuse() -> None:
        if not with_:
            return
        found = benchmark.check_base(base, benchmark.default_base(p["base_name"], profile))
        reused = benchmark.reuse_base_runs(p, found, p["additions"], dry_run) if found else []
        if not json_out:
            err.print(
                f"{'would reuse' if dry_run else 'reusing'} {len(reused)} complete runs of "
                f"{found} (same resolved configs)"
                if found
                else f"no base experiment at {benchmark.default_base(p['base_name'], profile)}: "
                "the spec's curricula run here too (--base names another folder)."
            )

    if dry_run:
        reuse()
        _print_plan(p, json_out)
        return 0
    exp: Path = p["exp"]
    with _lock(exp):
        reuse()  # links runs into the folder: only while this process holds it
        _write_experiment(p)
        tasks = [
            launch.Task(
                it["run"].run_id,
                str(it["path"]),
                it["cfg"].model_dump(mode="json"),
                it["cfg"].train.iterations * it["cfg"].train.steps_per_iteration,
                argv=list(sys.argv),
            )
            for it in p["items"]
            if it["state"] not in ("complete", "missing")
        ]
        skipped = sum(it["state"] == "complete" for it in p["items"])
        if not json_out:
            err.print(
                f"experiment {exp}: {len(p['items'])} runs, {skipped} already complete, "
                f"{len(tasks)} to run with {jobs} {launcher} worker(s)."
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
        exp_obj = rep.load_experiment(exp)
        report = rep.build_report(exp_obj)
        written = rep.write_outputs(exp_obj, report, plots=plots)
    if json_out:
        from sprlcli.output import emit

        emit(
            json.dumps(
                {
                    "experiment": str(exp),
                    "results": [r.as_dict() for r in results.values()],
                    "report": report,
                },
                indent=2,
            )
        )
    else:
        rep.render_tables(report, out)
        for r in failed:
            err.print(f"[red]failed[/] {r.run_id}: {r.error} (log: {r.log})")
        if written:
            err.print(f"wrote {len(written)} files to {exp} (report.md, plots/)")
        else:
            err.print(f"no run changed; the report files in {exp} are current.")
    if failed:
        return EXIT_RUNS_FAILED
    missing = any(it["state"] == "missing" for it in p["items"])
    if report["claims_enforced"] and report["complete"] and rep.claims_failed(report):
        if not json_out:
            ids = ", ".join(f"{c['id']} ({c['target']})" for c in rep.claims_failed(report))
            err.print(f"claims that failed: {ids}")
        return EXIT_CLAIM_FAILED
    if missing and not json_out:
        err.print("some runs were skipped (missing plugins); their claims were not checked.")
    return 0


def report(
    exp_dir: Annotated[Path, typer.Argument(help="An experiment folder of sprl reproduce.")],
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
    claim: Annotated[
        list[str] | None,
        typer.Option(help="Also check 'A > B' (one-sided Welch t-test over seeds); repeatable."),
    ] = None,
) -> int:
    """Tables (curricula ranked on the spec's metric), claim checks and plots of an
    experiment folder, at any time.

    report.json, report.md, results.csv, claims.csv and plots/ are rewritten only when a run
    changed since they were written (or with --write); with --no-write, or when the folder is
    read-only (an archived experiment), nothing is written and the report is only printed.
    Exit 5 when the experiment is complete and an enforced claim failed, else 0.
    """
    from sprlcli import report as rep
    from sprlcli.output import emit

    if json_out and format_ is not None:
        raise UsageError(f"--json and --format {format_} both choose the output; give one.")
    if write and no_write:
        raise UsageError("--write and --no-write contradict each other; give one.")
    format_ = format_ or "table"
    exp = rep.load_experiment(exp_dir)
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
        emit(json.dumps(result, indent=2))
    elif format_ == "md":
        print(rep.render_markdown(result))
    elif format_ == "csv":
        print(rep.render_csv(result), end="")
    else:
        rep.render_tables(result, out)
        if not result["complete"]:
            err.print(
                f"{result['runs_complete']}/{result['runs']} runs complete; the numbers cover "
                "the evaluations written so far."
            )
    if result["claims_enforced"] and result["complete"] and rep.claims_failed(result):
        return EXIT_CLAIM_FAILED
    return 0
