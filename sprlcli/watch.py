"""Watching a trained policy act: load a run's agent, play episodes, collect frames.

``sprl enjoy`` is this module plus a video file. The agent is loaded exactly as ``sprl
evaluate`` loads it (the run's resolved config, one env), and it acts in the env plugin's
single gymnasium env (``EnvPlugin.make_env``) with ``render_mode="rgb_array"``, on contexts
given by the user or drawn from one of the env's named targets.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sprlcli.config import RunConfig
from sprlcli.errors import ConfigError, PluginError, SprlError, UsageError
from sprlcli.runs import RunDir


@dataclass(frozen=True)
class Episode:
    """What one watched episode did."""

    context: np.ndarray
    ret: float
    discounted_return: float
    success: bool
    length: int

    def as_dict(self, names: Sequence[str]) -> dict[str, Any]:
        return {
            "context": dict(zip(names, map(float, self.context), strict=True)),
            "return": self.ret,
            "discounted_return": self.discounted_return,
            "success": self.success,
            "length": self.length,
        }


@dataclass
class LoadedPolicy:
    """A run's agent, ready to act: its config, the built session and which weights."""

    cfg: RunConfig
    session: Any  # training.Session (its env plugin and agent)
    model: str  # 'final model' or 'checkpoint iter_XXXXX'

    def act(self, obs: np.ndarray) -> np.ndarray:
        deterministic = self.session.env.evaluation().deterministic
        batch = np.asarray(obs, dtype=np.float32)[None]
        return self.session.agent.predict(batch, deterministic=deterministic)[0]

    def close(self) -> None:
        self.session.vec.close()


WATCH_HINT = "Watch another checkpoint with --checkpoint, or train the run again."


def _checkpoint_file(run: RunDir, iteration: int) -> Path:
    path = run.checkpoints / f"iter_{iteration:05d}" / "agent.zip"
    if path.exists():
        return path
    kept = sorted(int(p.name.split("_")[1]) for p in run.checkpoints.glob("iter_*") if p.is_dir())
    listed = ", ".join(map(str, kept)) or "none"
    raise ConfigError(
        f"--checkpoint {iteration}: {run.path} has no checkpoint of iteration {iteration} "
        f"(kept: {listed}; a run keeps its last two). Leave --checkpoint out for the final model."
    )


def load_policy(run_dir: Path, checkpoint: int | None = None) -> LoadedPolicy:
    """The agent of ``run_dir``: checkpoint ``checkpoint`` (an iteration), else the final
    model of a complete run, else its latest checkpoint."""
    from sprlcli.resume import check_stored_config
    from sprlcli.training import Session

    run = RunDir.open(run_dir)
    cfg = run.read_config()
    latest = run.latest_checkpoint()
    chosen = None if checkpoint is None else run.checkpoints / f"iter_{checkpoint:05d}"
    check_stored_config(run, cfg, chosen if chosen is not None and chosen.is_dir() else None)
    cfg = cfg.model_copy(update={"train": cfg.train.model_copy(update={"n_envs": 1})})
    if checkpoint is not None:
        agent_file, model = _checkpoint_file(run, checkpoint), f"checkpoint {checkpoint}"
    elif run.is_complete and run.final_model.exists():
        agent_file, model = run.final_model, "final model"
    elif latest is not None:
        agent_file, model = latest / "agent.zip", f"checkpoint {latest.name}"
    else:
        raise ConfigError(f"{run_dir} has no final model and no checkpoint to watch.")
    session = Session.build(cfg)
    try:
        session.load_agent(agent_file, WATCH_HINT, policy_only=True)
    except BaseException:
        session.vec.close()
        raise
    return LoadedPolicy(cfg, session, model)


def episode_contexts(
    policy: LoadedPolicy,
    context: Sequence[float] | None,
    target: str | None,
    episodes: int,
    seed: int,
) -> np.ndarray:
    """(episodes, d) contexts: the one given (repeated), or draws from a named target
    (default: the run's own), projected into the context space."""
    env = policy.session.env
    space = env.context_space
    if context and target:
        raise UsageError("give either --context or --target, not both.")
    if context:
        c = np.asarray(context, dtype=float)
        if c.size != space.dim:
            raise ConfigError(
                f"--context gives {c.size} numbers but env '{policy.cfg.env.name}' has "
                f"{space.dim}-D contexts ({', '.join(space.names)}); repeat --context once per "
                "dimension."
            )
        if not space.contains(c)[0]:
            raise ConfigError(
                f"--context {c.tolist()} is outside the context space: {space.bounds_text()}."
            )
        return np.repeat(space.project(c[None]), episodes, axis=0)
    targets = env.targets()
    name = target or policy.cfg.env.target
    if name not in targets:
        raise ConfigError(
            f"--target {name}: env '{policy.cfg.env.name}' has no such target. Allowed: "
            f"{', '.join(targets)}."
        )
    return space.project(targets[name].sample(episodes, np.random.default_rng(seed)))


def make_render_env(policy: LoadedPolicy):
    """The run's env as one gymnasium env that renders rgb_array frames."""
    try:
        return policy.session.env.make_env(render_mode="rgb_array")
    except NotImplementedError as exc:
        raise PluginError(
            f"env '{policy.cfg.env.name}' cannot be watched: {exc} (EnvPlugin.make_env, "
            "docs/plugins.md)."
        ) from None


def _frame(env, name: str) -> np.ndarray:
    try:
        return env.render()
    except Exception as exc:  # a missing GL / pygame library surfaces here, in many types
        raise SprlError(
            f"env '{name}' cannot render a frame ({type(exc).__name__}: {exc}). MuJoCo envs "
            "render offscreen with MUJOCO_GL=egl (Debian: libegl1, libegl-mesa0) or osmesa "
            "(libosmesa6); stump tracks need pygame (pip install 'sprl[video]')."
        ) from None


def play(
    env,
    act: Callable[[np.ndarray], np.ndarray],
    contexts: np.ndarray,
    gamma: float,
    seed: int,
    on_frame: Callable[[np.ndarray], None],
    env_name: str = "",
    frame_skip: int = 1,
) -> list[Episode]:
    """One episode per context. ``on_frame`` receives the frame after each reset, after every
    ``frame_skip``-th step and after the last step (frames not recorded are not rendered)."""
    out = []
    for i, c in enumerate(contexts):
        obs, _ = env.reset(seed=seed if i == 0 else None, options={"context": c})
        on_frame(_frame(env, env_name))
        ret = disc = 0.0
        discount, length, success, done = 1.0, 0, False, False
        while not done:
            obs, reward, terminated, truncated, info = env.step(act(obs))
            ret += float(reward)
            disc += discount * float(reward)
            discount *= gamma
            length += 1
            success = success or bool(info.get("is_success", False))
            done = bool(terminated or truncated)
            if done or length % frame_skip == 0:
                on_frame(_frame(env, env_name))
        out.append(Episode(np.asarray(c, dtype=float), ret, disc, success, length))
    return out
