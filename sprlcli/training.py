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
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
import torch
from stable_baselines3.common.callbacks import BaseCallback

from sprlcli import registry
from sprlcli.api import (
    Agent,
    AgentContext,
    CurriculumContext,
    EnvPlugin,
)
from sprlcli.config import RunConfig, trained_settings
from sprlcli.errors import ConfigError, Interrupted, reason
from sprlcli.evaluation import EvalResult, evaluate_targets, target_names
from sprlcli.runs import RunDir, save_snapshot_npz
from sprlcli.vecenv import CurriculumVecEnv

Progress = Callable[[str, dict[str, Any]], None]
T = TypeVar("T")
# What the loop is doing, as 'phase' events report it.
PHASE_LEARN = "learning"
PHASE_UPDATE = "updating curriculum"
PHASE_EVAL = "evaluating"
PHASE_CHECKPOINT = "checkpointing"


def _ignore(kind: str, data: dict[str, Any]) -> None:
    pass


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


def _resolved(value: T | None, name: str) -> T:
    """A config field that ``config.resolve`` always fills: training takes resolved configs."""
    if value is None:
        raise ValueError(f"{name} is unset: training takes a config from config.resolve()")
    return value


def build_env(cfg: RunConfig) -> EnvPlugin:
    env_cls = registry.load("envs", cfg.env.name)
    with registry.building("envs", cfg.env.name):
        return env_cls.from_params(cfg.env.params)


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
    curriculum_phase: str = ""  # what the last update did, for progress displays

    @classmethod
    def build(cls, cfg: RunConfig) -> Session:
        t = cfg.train
        n_step = _resolved(t.steps_per_iteration, "train.steps_per_iteration")
        n_envs = _resolved(t.n_envs, "train.n_envs")
        torch.set_num_threads(t.threads)
        streams = Streams.from_seed(t.seed)
        env = build_env(cfg)
        target = env.targets()[_resolved(cfg.env.target, "env.target")]
        agent_name = _resolved(cfg.agent.name, "agent.name")
        agent_cls = registry.load("agents", agent_name)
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
            steps_per_iteration=n_step,
            horizon=env.horizon,
        )
        with registry.building("curricula", cfg.curriculum.name):
            curriculum = cur_cls.from_params(cfg.curriculum.params, ctx)
        space = env.context_space

        def source(n: int) -> np.ndarray:
            return space.project(curriculum.sample(n))

        hook = curriculum.observe_transitions if cur_cls.needs_transitions else None
        with registry.building("envs", cfg.env.name):
            try:
                batch = env.make_batch(n_envs, streams.env)
            except MemoryError:
                raise ConfigError(
                    f"not enough memory for train.n_envs={t.n_envs} copies of env '{cfg.env.name}'."
                ) from None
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
            steps_per_iteration=n_step,
            n_envs=n_envs,
            device=t.device,
        )
        agent = _build_agent(agent_cls, cfg, vec, agent_ctx)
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
            # The env's own noise generator (point-mass substeps); None for envs without one.
            "env_rng": getattr(self.vec.batch, "rng_state", lambda: None)(),
            # What these weights were trained with: a resume refuses a config.yaml that
            # has since been truncated or edited into another run.
            "settings": trained_settings(self.cfg),
        }

    def restore(self, run: RunDir) -> bool:
        ckpt = run.latest_checkpoint()
        if ckpt is None:
            return False
        state = run.load_state(ckpt)
        agent_file = ckpt / "agent.zip"
        if not agent_file.exists():
            raise ConfigError(f"checkpoint {ckpt} has no agent file {agent_file.name}.")
        self.load_agent(agent_file, run.older_checkpoint_hint(ckpt))
        self.curriculum.load_state_dict(state["curriculum"])
        self.rows = state["rows"]
        self.updates = state["updates"]
        self.iteration = state["iteration"]
        self.vec.total_steps = state["env_steps"]
        torch.set_rng_state(state["torch_rng"])
        if "numpy_global_rng" in state:
            np.random.set_state(state["numpy_global_rng"])  # noqa: NPY002 - SB3 uses it
        if state.get("env_rng") is not None:  # older checkpoints lack it
            self.vec.batch.set_rng_state(state["env_rng"])
        return True

    # -- one iteration --------------------------------------------------------------------------

    def evaluate_now(self) -> dict[str, float]:
        """The metrics of an evaluation now: ``eval_<metric>`` on the run's target, then
        ``eval_<target>_<metric>`` on each of the env's extra targets and on each of
        ``train.eval_targets``.

        An ``eval_targets`` target is evaluated with the contexts a run on that target would
        draw (its own position 0 of :func:`evaluate_targets`): a run that trains the same
        policy on every target (a curriculum with ``uses_target = False``) then reports, for
        each, exactly what a separate run on it would (``sprl reproduce``'s shared runs).
        """
        protocol = self.env.evaluation()
        seed = (self.streams.evaluation, self.iteration)

        def evaluate(names: list[str]) -> dict[str, EvalResult]:
            # A stochastic protocol samples actions from torch's global RNG, which training
            # draws from too (SB3): each call runs on a fork of it, seeded from the evaluation
            # stream, so evaluating never moves training and a call draws as the first call
            # of a run on its first target would. numpy's global state is kept likewise.
            numpy_state = np.random.get_state()  # noqa: NPY002 - SB3 uses it
            try:
                with torch.random.fork_rng():
                    torch.manual_seed(int(np.random.SeedSequence(seed).generate_state(1)[0]))
                    return evaluate_targets(
                        self.env,
                        lambda obs: self.agent.predict(obs, deterministic=protocol.deterministic),
                        names,
                        protocol,
                        seed,
                        self.cfg.train.eval_episodes,
                        env_name=self.cfg.env.name,
                    )
            finally:
                np.random.set_state(numpy_state)  # noqa: NPY002 - SB3 uses it

        results = evaluate(target_names(_resolved(self.cfg.env.target, "env.target"), protocol))
        for name in self.cfg.train.eval_targets:
            results.update(evaluate([name]))
        out: dict[str, float] = {}
        for j, (name, res) in enumerate(results.items()):
            prefix = "eval_" if j == 0 else f"eval_{name}_"
            out.update({prefix + k: v for k, v in res.metrics().items()})
        return out

    def load_agent(self, path: Path, hint: str, policy_only: bool = False) -> None:
        """Load the agent from ``path`` (with ``policy_only``, only what acting needs:
        :meth:`Agent.load_policy`); a file that does not load is a ConfigError naming it, with
        ``hint`` (what to do instead)."""
        try:
            if policy_only:
                self.agent.load_policy(str(path))
            else:
                self.agent.load(str(path))
        except Exception as exc:  # truncated or foreign zip: name the file instead of crashing
            raise ConfigError(
                f"agent {path} cannot be loaded ({type(exc).__name__}: {reason(exc)}). {hint}"
            ) from None

    def run_iteration(
        self, callback: BaseCallback | None = None, on_event: Progress | None = None
    ) -> dict[str, Any]:
        """One iteration of Algorithm 1; its metrics row (also appended to ``rows``).

        ``on_event('phase', {'phase': ...})`` is told when learning, the curriculum update and
        the evaluation start, so a display can show what the loop is doing. ``curriculum_phase``
        is left saying what the curriculum did (its update log's ``phase``, or ``offset`` /
        ``update``).
        """
        emit = on_event or _ignore
        t = self.cfg.train
        start = time.perf_counter()
        emit("phase", {"phase": PHASE_LEARN})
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
        update_s = eval_s = 0.0
        self.curriculum_phase = "offset"
        if self.iteration > _resolved(t.n_offset, "train.n_offset"):
            emit("phase", {"phase": PHASE_UPDATE})
            u0 = time.perf_counter()
            info = self.curriculum.update(batch) or {}
            update_s = time.perf_counter() - u0
            self.updates.append({"iteration": self.iteration, **info})
            row.update({f"cur_{k}": v for k, v in info.items() if _is_scalar(v)})
            self.curriculum_phase = str(info.get("phase", "update"))
        last = self.iteration == t.iterations
        eval_s = 0.0
        if last or (t.eval_every and self.iteration % t.eval_every == 0):
            emit("phase", {"phase": PHASE_EVAL})
            e0 = time.perf_counter()
            row.update(self.evaluate_now())
            eval_s = time.perf_counter() - e0
        row.update({"learn_s": round(learn_s, 3), "update_s": round(update_s, 4)})
        row["eval_s"] = round(eval_s, 3)
        row["time_s"] = round(time.perf_counter() - start, 3)
        self.rows.append(row)
        return row

    def snapshot(self, run: RunDir) -> None:
        snap = self.curriculum.snapshot()
        save_snapshot_npz(
            run.snapshot_path(self.iteration), snap.particles, snap.weights, snap.extra
        )


def _build_agent(
    agent_cls: type[Agent], cfg: RunConfig, vec: CurriculumVecEnv, ctx: AgentContext
) -> Any:
    """The agent, with the errors its library raises for bad parameters as ConfigErrors.

    SB3 and torch check some parameters only when the agent is built (assertions, torch's
    optimiser ranges, array sizes); this runs before the run directory exists, so bad input
    is reported (exit 3) with nothing written.
    """
    with registry.building("agents", _resolved(cfg.agent.name, "agent.name")):
        try:
            return agent_cls.from_params(cfg.agent.params, vec, ctx)
        except (AssertionError, MemoryError) as exc:
            why = reason(exc)
            if isinstance(exc, MemoryError):
                why = (
                    f"not enough memory (train.steps_per_iteration="
                    f"{cfg.train.steps_per_iteration}, train.n_envs={cfg.train.n_envs})"
                )
            raise ConfigError(
                f"agent '{cfg.agent.name}' cannot be built from its parameters: {why}."
            ) from None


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


def _timed_save(save: Callable[[str], None], row: dict[str, Any]) -> Callable[[str], None]:
    """``save`` that records its duration as ``row["checkpoint_s"]``.

    RunDir.save_checkpoint saves the agent first and pickles the loop state (whose ``rows``
    hold this very dict) after it, so the checkpoint carries the time as well.
    """

    def timed(path: str) -> None:
        t0 = time.perf_counter()
        save(path)
        row["checkpoint_s"] = round(time.perf_counter() - t0, 3)

    return timed


def train(
    cfg: RunConfig,
    run: RunDir,
    resume: bool = False,
    on_event: Progress | None = None,
    session: Session | None = None,
    stop: Callable[[], bool] | None = None,
) -> Session:
    """Train ``cfg`` into ``run``; with ``resume`` continue from its last checkpoint.

    ``on_event(kind, data)`` receives 'start', 'steps' (env steps done), 'phase' (learning,
    updating curriculum, evaluating, checkpointing), 'iteration' (the metrics row plus
    ``curriculum_phase``) and 'done' events for progress displays. A ``session`` already built
    from ``cfg`` may be passed (the CLI builds it before creating the run directory, so a
    config that fails to build leaves nothing on disk).

    A row's ``checkpoint_s`` is the time to write the agent into its checkpoint (weights,
    optimiser, replay buffer: nearly all of it); it is known before the loop state that holds
    the row is pickled, so a resumed run keeps it too.

    ``stop()`` is asked after every iteration; when it says True the run checkpoints (if that
    iteration was not checkpointed already) and raises :class:`Interrupted`, so a resume
    continues exactly there (``sprl reproduce`` stops its runs this way on Ctrl-C).
    """
    from sprlcli.loggers import RunLogger

    emit = on_event or _ignore
    session = session or Session.build(cfg)
    t = cfg.train
    if resume:
        session.restore(run)
    session.agent.set_checkpoint_store(str(run.agent_store))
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
            "env_steps": session.vec.total_steps,
        },
    )
    callback = _StepCallback(lambda n: emit("steps", {"n": n})) if on_event else None
    logger = None
    try:
        try:
            logger = RunLogger.open(
                t.loggers, run.path, cfg.model_dump(mode="json"), session.vec.total_steps
            )
        except ConfigError:
            if session.iteration == 0:  # nothing trained; discard() keeps all but new runs
                run.discard()
            raise
        if logger is not None:
            session.agent.set_logger(logger.sb3)
        while session.iteration < t.iterations:
            row = session.run_iteration(callback, on_event)
            session.snapshot(run)
            last = session.iteration == t.iterations
            row["checkpoint_s"] = 0.0
            stopping = not last and stop is not None and stop()
            if last or stopping or session.iteration % t.checkpoint_every == 0:
                emit("phase", {"phase": PHASE_CHECKPOINT})
                run.save_checkpoint(
                    session.iteration, session.state(), _timed_save(session.agent.save, row)
                )
                run.write_metrics(session.rows)
                run.write_updates(session.updates)
            if logger is not None:
                logger.write_row(row)
            emit("iteration", {**row, "curriculum_phase": session.curriculum_phase})
            if stopping:
                raise Interrupted(
                    f"stopped at iteration {session.iteration} of {t.iterations}; "
                    f"{run.path} keeps its checkpoint of it."
                )
        run.final_model.parent.mkdir(parents=True, exist_ok=True)
        session.agent.save(str(run.final_model), include_buffers=False)
        run.mark_complete()
        emit("done", {})
    finally:
        if logger is not None:
            logger.close()
        session.vec.close()
    return session
