"""Continuing a run directory (``sprl train --resume RUN [--iterations N]``).

Everything that can fail is checked before anything is written: the run is locked (one writer
at a time), the saved config must still resolve (its plugins load), the last checkpoint must
load into a freshly built session, and an extension must not ask for fewer iterations than are
done (nor zero). Only then is the config rewritten (for an extension), the stale final model
and any temporaries a kill left removed, and the resume recorded in ``meta.json``.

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
from sprlcli.atomic import atomic_write
from sprlcli.config import RunConfig
from sprlcli.errors import ConfigError
from sprlcli.runs import RunDir, package_versions
from sprlcli.training import Session


def prepare_resume(
    path, iterations: int | None, argv: list[str]
) -> tuple[RunDir, RunConfig, Session | None]:
    """The run, its (possibly extended) config and a restored session (None: already complete).

    The run stays locked (:meth:`RunDir.lock`) until ``run.unlock()`` or the process ends (on
    an error it is unlocked again); ``run.notes`` says what the user should know (e.g. a
    LATEST that pointed nowhere and was ignored).
    """
    run = RunDir.open(path).lock()
    try:
        return _prepare_locked(run, iterations, argv)
    except BaseException:
        run.unlock()  # nothing was written; let the next attempt (or a library caller) lock it
        raise


def _prepare_locked(
    run: RunDir, iterations: int | None, argv: list[str]
) -> tuple[RunDir, RunConfig, Session | None]:
    where = str(run.config_path)
    cfg = cfgmod.resolve(run.read_config(), where)
    if iterations is not None:
        data = cfg.model_dump(mode="json")
        data["train"]["iterations"] = iterations
        cfg = cfgmod.validate(data, "--iterations")
    ckpt = run.latest_checkpoint()
    if ckpt is None and (run.checkpoints / "LATEST").exists():
        # A LATEST that names nothing usable: retraining from 0 would silently drop the run.
        raise ConfigError(
            f"{run.notes[-1] if run.notes else 'checkpoints/LATEST is broken.'} Nothing was "
            f"changed. Start the run again with `sprl train ... --out {run.path} --overwrite`."
        )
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
        atomic_write(run.config_path, cfgmod.to_yaml(cfg))
    (run.path / "COMPLETE").unlink(missing_ok=True)
    shutil.rmtree(run.final_model.parent, ignore_errors=True)
    run.remove_temporaries()
    record_resume(run, argv, done)
    return run, cfg, session


def record_resume(run: RunDir, argv: list[str], done: int) -> None:
    """Append this resume (command, iteration, package versions and changes) to meta.json."""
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
    atomic_write(meta_path, json.dumps(meta, indent=2))
