"""The ``sprl`` command line: parse, call the library, render. No logic lives here."""

from __future__ import annotations

import difflib
import json
import os
import sys
from pathlib import Path
from typing import Annotated, Any

import click
import numpy as np
import typer
from rich.console import Console
from rich.table import Table
from rich.text import Text

from sprlcli import __version__, registry
from sprlcli.__main__ import INTERRUPTED_MESSAGE
from sprlcli.errors import (
    EXIT_INTERRUPTED,
    ConfigError,
    Interrupted,
    PluginError,
    SprlError,
    TrainingDiverged,
    UsageError,
)

EXIT_CODES_HELP = """Exit codes: 0 ok; 1 runtime failure; 2 usage; 3 config or input error;
4 plugin error; 5 runs completed but a paper claim failed; 130 interrupted (the last
checkpoint is kept; resume with --resume)."""


def _click_exceptions(name: str) -> tuple[type[BaseException], ...]:
    """``name`` from click and from the copy of click that newer typers vendor."""
    found = [getattr(click.exceptions, name)]
    try:
        from typer._click import exceptions as vendored  # typer >= 0.25 ships its own click
    except ImportError:
        pass
    else:
        if hasattr(vendored, name):
            found.append(getattr(vendored, name))
    return tuple(found)


CLICK_USAGE_ERRORS = _click_exceptions("UsageError")
CLICK_ABORTS = _click_exceptions("Abort")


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


@app.command()
def train(
    env: Annotated[str | None, typer.Option(help="Env plugin (sprl plugins list).")] = None,
    target: Annotated[str | None, typer.Option(help="Named target distribution mu.")] = None,
    agent: Annotated[str | None, typer.Option(help="Agent plugin (default: the env's).")] = None,
    curriculum: Annotated[str | None, typer.Option(help="Curriculum plugin.")] = None,
    seed: Annotated[int | None, typer.Option(help="Root of the run's seed tree.")] = None,
    iterations: Annotated[int | None, typer.Option(help="Curriculum iterations.")] = None,
    steps_per_iteration: Annotated[int | None, typer.Option(help="n_step env steps.")] = None,
    n_envs: Annotated[int | None, typer.Option(help="Envs stepped together.")] = None,
    config: Annotated[Path | None, typer.Option(help="YAML config; flags override it.")] = None,
    set_: Annotated[
        list[str] | None,
        typer.Option(
            "--set", help="Override any parameter: agent.learning_rate=1e-4 (repeatable)."
        ),
    ] = None,
    out_dir: Annotated[Path | None, typer.Option("--out", help="Run directory.")] = None,
    resume: Annotated[Path | None, typer.Option(help="Continue the run in this directory.")] = None,
    overwrite: Annotated[bool, typer.Option(help="Replace an existing run directory.")] = False,
    json_out: Annotated[
        bool, typer.Option("--json", help="Print the final metrics as JSON.")
    ] = False,
) -> None:
    """Train an agent with a curriculum (Algorithm 1) into a run directory."""
    from sprlcli import config as cfgmod
    from sprlcli.progress import TrainProgress
    from sprlcli.runs import RunDir
    from sprlcli.training import Session
    from sprlcli.training import train as run_training

    if resume is not None:
        from sprlcli.resume import prepare_resume

        given = [env, target, agent, curriculum, seed, steps_per_iteration, n_envs, config, out_dir]
        if any(v is not None for v in given) or set_ or overwrite:
            raise UsageError(
                "--resume continues a run with its saved config; only --iterations may be "
                "given with it (to extend the run)."
            )
        run, cfg, session = prepare_resume(resume, iterations, sys.argv)
        for note in run.notes:
            err.print(Text(f"note: {note}"), soft_wrap=True)
        if session is None:
            err.print(f"{run.path} is already complete.")
            return
    else:
        file_data = cfgmod.load_yaml(config) if config else {}
        flags = {
            "env.name": env,
            "env.target": target,
            "agent.name": agent,
            "curriculum.name": curriculum,
            "train.seed": seed,
            "train.iterations": iterations,
            "train.steps_per_iteration": steps_per_iteration,
            "train.n_envs": n_envs,
        }
        where = f"{config}" if config else "the command line"
        raw = cfgmod.build_raw(file_data, flags, set_ or [])
        cfg = cfgmod.resolve(cfgmod.validate(raw, where), where)
        path = out_dir or _default_run_dir(cfg)
        RunDir.check_free(path, overwrite)
        session = Session.build(cfg)
        run = RunDir.create(path, cfg, sys.argv, overwrite=overwrite, lock=True)
    show = not json_out and err.is_terminal
    try:
        with TrainProgress(err, enabled=show) as progress:
            if not json_out:
                err.print(f"run directory: {run.path}")
            session = run_training(cfg, run, on_event=progress.event, session=session)
    except KeyboardInterrupt:
        done = session.rows[-1]["iteration"] if session.rows else 0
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
        print(json.dumps({"run_dir": str(run.path), "final": jsonable(final)}))
    else:
        _print_row_table(final, f"final iteration of {run.path}")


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


def _default_run_dir(cfg) -> Path:
    return (
        Path("runs") / f"{cfg.env.name}-{cfg.env.target}-{cfg.curriculum.name}-seed{cfg.train.seed}"
    )


def _print_row_table(row: dict[str, Any], title: str) -> None:
    table = Table(title=title)
    table.add_column("metric")
    table.add_column("value", justify="right")
    for k, v in row.items():
        table.add_row(k, f"{v:.4g}" if isinstance(v, float) else str(v))
    out.print(table)


# --------------------------------------------------------------------------- evaluate


@app.command()
def evaluate(
    run_dir: Annotated[Path, typer.Argument(help="A run directory written by sprl train.")],
    episodes: Annotated[int | None, typer.Option(min=1, help="Episodes per target.")] = None,
    seed: Annotated[int, typer.Option(help="Seed of the evaluation contexts.")] = 0,
    checkpoint: Annotated[
        bool, typer.Option(help="Use the latest checkpoint even if a final model exists.")
    ] = False,
    json_out: Annotated[
        bool, typer.Option("--json", help="Print JSON instead of a table.")
    ] = False,
) -> None:
    """Evaluate a run's agent on its target (and the env's extra targets)."""
    from sprlcli.evaluate_run import evaluate_run

    results = evaluate_run(run_dir, episodes=episodes, seed=seed, use_checkpoint=checkpoint)
    if json_out:
        print(json.dumps(jsonable(results), indent=2))
        return
    table = Table(title=f"evaluation of {run_dir} ({results['model']})")
    table.add_column("metric")
    names = list(results["targets"])
    for name in names:
        table.add_column(f"target {name}", justify="right")
    for m in next(iter(results["targets"].values())):
        table.add_row(m, *[f"{results['targets'][n][m]:.4g}" for n in names])
    out.print(table)


# --------------------------------------------------------------------------- plugins


@plugins_app.command("list")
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
        print(json.dumps(rows, indent=2))
        return
    table = Table(title="sprl plugins")
    for col in ("kind", "name", "entry_point", "distribution", "version"):
        table.add_column(col)
    for r in rows:
        table.add_row(*[r[c] for c in ("kind", "name", "entry_point", "distribution", "version")])
    out.print(table)


@plugins_app.command("check")
def plugins_check(
    name: Annotated[str | None, typer.Argument(help="Check only this plugin.")] = None,
    json_out: Annotated[bool, typer.Option("--json", help="Print JSON.")] = False,
) -> None:
    """Import plugins and validate their contract; exit 4 if the named one is broken."""
    if name is not None:
        every = [info.name for kind in registry.GROUPS for info in registry.list_plugins(kind)]
        if name not in every:
            close = difflib.get_close_matches(name, every, n=1)
            hint = f" Did you mean '{close[0]}'?" if close else ""
            raise PluginError(
                f"no plugin named '{name}' in any group ({', '.join(registry.GROUPS.values())})."
                f"{hint} `sprl plugins list` shows all plugins."
            )
    results = registry.check(name=name)
    if json_out:
        print(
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


# --------------------------------------------------------------------------- render


@app.command()
def render(
    env: Annotated[str, typer.Argument(help="Env plugin to draw.")],
    out_path: Annotated[Path, typer.Option("--out", help="PNG to write.")],
    contexts: Annotated[
        Path | None, typer.Option(help="Particle file (.npz/.npy/.csv) of contexts to draw.")
    ] = None,
    context: Annotated[
        list[float] | None, typer.Option(help="One context to draw (repeat per dimension).")
    ] = None,
    set_: Annotated[
        list[str] | None, typer.Option("--set", help="Env parameter PATH=VALUE.")
    ] = None,
    title: Annotated[str, typer.Option(help="Figure title.")] = "",
) -> None:
    """Draw an env (and contexts, e.g. a run's curriculum snapshot) to a PNG."""
    import tempfile

    from sprlcli import config as cfgmod

    if out_path.suffix.lower() != ".png":
        raise ConfigError(f"--out {out_path}: sprl render writes PNG files (use a .png name).")
    if not out_path.parent.is_dir():
        raise ConfigError(f"--out {out_path}: the folder {out_path.parent} does not exist.")
    env_cls = registry.load("envs", env)
    raw: dict[str, Any] = {}
    for item in set_ or []:
        path, value = cfgmod.parse_set(item)
        raw[path[-1]] = value
    params = cfgmod.validate_params("envs", env, env_cls, raw, "--set")
    plugin = env_cls(env_cls.Params.model_validate(params))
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
    fd, tmp = tempfile.mkstemp(dir=out_path.parent, prefix=f".{out_path.stem}.", suffix=".png")
    os.close(fd)
    try:
        plugin.render(tmp, pts, title)
        os.replace(tmp, out_path)
    except NotImplementedError as exc:
        raise ConfigError(f"env '{env}' cannot render: {exc}") from None
    finally:
        Path(tmp).unlink(missing_ok=True)
    err.print(f"wrote {out_path}")


def _register_optional_commands() -> None:
    """Commands whose modules land separately (barycenter, reproduce, report)."""
    try:
        from sprlcli.barycenter_cmd import barycenter
    except ImportError:
        pass
    else:
        app.command("barycenter")(barycenter)
    try:
        from sprlcli.reproduce_cmd import report, reproduce
    except ImportError:
        pass
    else:
        app.command("reproduce")(reproduce)
        app.command("report")(report)


_register_optional_commands()


# --------------------------------------------------------------------------- entry point


def main(argv: list[str] | None = None) -> None:
    """Console entry point: maps errors to one paragraph and a documented exit code."""
    args = list(sys.argv[1:] if argv is None else argv)
    if "--debug" in args:
        _STATE["debug"] = True
    try:
        rv = app(args=args, prog_name="sprl", standalone_mode=False)
    except CLICK_USAGE_ERRORS as exc:
        exc.show(file=sys.stderr)
        sys.exit(2)
    except (*CLICK_ABORTS, KeyboardInterrupt):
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
