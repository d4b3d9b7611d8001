"""``sprl evaluate``: load a run's agent and evaluate it on its targets."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from sprlcli.errors import ConfigError, did_you_mean
from sprlcli.evaluation import EvalResult, evaluate_targets, target_names
from sprlcli.resume import check_stored_config
from sprlcli.runs import RunDir
from sprlcli.training import Session

LOAD_HINT = "Evaluate a checkpoint instead with --checkpoint, or train the run again."
# Where the latest checkpoint is what failed, --checkpoint would load it again.
CHECKPOINT_HINT = "Train the run again (sprl evaluate reads only the latest checkpoint)."


def evaluate_run(
    run_dir: Path,
    episodes: int | None = None,
    seed: int = 0,
    use_checkpoint: bool = False,
    target: str | None = None,
    stochastic: bool = False,
) -> dict[str, Any]:
    """Metrics per target: the run's target first, then the env's extra targets and the
    run's ``train.eval_targets``, or only ``target`` (any target the env names).

    Per target: the metrics of :meth:`EvalResult.metrics` (means) and ``spread``: mean, std
    and standard error over episodes of the per-episode metrics. ``stochastic`` samples the
    policy's actions instead of taking the protocol's (usually deterministic) ones.
    """
    run = RunDir.open(run_dir)
    cfg = run.read_config()
    check_stored_config(run, cfg, None)
    cfg = cfg.model_copy(update={"train": cfg.train.model_copy(update={"n_envs": 1})})
    session = Session.build(cfg)
    try:
        ckpt = run.latest_checkpoint()
        # A run that is not complete (e.g. being extended) has no current final model.
        if run.final_model.exists() and run.is_complete and not use_checkpoint:
            session.load_agent(run.final_model, LOAD_HINT, policy_only=True)
            model = "final model"
        elif ckpt is not None:
            session.load_agent(ckpt / "agent.zip", CHECKPOINT_HINT, policy_only=True)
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
            if cfg.env.target is None:  # sprl train stores the resolved config: it names one
                raise ConfigError(f"{run.config_path} names no env.target; train the run again.")
            names = target_names(cfg.env.target, protocol)
        deterministic = protocol.deterministic and not stochastic

        def evaluate(names: list[str]) -> dict[str, EvalResult]:
            return evaluate_targets(
                session.env,
                lambda obs: session.agent.predict(obs, deterministic=deterministic),
                names,
                protocol,
                (seed,),
                episodes or cfg.train.eval_episodes,
                env_name=cfg.env.name,
            )

        found = evaluate(names)
        if target is None:
            # As the loop does: each eval target with the contexts `--target NAME` draws.
            for name in cfg.train.eval_targets:
                found.update(evaluate([name]))
        return {
            "run_dir": str(run_dir),
            "model": model,
            "policy": "deterministic" if deterministic else "stochastic",
            "targets": {n: {**r.metrics(), "spread": r.spread()} for n, r in found.items()},
        }
    finally:
        session.vec.close()
