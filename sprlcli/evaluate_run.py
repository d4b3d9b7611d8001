"""``sprl evaluate``: load a run's agent and evaluate it on its targets."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from sprlcli.errors import ConfigError, did_you_mean, excerpt
from sprlcli.evaluation import evaluate
from sprlcli.runs import RunDir
from sprlcli.training import Session


def evaluate_run(
    run_dir: Path,
    episodes: int | None = None,
    seed: int = 0,
    use_checkpoint: bool = False,
    target: str | None = None,
    stochastic: bool = False,
) -> dict[str, Any]:
    """Metrics per target: the run's target first, then the env's extra targets, or only
    ``target`` (any target the env names).

    Per target: the metrics of :meth:`EvalResult.metrics` (means) and ``spread``: mean, std
    and standard error over episodes of the per-episode metrics. ``stochastic`` samples the
    policy's actions instead of taking the protocol's (usually deterministic) ones.
    """
    run = RunDir.open(run_dir)
    cfg = run.read_config()
    cfg = cfg.model_copy(update={"train": cfg.train.model_copy(update={"n_envs": 1})})
    session = Session.build(cfg)
    try:
        ckpt = run.latest_checkpoint()
        # A run that is not complete (e.g. being extended) has no current final model.
        if run.final_model.exists() and run.is_complete and not use_checkpoint:
            _load(session, run.final_model)
            model = "final model"
        elif ckpt is not None:
            _load(session, ckpt / "agent.zip")
            model = f"checkpoint {ckpt.name}"
        else:
            raise ConfigError(f"{run_dir} has no final model and no checkpoint to evaluate.")
        protocol = session.env.evaluation()
        targets = session.env.targets()
        if target is not None:
            if target not in targets:
                raise ConfigError(
                    f"--target {target}: env '{cfg.env.name}' has no such target."
                    f"{did_you_mean(target, targets)} Allowed: {', '.join(targets)}."
                )
            names = [target]
        else:
            names = [cfg.env.target, *[n for n in protocol.extra_targets if n != cfg.env.target]]
        deterministic = protocol.deterministic and not stochastic
        results: dict[str, Any] = {
            "run_dir": str(run_dir),
            "model": model,
            "policy": "deterministic" if deterministic else "stochastic",
            "targets": {},
        }
        for j, name in enumerate(names):
            res = evaluate(
                session.env,
                lambda obs: session.agent.predict(obs, deterministic=deterministic),
                targets[name],
                protocol,
                np.random.default_rng([seed, j]),
                episodes=episodes or cfg.train.eval_episodes,
            )
            results["targets"][name] = {**res.metrics(), "spread": res.spread()}
        return results
    finally:
        session.vec.close()


def _load(session: Session, path: Path) -> None:
    try:
        session.agent.load(str(path))
    except Exception as exc:  # truncated or foreign zip: name the file instead of crashing
        raise ConfigError(
            f"{path} cannot be loaded as the run's agent ({type(exc).__name__}: "
            f"{excerpt(str(exc))}). Evaluate a checkpoint instead with --checkpoint, or train "
            "the run again."
        ) from None
