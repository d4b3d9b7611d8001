"""Algorithm 1 of the paper: alternate agent improvement and curriculum update.

Each iteration k:

1. the agent learns for n_step env steps; every reset draws its context from p_k;
2. every episode finished since the last iteration reaches the curriculum (``observe``),
   and after ``n_offset`` iterations the curriculum updates p_k -> p_{k+1} (``update``);
3. every ``eval_every`` iterations (and at the end) the policy is evaluated on the target;
4. the curriculum's distribution is snapshotted, a metrics row appended, and a checkpoint
   (agent, curriculum, RNG states, rows) written atomically.

One seed tree per run: ``SeedSequence(seed)`` spawns the agent, env, curriculum and
evaluation streams, so adding an evaluation never changes what is trained.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from stable_baselines3.common.callbacks import BaseCallback

from sprlcli import registry
from sprlcli.api import (
    AgentContext,
    CurriculumContext,
    EnvPlugin,
)
from sprlcli.config import RunConfig
from sprlcli.errors import ConfigError
from sprlcli.evaluation import evaluate
from sprlcli.runs import RunDir, save_snapshot_npz
from sprlcli.vecenv import CurriculumVecEnv

Progress = Callable[[str, dict[str, Any]], None]


@dataclass
class Streams:
    """The run's seed tree."""

    agent: int
    env: int
    curriculum: np.random.SeedSequence
    evaluation: int

    @classmethod
    def from_seed(cls, seed: int) -> Streams:
        ss = np.random.SeedSequence(seed)
        agent, env, cur, ev = ss.spawn(4)
        return cls(
            agent=int(agent.generate_state(1)[0] % 2**31),
            env=int(env.generate_state(1)[0]),
            curriculum=cur,
            evaluation=int(ev.generate_state(1)[0]),
        )


def build_env(cfg: RunConfig) -> EnvPlugin:
    env_cls = registry.load("envs", cfg.env.name)
    return env_cls(env_cls.Params.model_validate(cfg.env.params))


@dataclass
class Session:
    """Everything a run holds while it trains; built from a resolved config."""

    cfg: RunConfig
    env: EnvPlugin
    curriculum: Any
    agent: Any
    vec: CurriculumVecEnv
    streams: Streams
    rows: list[dict[str, Any]] = field(default_factory=list)
    updates: list[dict[str, Any]] = field(default_factory=list)
    iteration: int = 0

    @classmethod
    def build(cls, cfg: RunConfig) -> Session:
        t = cfg.train
        torch.set_num_threads(t.threads)
        streams = Streams.from_seed(t.seed)
        env = build_env(cfg)
        target = env.targets()[cfg.env.target]
        agent_cls = registry.load("agents", cfg.agent.name)
        cur_cls = registry.load("curricula", cfg.curriculum.name)
        holder: dict[str, Any] = {}
        ctx = CurriculumContext(
            space=env.context_space,
            target=target,
            initial=env.initial_distribution,
            rng=np.random.default_rng(streams.curriculum),
            gamma=env.gamma,
            value_fn=lambda obs: holder["agent"].value(obs),
            policy_fn=lambda obs: holder["agent"].predict(obs, deterministic=True),
            initial_obs_fn=env.initial_observations,
            steps_per_iteration=t.steps_per_iteration,
            # PLR / VDS bootstrap through time-limit ends but not through terminations.
            extras={"horizon": env.horizon},
        )
        curriculum = cur_cls(cur_cls.Params.model_validate(cfg.curriculum.params), ctx)
        space = env.context_space

        def source(n: int) -> np.ndarray:
            return space.project(curriculum.sample(n))

        hook = curriculum.observe_transitions if cur_cls.needs_transitions else None
        batch = env.make_batch(t.n_envs, streams.env)
        vec = CurriculumVecEnv(
            batch,
            source,
            env.gamma,
            env.horizon,
            transition_hook=hook,
            reset_hook=curriculum.episodes_abandoned,
        )
        agent_ctx = AgentContext(
            seed=streams.agent,
            gamma=env.gamma,
            steps_per_iteration=t.steps_per_iteration,
            n_envs=t.n_envs,
            device=t.device,
        )
        agent = agent_cls(agent_cls.Params.model_validate(cfg.agent.params), vec, agent_ctx)
        holder["agent"] = agent
        return cls(cfg, env, curriculum, agent, vec, streams)

    # -- checkpoint state -----------------------------------------------------------------------

    def state(self) -> dict[str, Any]:
        return {
            "iteration": self.iteration,
            "curriculum": self.curriculum.state_dict(),
            "rows": self.rows,
            "updates": self.updates,
            "torch_rng": torch.get_rng_state(),
            # SB3 shuffles PPO minibatches and samples SAC replay with numpy's global RNG.
            "numpy_global_rng": np.random.get_state(),  # noqa: NPY002 - SB3 uses it
            "env_steps": self.vec.total_steps,
        }

    def restore(self, run: RunDir) -> bool:
        ckpt = run.latest_checkpoint()
        if ckpt is None:
            return False
        state = run.load_state(ckpt)
        agent_file = ckpt / "agent.zip"
        if not agent_file.exists():
            raise ConfigError(f"checkpoint {ckpt} has no agent file {agent_file.name}.")
        self.agent.load(str(agent_file))
        self.curriculum.load_state_dict(state["curriculum"])
        self.rows = state["rows"]
        self.updates = state["updates"]
        self.iteration = state["iteration"]
        self.vec.total_steps = state["env_steps"]
        torch.set_rng_state(state["torch_rng"])
        if "numpy_global_rng" in state:
            np.random.set_state(state["numpy_global_rng"])  # noqa: NPY002 - SB3 uses it
        return True

    # -- one iteration --------------------------------------------------------------------------

    def evaluate_now(self) -> dict[str, float]:
        protocol = self.env.evaluation()
        targets = self.env.targets()
        names = [
            self.cfg.env.target,
            *[n for n in protocol.extra_targets if n != self.cfg.env.target],
        ]
        out: dict[str, float] = {}
        for j, name in enumerate(names):
            rng = np.random.default_rng([self.streams.evaluation, self.iteration, j])
            res = evaluate(
                self.env,
                lambda obs: self.agent.predict(obs, deterministic=protocol.deterministic),
                targets[name],
                protocol,
                rng,
                episodes=self.cfg.train.eval_episodes,
            )
            prefix = "eval_" if j == 0 else f"eval_{name}_"
            out.update({prefix + k: v for k, v in res.metrics().items()})
        return out

    def run_iteration(self, callback: BaseCallback | None = None) -> dict[str, Any]:
        t = self.cfg.train
        start = time.perf_counter()
        self.agent.learn(t.steps_per_iteration, callback=callback)
        learn_s = time.perf_counter() - start
        batch = self.vec.pop_finished_batch(self.env.context_space.dim)
        self.curriculum.observe(batch)
        self.iteration += 1
        row: dict[str, Any] = {
            "iteration": self.iteration,
            "env_steps": self.vec.total_steps,
            "episodes": len(batch),
            "train_discounted_return": _mean(batch.discounted_returns),
            "train_return": _mean(batch.returns),
            "train_success_rate": _mean(batch.successes),
        }
        update_s = 0.0
        if self.iteration > t.n_offset:
            u0 = time.perf_counter()
            info = self.curriculum.update(batch) or {}
            update_s = time.perf_counter() - u0
            self.updates.append({"iteration": self.iteration, **info})
            row.update({f"cur_{k}": v for k, v in info.items() if _is_scalar(v)})
        last = self.iteration == t.iterations
        eval_s = 0.0
        if last or (t.eval_every and self.iteration % t.eval_every == 0):
            e0 = time.perf_counter()
            row.update(self.evaluate_now())
            eval_s = time.perf_counter() - e0
        row.update(
            {
                "learn_s": round(learn_s, 3),
                "update_s": round(update_s, 4),
                "eval_s": round(eval_s, 4),
            }
        )
        row["time_s"] = round(time.perf_counter() - start, 3)
        self.rows.append(row)
        return row

    def snapshot(self, run: RunDir) -> None:
        snap = self.curriculum.snapshot()
        save_snapshot_npz(
            run.snapshot_path(self.iteration), snap.particles, snap.weights, snap.extra
        )


def _mean(x: np.ndarray) -> float:
    return float(np.mean(x)) if len(x) else float("nan")


def _is_scalar(v: Any) -> bool:
    return isinstance(v, (int, float, bool, np.integer, np.floating)) and not (
        isinstance(v, float) and math.isnan(v)
    )


class _StepCallback(BaseCallback):
    def __init__(self, on_steps: Callable[[int], None]) -> None:
        super().__init__()
        self.on_steps = on_steps

    def _on_step(self) -> bool:
        self.on_steps(self.training_env.num_envs)
        return True


def train(
    cfg: RunConfig,
    run: RunDir,
    resume: bool = False,
    on_event: Progress | None = None,
    session: Session | None = None,
) -> Session:
    """Train ``cfg`` into ``run``; with ``resume`` continue from its last checkpoint.

    ``on_event(kind, data)`` receives 'start', 'steps' (env steps done), 'iteration' (the
    metrics row) and 'done' events for progress displays. A ``session`` already built from
    ``cfg`` may be passed (the CLI builds it before creating the run directory, so a config
    that fails to build leaves nothing on disk).
    """
    emit = on_event or (lambda kind, data: None)
    session = session or Session.build(cfg)
    t = cfg.train
    if resume:
        session.restore(run)
    if session.iteration > 0:
        # The checkpoint is the truth: a kill between writing it and the metrics files leaves
        # them a row short, and a resume that has nothing left to train must still repair them.
        run.write_metrics(session.rows)
        run.write_updates(session.updates)
    # Snapshot p_0 so plots show where the curriculum started.
    if session.iteration == 0:
        session.snapshot(run)
    emit(
        "start",
        {
            "iteration": session.iteration,
            "iterations": t.iterations,
            "steps_per_iteration": t.steps_per_iteration,
        },
    )
    callback = _StepCallback(lambda n: emit("steps", {"n": n})) if on_event else None
    try:
        while session.iteration < t.iterations:
            row = session.run_iteration(callback)
            c0 = time.perf_counter()
            session.snapshot(run)
            last = session.iteration == t.iterations
            if last or session.iteration % t.checkpoint_every == 0:
                run.save_checkpoint(session.iteration, session.state(), session.agent.save)
                run.write_metrics(session.rows)
                run.write_updates(session.updates)
            # Known only once written, so the files carry it from the next write on (the last
            # row's from the write after the loop); the checkpoint's copy of this row lacks it.
            row["checkpoint_s"] = round(time.perf_counter() - c0, 4)
            emit("iteration", row)
        if session.rows and "checkpoint_s" in session.rows[-1]:
            run.write_metrics(session.rows)
        run.final_model.parent.mkdir(parents=True, exist_ok=True)
        session.agent.save(str(run.final_model), include_buffers=False)
        run.mark_complete()
        emit("done", {})
    finally:
        session.vec.close()
    return session
