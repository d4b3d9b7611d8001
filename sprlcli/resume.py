"""Continuing a run directory (``sprl train --resume RUN [--iterations N]``).

Everything that can fail is checked before anything is written: the saved config must still
resolve (its plugins load), the last checkpoint must load into a freshly built session, and an
extension must not ask for fewer iterations than are done. Only then is the config rewritten
(for an extension), the stale final model removed, and the resume recorded in ``meta.json``.

A resumed run continues the same curves (iteration numbers, env steps, metrics rows, the
curriculum's state and RNG, the agent's weights, optimiser, step counter and replay buffer), but
the episodes that were in flight at the checkpoint are restarted, so its later numbers are a
statistically equivalent continuation, not a bit-identical one.
"""

from __future__ import annotations

import json
import shutil
import time

from sprlcli import config as cfgmod
from sprlcli.config import RunConfig
from sprlcli.errors import ConfigError
from sprlcli.runs import RunDir, atomic_write_text, package_versions
from sprlcli.training import Session


def prepare_resume(
    path, iterations: int | None, argv: list[str]
) -> tuple[RunDir, RunConfig, Session | None]:
    """The run, its (possibly extended) config and a restored session (None: already complete)."""
    run = RunDir.open(path)
    where = str(run.config_path)
    raw = cfgmod.load_yaml(run.config_path)
    cfg = cfgmod.resolve(cfgmod.validate(raw, where), where)
    if iterations is not None:
        cfg = cfg.model_copy(
            update={"train": cfg.train.model_copy(update={"iterations": iterations})}
        )
    ckpt = run.latest_checkpoint()
    done = run.load_state(ckpt)["iteration"] if ckpt is not None else 0
    if cfg.train.iterations < done:
        raise ConfigError(
            f"{run.path} has {done} finished iterations; --iterations {cfg.train.iterations} "
            "would shorten it. Give at least as many iterations as are done."
        )
    if run.is_complete and done == cfg.train.iterations:
        return run, cfg, None
    session = Session.build(cfg)
    session.restore(run)
    # All checks passed: now the run directory may change.
    if iterations is not None:
        atomic_write_text(run.config_path, cfgmod.to_yaml(cfg))
    (run.path / "COMPLETE").unlink(missing_ok=True)
    shutil.rmtree(run.final_model.parent, ignore_errors=True)
    _record_resume(run, argv, done)
    return run, cfg, session


def _record_resume(run: RunDir, argv: list[str], done: int) -> None:
    meta_path = run.path / "meta.json"
    try:
        meta = json.loads(meta_path.read_text())
    except (OSError, json.JSONDecodeError):
        meta = {}
    versions = package_versions()
    entry = {
        "command": argv,
        "from_iteration": done,
        "time": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "versions": versions,
    }
    changed = {k: (meta.get("versions", {}).get(k), v) for k, v in versions.items()}
    entry["versions_changed"] = {k: list(v) for k, v in changed.items() if v[0] not in (None, v[1])}
    meta.setdefault("resumes", []).append(entry)
    atomic_write_text(meta_path, json.dumps(meta, indent=2))
