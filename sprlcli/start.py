"""Starting a new run: resolve its config, build the session, then the run directory.

``sprl train`` and ``sprl.train`` both start runs here, so a run started from Python is the
same as one started from the command line: :func:`run_flags` and :func:`resolve_config` make
the config the same way from a file, the named options and ``--set`` items, and
:func:`start_run` builds the session before the run directory is created, so a config that
fails to build (an env that cannot be constructed, an agent that refuses its parameters)
leaves nothing on disk.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from sprlcli import config as cfgmod
from sprlcli.config import RunConfig
from sprlcli.errors import ConfigError
from sprlcli.runs import CLI_WORDS, RunDir, Wording


def run_flags(
    env: str | None, target: str | None, agent: str | None, curriculum: str | None, **train: Any
) -> dict[str, Any]:
    """A new run's named options as dotted config paths (None: not given); ``train`` are
    fields of the train section (``seed=0`` is ``train.seed``)."""
    return {
        "env.name": env,
        "env.target": target,
        "agent.name": agent,
        "curriculum.name": curriculum,
        **{f"train.{name}": value for name, value in train.items()},
    }


def resolve_config(
    config: str | Path | Mapping[str, Any] | None,
    flags: Mapping[str, Any],
    sets: Sequence[str],
    where: str,
) -> RunConfig:
    """The resolved config of a new run: ``config`` (a YAML file, or a mapping in the schema),
    then ``flags`` (:func:`run_flags`), then ``--set`` items, validated and resolved against
    the plugins. Errors name the file, or ``where`` when the config is not one."""
    if isinstance(config, (str, Path)):
        file_data, where = cfgmod.load_yaml(Path(config)), str(config)
        if not file_data:  # most often the wrong file, or one cut short: not "the defaults"
            raise ConfigError(
                f"config file {config} sets nothing (it is empty or holds only comments); "
                "give a config with at least one section (env, agent, curriculum, train), or "
                "leave out --config to train with the defaults."
            )
    else:
        file_data = dict(config or {})
    raw = cfgmod.build_raw(file_data, dict(flags), list(sets), where)
    return cfgmod.resolve(cfgmod.validate(raw, where), where)


def default_run_dir(cfg: RunConfig) -> Path:
    """``runs/ENV-TARGET-CURRICULUM-seedN`` under the working directory."""
    return (
        Path("runs") / f"{cfg.env.name}-{cfg.env.target}-{cfg.curriculum.name}-seed{cfg.train.seed}"
    )


def start_run(
    cfg: RunConfig,
    out: Path | None,
    overwrite: bool,
    argv: list[str],
    words: Wording = CLI_WORDS,
) -> tuple[RunDir, Any]:
    """The new run directory of the resolved ``cfg`` and its built ``training.Session``.

    ``out`` defaults to :func:`default_run_dir`; ``argv`` is recorded in meta.json. The run
    directory is locked (:meth:`RunDir.lock`: one writer at a time) until ``run.unlock()`` or
    the process ends.
    """
    from sprlcli.training import Session  # torch and SB3: only once a run really starts

    path = Path(out) if out is not None else default_run_dir(cfg)
    RunDir.check_free(path, overwrite, words)
    session = Session.build(cfg)
    run = RunDir.create(path, cfg, argv, overwrite=overwrite, lock=True, words=words)
    return run, session
