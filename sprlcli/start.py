"""Starting a new run from a resolved config: build the session, then the run directory.

``sprl train`` and ``sprl.train`` both start runs here, so a run started from Python is the
same as one started from the command line. The session is built before the run directory is
created, so a config that fails to build (an env that cannot be constructed, an agent that
refuses its parameters) leaves nothing on disk.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from sprlcli.config import RunConfig
from sprlcli.runs import RunDir


def default_run_dir(cfg: RunConfig) -> Path:
    """``runs/ENV-TARGET-CURRICULUM-seedN`` under the working directory."""
    return (
        Path("runs") / f"{cfg.env.name}-{cfg.env.target}-{cfg.curriculum.name}-seed{cfg.train.seed}"
    )


def start_run(
    cfg: RunConfig, out: Path | None, overwrite: bool, argv: list[str]
) -> tuple[RunDir, Any]:
    """The new run directory of the resolved ``cfg`` and its built ``training.Session``.

    ``out`` defaults to :func:`default_run_dir`; ``argv`` is recorded in meta.json. The run
    directory is locked (:meth:`RunDir.lock`: one writer at a time) until ``run.unlock()`` or
    the process ends.
    """
    from sprlcli.training import Session  # torch and SB3: only once a run really starts

    path = Path(out) if out is not None else default_run_dir(cfg)
    RunDir.check_free(path, overwrite)
    session = Session.build(cfg)
    run = RunDir.create(path, cfg, argv, overwrite=overwrite, lock=True)
    return run, session
