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

import os
from pathlib import Path
from typing import Any

from sprlcli import config as cfgmod
from sprlcli.config import RunConfig
from sprlcli.errors import ConfigError
from sprlcli.runs import RunDir
from sprlcli.training import Session


def prepare_resume(
    path, iterations: int | None, argv: list[str], device: str | None = None
) -> tuple[RunDir, RunConfig, Session | None]:
    """The run, its (possibly extended) config and a restored session (None: already complete).

    ``device`` continues the run on another torch device than its config names (a run started
    on a GPU machine, resumed on a laptop); the config file keeps the device it was started
    on, and ``meta.json``'s resume entry records the one used.

    The run stays locked (:meth:`RunDir.lock`) until ``run.unlock()`` or the process ends (on
    an error it is unlocked again); ``run.notes`` says what the user should know (e.g. a
    LATEST that pointed nowhere and was ignored).
    """
    run = RunDir.open(path).lock()
    try:
        return _prepare_locked(run, iterations, argv, device)
    except BaseException:
        run.unlock()  # nothing was written; let the next attempt (or a library caller) lock it
        raise


def _prepare_locked(
    run: RunDir, iterations: int | None, argv: list[str], device: str | None
) -> tuple[RunDir, RunConfig, Session | None]:
    run.read_meta()  # refuse now a meta.json that record_resume could not append to
    where = str(run.config_path)
    saved = run.read_config()
    started_on = saved.train.device
    if device is not None:
        train = saved.train.model_copy(update={"device": device})
        saved = saved.model_copy(update={"train": train})
        where = f"{where}, with --device {device}"
    try:
        cfg = cfgmod.resolve(saved, where)
    except ConfigError as exc:
        if device is None and "train.device" in exc.message:
            here = cfgmod.resolve_device("auto", where)  # cuda where this machine has one
            raise ConfigError(
                f"{exc.message} To continue the run on this machine, add --device to the "
                f"resume: `sprl train --resume {run.path} --device {here}`."
            ) from None
        raise
    if iterations is not None:
        data = cfg.model_dump(mode="json")
        data["train"]["iterations"] = iterations
        cfg = cfgmod.validate(data, "--iterations")
    ckpt = run.latest_checkpoint()
    if ckpt is None and run.latest_pointer.exists():
        # A LATEST that names nothing usable: retraining from 0 would silently drop the run.
        raise ConfigError(
            f"{run.notes[-1] if run.notes else 'checkpoints/LATEST is broken.'} Nothing was "
            f"changed. Start the run again with `sprl train ... --out {run.path} --overwrite`."
        )
    state = run.load_state(ckpt) if ckpt is not None else None
    done = state["iteration"] if state is not None else 0
    if ckpt is not None and state is not None:
        refuse_changed_config(run, ckpt.name, state, cfg)
    if cfg.train.iterations < done:
        raise ConfigError(
            f"{run.path} has {done} finished iterations; --iterations {cfg.train.iterations} "
            "would shorten it. Give at least as many iterations as are done."
        )
    if run.is_complete and done == cfg.train.iterations:
        # Nothing to train, but the checkpoint is the truth: a metrics.csv or updates.jsonl
        # deleted or emptied since the run completed is written again from it.
        repaired = []
        if state is not None and run.repair_metrics(state["rows"]):
            repaired.append(("metrics.csv", "metrics"))
        if state is not None and run.repair_updates(state["updates"]):
            repaired.append(("updates.jsonl", "curriculum updates"))
        for name, what in repaired:
            run.notes.append(
                f"{run.path / name} did not hold the run's {what}; it was written again from "
                "the last checkpoint."
            )
        return run, cfg, None
    if not os.access(run.path, os.W_OK | os.X_OK):
        raise ConfigError(
            f"{run.path} is read-only, so the run cannot continue there. Nothing was changed. "
            "Copy the run folder somewhere writable and resume the copy."
        )
    session = Session.build(cfg)
    session.restore(run)
    # All checks passed: now the run directory may change.
    if iterations is not None:
        # The extended config; a --device of this resume stays out of it (see above).
        kept = cfg.train.model_copy(update={"device": started_on})
        run.write_config(cfg.model_copy(update={"train": kept}))
    run.reopen()
    run.remove_temporaries()
    run.record_resume(argv, done, device=cfg.train.device)
    return run, cfg, session


def refuse_changed_config(
    run: RunDir,
    checkpoint: str,
    state: dict[str, Any],
    cfg: RunConfig,
    resolved: bool = True,
) -> None:
    """A ConfigError if ``cfg`` (the run's config.yaml) differs from the settings the
    checkpoint was trained with (:func:`config.trained_settings`; older checkpoints, which
    lack them, pass): resuming or evaluating it would build another run around its weights.
    ``resolved=False``: ``cfg`` is config.yaml as stored, which may lack plugin parameters
    added since it was written; only the keys it has are compared."""
    trained = state.get("settings")
    if trained is None:
        return
    now = cfgmod.trained_settings(cfg)
    added = cfgmod.settings_added(trained, now) if resolved else []
    if added:
        run.notes.append(
            f"{checkpoint} was trained with settings that lack {', '.join(added)}; the run "
            "continues with these values (a parameter a plugin gained since, at its default, "
            "or one added to config.yaml): check that they train as the run did."
        )
    drift = cfgmod.settings_drift(trained, now, missing_ok=not resolved)
    if drift:
        more = f"; and {len(drift) - 4} more" if len(drift) > 4 else ""
        raise ConfigError(
            f"{run.config_path} is not the config this run's checkpoint {checkpoint} was "
            f"trained with ({'; '.join(drift[:4])}{more}): it was edited or cut short since "
            "sprl wrote it. Nothing was changed. Put the trained values back, or start a new "
            "run with the new config."
        )


def check_stored_config(run: RunDir, cfg: RunConfig, checkpoint: Path | None) -> None:
    """:func:`refuse_changed_config` for commands that read a run (evaluate, enjoy): against
    ``checkpoint``, the one whose policy is loaded, else the latest. A checkpoint whose state
    cannot be read is not this check's to report (the final model may be intact)."""
    ckpt = checkpoint if checkpoint is not None else run.latest_checkpoint()
    if ckpt is None:
        return
    try:
        state = run.load_state(ckpt)
    except ConfigError:
        return
    refuse_changed_config(run, ckpt.name, state, cfg, resolved=False)
