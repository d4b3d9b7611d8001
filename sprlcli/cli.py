"""The ``sprl`` command line: parse, call the library, render. No logic lives here."""

from __future__ import annotations

import importlib
import json
import math
import os
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import numpy as np
import typer
from rich.console import Console
from rich.table import Table
from rich.text import Text

from sprlcli import __version__, registry
from sprlcli.__main__ import INTERRUPTED_MESSAGE
from sprlcli.barycenter_cmd import barycenter
from sprlcli.cli_types import path
from sprlcli.enjoy_cmd import enjoy
from sprlcli.errors import (
    EXIT_INTERRUPTED,
    ConfigError,
    Interrupted,
    PluginError,
    SprlError,
    TrainingDiverged,
    UsageError,
)
from sprlcli.limits import MAX_EVAL_EPISODES
from sprlcli.output import emit, json_guard
from sprlcli.reproduce_cmd import report, reproduce

if TYPE_CHECKING:
    pass

# One line: typer's rich help keeps a docstring's single newlines and wraps as well.
EXIT_CODES_HELP = (
    "Exit codes: 0 ok; 1 runtime failure; 2 usage; 3 config or input error; "
    "4 plugin error; 5 runs completed but a paper claim failed; 130 interrupted (the last "
    "checkpoint is kept; resume with --resume)."
)


def _click_exceptions(name: str) -> tuple[type[BaseException], ...]:
    """``name`` from click and from the copy of click that newer typers vendor (their
    ``Abort`` lives in ``typer.exceptions``).

    typer >= 0.29 no longer depends on click, so click is there only when another
    package (ray, wandb) brings it: neither copy may be assumed.
    """
    found: list[type[BaseException]] = []
    # typer 0.29's vendored click raises typer.exceptions.Abort, not one of its own.
    for module in ("click.exceptions", "typer._click.exceptions", "typer.exceptions"):
        try:
            exceptions = importlib.import_module(module)
        except ImportError:
            continue
        cls = getattr(exceptions, name, None)
        if cls is not None and cls not in found:
            found.append(cls)
    return tuple(found)


CLICK_USAGE_ERRORS = _click_exceptions("UsageError")
CLICK_ABORTS = _click_exceptions("Abort")
INTERRUPTS: tuple[type[BaseException], ...] = (*CLICK_ABORTS, KeyboardInterrupt)


app = typer.Typer(
    help="Curriculum reinforcement learning: self-paced RL, baselines and the paper's "
    "experiments.\n\n" + EXIT_CODES_HELP,
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
)
plugins_app = typer.Typer(help="List and check installed env, agent and curriculum plugins.")
app.add_typer(plugins_app, name="plugins")

out = Console()
err = Console(stderr=True, soft_wrap=True)
_STATE = {"debug": bool(os.environ.get("SPRL_DEBUG"))}


def _version(value: bool) -> None:
    if value:
        out.print(f"sprl {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    debug: Annotated[bool, typer.Option("--debug", help="Show tracebacks on errors.")] = False,
    version: Annotated[
        bool, typer.Option("--version", callback=_version, is_eager=True, help="Print the version.")
    ] = False,
) -> None:
    if debug:
        _STATE["debug"] = True


# --------------------------------------------------------------------------- train


def _plugin_names(kind: str) -> str:
    """Installed plugin names of ``kind`` for help texts (entry-point metadata, no imports)."""
    return ", ".join(info.name for info in registry.list_plugins(kind)) or "none installed"


# Defaults of sprlcli.config.TrainSection, repeated for help texts (cli.py does not import the
# config module at start-up; tests/test_watching.py checks that the two agree).
HELP_DEFAULTS = {"seed": 0, "iterations": 200, "eval_every": 5, "checkpoint_every": 1}


@app.command()
@json_guard
def train(
    env: Annotated[
        str | None,
        typer.Option(help=f"Env plugin: {_plugin_names('envs')}. \\[default: point_mass]"),
    ] = None,
    target: Annotated[
        str | None,
        typer.Option(
            help="Named target distribution mu (per env: sprl plugins show ENV). "
            "\\[default: the env's]"
        ),
    ] = None,
    agent: Annotated[
        str | None,
        typer.Option(help=f"Agent plugin: {_plugin_names('agents')}. \\[default: the env's]"),
    ] = None,
    curriculum: Annotated[
        str | None,
        typer.Option(help=f"Curriculum plugin: {_plugin_names('curricula')}. \\[default: default]"),
    ] = None,
    seed: Annotated[
        int | None,
        typer.Option(help=f"Root of the run's seed tree. \\[default: {HELP_DEFAULTS['seed']}]"),
    ] = None,
    iterations: Annotated[
        int | None,
        typer.Option(help=f"Curriculum iterations. \\[default: {HELP_DEFAULTS['iterations']}]"),
    ] = None,
    steps_per_iteration: Annotated[
        int | None,
        typer.Option(help="n_step env steps per iteration. \\[default: the env's n_step]"),
    ] = None,
    n_envs: Annotated[
        int | None,
        typer.Option(
            help="Envs stepped together (must divide the steps per iteration). \\[default: PPO "
            "32 or 16, whichever divides n_step and leaves each env a full episode; else 8]"
        ),
    ] = None,
    n_offset: Annotated[
        int | None,
        typer.Option(help="Iterations before the first curriculum update. \\[default: the env's]"),
    ] = None,
    eval_every: Annotated[
        int | None,
        typer.Option(
            help="Iterations between evaluations on the target (0: only the last). "
            f"\\[default: {HELP_DEFAULTS['eval_every']}]"
        ),
    ] = None,
    eval_episodes: Annotated[
        int | None,
        typer.Option(help="Episodes per evaluation. \\[default: the env's protocol]"),
    ] = None,
    eval_target: Annotated[
        list[str] | None,
        typer.Option(
            "--eval-target",
            help="Also evaluate on this named target of the env, with the contexts a run on it "
            "would draw (columns eval_TARGET_METRIC); repeatable.",
        ),
    ] = None,
    checkpoint_every: Annotated[
        int | None,
        typer.Option(
            help=f"Iterations between checkpoints. \\[default: {HELP_DEFAULTS['checkpoint_every']}]"
        ),
    ] = None,
    device: Annotated[
        str | None,
        typer.Option(
            help="Torch device of the agent: cpu, cuda, cuda:N or auto; an absent device is an "
            "error. \\[default: cpu]"
        ),
    ] = None,
    logger: Annotated[
        str | None,
        typer.Option(
            "--logger",
            help="Where metrics go, comma separated: csv (metrics.csv, always written), "
            "tensorboard (RUN/tensorboard), wandb (W&B; WANDB_MODE=offline works). "
            "\\[default: csv]",
        ),
    ] = None,
    config: Annotated[
        Path | None, typer.Option(help="YAML config; flags override it.", parser=path)
    ] = None,
    set_: Annotated[
        list[str] | None,
        typer.Option(
            "--set",
            help="Override any parameter: agent.learning_rate=1e-4 (repeatable; names: sprl "
            "plugins show NAME).",
        ),
    ] = None,
    out_dir: Annotated[
        Path | None,
        typer.Option(
            "--out",
            help="Run directory. \\[default: runs/ENV-TARGET-CURRICULUM-seedN]",
            parser=path,
        ),
    ] = None,
    resume: Annotated[
        Path | None, typer.Option(help="Continue the run in this directory.", parser=path)
    ] = None,
    overwrite: Annotated[bool, typer.Option(help="Replace an existing run directory.")] = False,
    print_config: Annotated[
        bool,
        typer.Option(
            "--print-config", help="Print the resolved config (YAML) and exit; writes nothing."
        ),
    ] = False,
    json_out: Annotated[
        bool,
        typer.Option(
            "--json",
            help="Print the final metrics as JSON; stdout then carries only that JSON.",
        ),
    ] = False,
) -> None:
    """Train an agent with a curriculum (Algorithm 1) into a run directory.

    Progress goes to stderr: a bar on a terminal, else one line per iteration.
    """
    from sprlcli import config as cfgmod
    from sprlcli.progress import budget_line, make_display
    from sprlcli.start import resolve_config, run_flags, start_run
    from sprlcli.training import train as run_training

    flags = run_flags(
        env,
        target,
        agent,
        curriculum,
        seed=seed,
        iterations=iterations,
        steps_per_iteration=steps_per_iteration,
        n_envs=n_envs,
        n_offset=n_offset,
        eval_every=eval_every,
        eval_episodes=eval_episodes,
        eval_targets=eval_target or None,
        checkpoint_every=checkpoint_every,
        device=device,
        loggers=logger,
    )
    if resume is not None:
        from sprlcli.resume import prepare_resume

        given = [v for k, v in flags.items() if k not in ("train.iterations", "train.device")]
        if any(v is not None for v in [*given, config, out_dir]) or set_ or overwrite:
            raise UsageError(
                "--resume continues a run with its saved config; only --iterations (to extend "
                "the run) and --device (to continue on another machine) may be given with it."
            )
        if print_config:
            raise UsageError(
                f"--print-config shows a new run's config; a run's own is {resume}/config.yaml."
            )
        run, cfg, session = prepare_resume(resume, iterations, sys.argv, device=device)
        for note in run.notes:
            err.print(Text(f"note: {note}"), soft_wrap=True)
        if session is None:
            run.unlock()  # nothing to train; in-process callers may open the run again
            err.print(f"{run.path} is already complete.")
            if json_out:
                emit(json.dumps({"run_dir": str(run.path), "final": _final_from_csv(run)}))
            return
    else:
        cfg = resolve_config(config, flags, set_ or [], "the command line")
        if print_config:
            emit(cfgmod.to_yaml(cfg))
            return
        run, session = start_run(cfg, out_dir, overwrite, sys.argv)
    err.print(
        Text(f"run directory {run.path}: {budget_line(cfg, session.iteration)}"),
        soft_wrap=True,
    )
    from sprlcli.threads import oversubscription_note

    if (threads_note := oversubscription_note(cfg.train.threads)) is not None:
        err.print(Text(f"note: {threads_note}"), soft_wrap=True)
    try:
        # With --json, stderr gets plain lines too: a script that captures it reads lines,
        # not a redrawn bar.
        with make_display(err, bar=err.is_terminal and not json_out) as progress:
            session = run_training(cfg, run, on_event=progress.event, session=session)
    except KeyboardInterrupt:
        # The checkpoint, not the last row: an iteration's row exists before its checkpoint
        # is written, and checkpoint_every may skip iterations.
        done = run.iterations_done()
        raise Interrupted(
            f"interrupted; {run.path} keeps its last checkpoint (iteration {done} of "
            f"{cfg.train.iterations}). Continue with `sprl train --resume {run.path}`."
        ) from None
    except TrainingDiverged as exc:
        latest = run.latest_checkpoint()
        kept = (
            f"{run.path} keeps its last good checkpoint, {latest.name}."
            if latest is not None
            else f"{run.path} has no checkpoint yet."
        )
        raise TrainingDiverged(f"{exc.message} {kept}") from None
    final = session.rows[-1] if session.rows else {}
    if json_out:
        emit(json.dumps({"run_dir": str(run.path), "final": jsonable(final)}))
    else:
        _print_row_table(final, f"final iteration of {run.path}")


def _final_from_csv(run) -> dict[str, Any]:
    """The last metrics.csv row with numbers typed (integers stay integers) for JSON."""
    rows = run.read_metrics()
    return {k: _typed(v) for k, v in rows[-1].items()} if rows else {}


def _typed(text: str) -> int | float | str | None:
    if text in ("", None):
        return None
    for kind in (int, float):
        try:
            value = kind(text)
        except ValueError:
            continue
        return jsonable(value)
    return text


def jsonable(obj: Any) -> Any:
    """``obj`` with NaN / inf floats as None, so ``--json`` output is valid JSON."""
    if isinstance(obj, dict):
        return {k: jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, (float, np.floating)):
        return float(obj) if np.isfinite(obj) else None
    if isinstance(obj, np.integer):
        return int(obj)
    return obj


def _print_row_table(row: dict[str, Any], title: str) -> None:
    table = Table(title=title)
    table.add_column("metric")
    table.add_column("value", justify="right")
    for k, v in row.items():
        table.add_row(k, f"{v:.4g}" if isinstance(v, float) else str(v))
    out.print(table)


# --------------------------------------------------------------------------- evaluate


@app.command()
@json_guard
def evaluate(
    run_dir: Annotated[
        Path, typer.Argument(help="A run directory written by sprl train.", parser=path)
    ],
    episodes: Annotated[
        int | None,
        typer.Option(
            min=1,
            max=MAX_EVAL_EPISODES,
            help="Episodes per target. \\[default: the run's train.eval_episodes]",
        ),
    ] = None,
    seed: Annotated[int, typer.Option(min=0, help="Seed of the evaluation contexts.")] = 0,
    target: Annotated[
        str | None,
        typer.Option(
            help="Evaluate on this target of the env only. \\[default: the run's target, then "
            "the env's extra targets]"
        ),
    ] = None,
    stochastic: Annotated[
        bool,
        typer.Option(
            "--stochastic", help="Sample the policy's actions instead of the deterministic ones."
        ),
    ] = False,
    checkpoint: Annotated[
        bool, typer.Option(help="Use the latest checkpoint even if a final model exists.")
    ] = False,
    json_out: Annotated[
        bool, typer.Option("--json", help="Print JSON instead of a table.")
    ] = False,
) -> None:
    """Evaluate a run's agent on its target (and the env's extra targets).

    Shows each metric's mean ± standard deviation over episodes and the standard error of
    the mean (s.e.).
    """
    from sprlcli.evaluate_run import evaluate_run

    results = evaluate_run(
        run_dir,
        episodes=episodes,
        seed=seed,
        use_checkpoint=checkpoint,
        target=target,
        stochastic=stochastic,
    )
    if json_out:
        emit(json.dumps(jsonable(results), indent=2))
        return
    title = f"evaluation of {run_dir} ({results['model']}, {results['policy']} policy)"
    table = Table(title=title)
    table.add_column("metric")
    names = list(results["targets"])
    for name in names:
        table.add_column(f"target {name}", justify="right")
    first = results["targets"][names[0]]
    for m in (k for k in first if k != "spread"):
        table.add_row(m, *[_metric_cell(results["targets"][n], m) for n in names])
    out.print(table)
    out.print("mean ± standard deviation over episodes (s.e.: standard error of the mean)")


def _metric_cell(res: dict[str, Any], metric: str) -> str:
    """'mean ± std (s.e. sem)' where the metric has a per-episode spread, else the value."""
    spread = res.get("spread", {}).get(metric)
    value = res[metric]
    if spread is None:
        return f"{value:.4g}" if isinstance(value, float) else str(value)
    std, sem = spread["std"], spread["sem"]
    if not np.isfinite(std):
        return f"{spread['mean']:.4g}"
    return f"{spread['mean']:.4g} ± {std:.3g} (s.e. {sem:.2g})"


# --------------------------------------------------------------------------- plugins


@plugins_app.command("list")
@json_guard
def plugins_list(
    json_out: Annotated[bool, typer.Option("--json", help="Print JSON.")] = False,
) -> None:
    """List plugins from entry-point metadata (nothing is imported)."""
    rows = [
        {
            "kind": registry.KIND_SINGULAR[kind],
            "name": info.name,
            "entry_point": info.value,
            "distribution": info.distribution,
            "version": info.version,
        }
        for kind in registry.GROUPS
        for info in registry.list_plugins(kind)
    ]
    if json_out:
        emit(json.dumps(rows, indent=2))
        return
    table = Table(title="sprl plugins")
    for col in ("kind", "name", "entry_point", "distribution", "version"):
        table.add_column(col)
    for r in rows:
        table.add_row(*[r[c] for c in ("kind", "name", "entry_point", "distribution", "version")])
    out.print(table)


@plugins_app.command("check")
@json_guard
def plugins_check(
    name: Annotated[str | None, typer.Argument(help="Check only this plugin.")] = None,
    json_out: Annotated[bool, typer.Option("--json", help="Print JSON.")] = False,
) -> None:
    """Import plugins and validate their contract; exit 4 if the named one is broken."""
    if name is not None:
        registry.named(name)  # an unknown name is an error with "did you mean"
    results = registry.check(name=name)
    if json_out:
        emit(
            json.dumps(
                [
                    {
                        "kind": registry.KIND_SINGULAR[r.info.kind],
                        "name": r.info.name,
                        "distribution": r.info.distribution,
                        "version": r.info.version,
                        "ok": r.ok,
                        "error": r.error,
                    }
                    for r in results
                ],
                indent=2,
            )
        )
    else:
        table = Table(title="plugin check")
        for col in ("kind", "name", "distribution", "status"):
            table.add_column(col)
        for r in results:
            status = "[green]ok[/]" if r.ok else "[red]broken[/]"
            table.add_row(
                registry.KIND_SINGULAR[r.info.kind], r.info.name, r.info.distribution, status
            )
        out.print(table)
    broken = [r for r in results if not r.ok]
    for r in broken:
        if name is None:
            err.print(Text(f"warning: {r.error}"), soft_wrap=True)
    if name is not None and broken:
        raise PluginError(broken[0].error or "broken plugin")


@plugins_app.command("show")
@json_guard
def plugins_show(
    name: Annotated[str, typer.Argument(help="An env, agent or curriculum (sprl plugins list).")],
    json_out: Annotated[bool, typer.Option("--json", help="Print JSON.")] = False,
) -> None:
    """A plugin's parameters (type, default, description); for an env also its targets,
    budget defaults and the paper's per-agent and per-curriculum hyperparameters."""
    from sprlcli.plugin_info import describe

    found = describe(name)
    if json_out:
        emit(json.dumps(jsonable(found), indent=2))
        return
    for d in found:
        _render_plugin(d)


def _short(value: Any, width: int = 60) -> str:
    text = value if isinstance(value, str) else json.dumps(jsonable(value))
    return text if len(text) <= width else text[: width - 3] + "..."


def _render_plugin(d: dict[str, Any]) -> None:
    out.print(
        Text.assemble(
            (f"{d['kind']} {d['name']}", "bold"), f"  ({d['entry_point']}, {d['distribution']})"
        )
    )
    if d["summary"]:
        out.print(Text(d["summary"]))
    table = Table(title=f"parameters (--set {d['set_prefix']}NAME=VALUE)", title_justify="left")
    for col in ("name", "type", "default", "description"):
        table.add_column(col, overflow="fold")
    for p in d["parameters"]:
        default = "(required)" if p["required"] else _short(p["default"], 40)
        # Text: a type such as list[int] or a "[default: ...]" would otherwise read as markup.
        table.add_row(*map(Text, (p["name"], p["type"], default, p["description"])))
    if d["parameters"]:
        out.print(table)
    else:
        out.print("parameters: none")
    if d.get("uses_target") is False:
        out.print(
            "target: never read; sprl reproduce trains one run per seed for all targets "
            "and evaluates it on each (shared runs)"
        )
    if d["kind"] != "env":
        return
    space = d["context_space"]
    bounds = ", ".join(
        f"{n} in [{lo:g}, {hi:g}]"
        for n, lo, hi in zip(space["names"], space["low"], space["high"], strict=True)
    )
    out.print(Text(f"contexts: {bounds}"))
    defaults = ", ".join(f"{k} {_short(v, 40)}" for k, v in d["defaults"].items())
    out.print(Text(f"defaults: {defaults}"))
    targets = Table(title="targets (--target NAME)", title_justify="left")
    for col in ("target", "distribution", "parameters"):
        targets.add_column(col, overflow="fold")
    for tname, dist in d["targets"].items():
        attrs = {k: v for k, v in dist.items() if k != "type"}
        targets.add_row(*map(Text, (tname, dist["type"], _short(attrs, 80))))
    out.print(targets)
    paper = Table(
        title="paper defaults (filled into a run's resolved config)", title_justify="left"
    )
    for col in ("plugin", "parameters"):
        paper.add_column(col, overflow="fold")
    for kind, key in (("agent", "agent_defaults"), ("curriculum", "curriculum_defaults")):
        for pname, params in d[key].items():
            paper.add_row(
                Text(f"{kind} {pname}"),
                Text(", ".join(f"{k}={_short(v, 40)}" for k, v in params.items())),
            )
    out.print(paper)


# --------------------------------------------------------------------------- render


@app.command()
def render(
    env: Annotated[str, typer.Argument(help="Env plugin to draw.")],
    out_path: Annotated[Path, typer.Option("--out", help="PNG to write.", parser=path)],
    contexts: Annotated[
        Path | None,
        typer.Option(help="Particle file (.npz/.npy/.csv) of contexts to draw.", parser=path),
    ] = None,
    context: Annotated[
        list[float] | None, typer.Option(help="One context to draw (repeat per dimension).")
    ] = None,
    set_: Annotated[
        list[str] | None,
        typer.Option("--set", help="Env parameter PATH=VALUE (nested ones dotted; repeatable)."),
    ] = None,
    title: Annotated[str, typer.Option(help="Figure title.")] = "",
    overwrite: Annotated[bool, typer.Option(help="Replace an existing --out file.")] = False,
) -> None:
    """Draw an env (and contexts, e.g. a run's curriculum snapshot) to a PNG."""
    from sprlcli import config as cfgmod
    from sprlcli.particles_io import check_writable

    if out_path.suffix.lower() != ".png":
        raise ConfigError(f"--out {out_path}: sprl render writes PNG files (use a .png name).")
    if contexts is not None and context:
        raise UsageError("give either --contexts or --context, not both.")
    if context and not all(math.isfinite(x) for x in context):
        raise ConfigError(f"--context {context}: every number must be finite.")
    check_writable(out_path, "--out", overwrite)
    env_cls = registry.load("envs", env)
    raw: dict[str, Any] = {}
    for item in set_ or []:
        path, value = cfgmod.parse_set(item)
        # PATH is inside the env's params (nested ones dotted); `sprl train`'s spelling,
        # env.PATH or env.params.PATH, means the same.
        if path[0] == "env":
            path = path[2:] if path[1:2] == ["params"] else path[1:]
        if not path:
            raise ConfigError(f"--set {item}: name an env parameter (PATH=VALUE).")
        cfgmod.apply_set(raw, ["env", "params", *path], value)
    params = cfgmod.validate_params(
        "envs", env, env_cls, raw.get("env", {}).get("params", {}), "--set"
    )
    with registry.building("envs", env):
        plugin = env_cls.from_params(params)
    dim = plugin.context_space.dim
    pts = None
    if contexts is not None:
        from sprlcli.particles_io import read_particles

        pts = read_particles(contexts).particles
        where = str(contexts)
    elif context:
        pts = np.asarray(context, dtype=float)[None]
        where = "--context"
    if pts is not None and pts.shape[1] != dim:
        raise ConfigError(
            f"{where} holds {pts.shape[1]}-D contexts but env '{env}' has {dim}-D contexts "
            f"({', '.join(plugin.context_space.names)})."
        )
    from sprlcli.atomic import AtomicPath

    try:
        # The suffix: the plugin's writer picks the format by the file name's extension.
        with AtomicPath(out_path, suffix=".png") as tmp:
            plugin.render(str(tmp), pts, title)
    except NotImplementedError as exc:
        raise ConfigError(f"env '{env}' cannot render: {exc}") from None
    err.print(f"wrote {out_path}")


# The commands of their own modules (imported at the top: an import error there fails every
# command loudly rather than hiding one). Their bodies import the library, so --help is fast.
app.command("enjoy")(json_guard(enjoy))
app.command("barycenter")(json_guard(barycenter))
app.command("reproduce")(json_guard(reproduce))
app.command("report")(json_guard(report))


# --------------------------------------------------------------------------- entry point


def main(argv: list[str] | None = None) -> None:
    """Console entry point: maps errors to one paragraph and a documented exit code."""
    args = list(sys.argv[1:] if argv is None else argv)
    if "--debug" in args:
        _STATE["debug"] = True
    try:
        rv = app(args=args, prog_name="sprl", standalone_mode=False)
    except CLICK_USAGE_ERRORS as exc:
        # click's UsageError (from either copy of click) can show itself; _click_exceptions
        # finds the classes at run time, so the type checker knows only that they are errors.
        exc.show(file=sys.stderr)  # type: ignore[attr-defined]
        sys.exit(2)
    except INTERRUPTS:
        err.print(INTERRUPTED_MESSAGE)
        sys.exit(EXIT_INTERRUPTED)
    except SprlError as exc:
        if _STATE["debug"]:
            import traceback

            traceback.print_exc()
        err.print(Text.assemble(("error: ", "bold red"), exc.message), soft_wrap=True)
        sys.exit(exc.exit_code)
    except Exception as exc:
        if _STATE["debug"]:
            raise
        msg = f"{type(exc).__name__}: {exc}\n(unexpected failure; rerun with --debug for details)"
        err.print(Text.assemble(("error: ", "bold red"), msg), soft_wrap=True)
        sys.exit(1)
    if rv == EXIT_INTERRUPTED:
        # Newer typers (0.29) turn a Ctrl-C inside a command into a silent exit code 130 (older
        # ones raise Abort, handled above); no sprl command returns 130 itself.
        err.print(INTERRUPTED_MESSAGE)
    sys.exit(rv if isinstance(rv, int) else 0)
