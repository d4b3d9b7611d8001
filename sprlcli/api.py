"""The plugin contracts of sprl, version ``API_VERSION``.

Three plugin kinds meet in the training loop (Algorithm 1 of the paper):

* an **env plugin** describes a contextual MDP: its context space, its named target
  distributions ``mu``, the initial curriculum distributions, how to build a batch of
  environments and how to evaluate a policy;
* an **agent plugin** wraps an RL algorithm (stable-baselines3 for the built-ins);
* a **curriculum plugin** owns the context distribution ``p_k`` and updates it from
  finished episodes.

Every plugin class has a pydantic ``Params`` model and may declare the ``api_version`` it was
written against; the registry refuses a class whose ``api_version`` is neither
:data:`API_VERSION` nor one of :data:`DEPRECATED_API_VERSIONS` (those load with a notice), or
that lacks a required member. Plugins are constructed by the loop and never call the loop back.

Version 2 (this one) against version 1: ``Curriculum`` is generic over its ``Params`` and
declares its resumable state once (``state_fields``), with defaults for ``snapshot`` and the
state methods; ``CurriculumContext`` has a typed ``horizon`` and no ``extras``;
``Curriculum.family`` is gone (a curriculum asks ``ctx.initial(family)`` itself); the agent
hooks ``default_n_envs`` and ``validate_iteration`` live on ``Agent`` with defaults;
``EnvPlugin.default_agent`` has no default (an env names its agent), and ``agent_table``
feeds ``agent_defaults`` as ``curriculum_table`` feeds ``curriculum_defaults``.
"""

from __future__ import annotations

import abc
import copy
import typing
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import (
    TYPE_CHECKING,
    ClassVar,
    Generic,
    Protocol,
    Self,
    SupportsFloat,
    TypeAlias,
    TypeVar,
    cast,
)

import gymnasium as gym
import numpy as np
import numpy.typing as npt
from pydantic import BaseModel, ConfigDict

from sprlcli.contexts import ContextSpace, Distribution

if TYPE_CHECKING:
    # Only named in annotations: importing SB3 (and torch) here would slow every import of the
    # contracts.
    from stable_baselines3.common.logger import Logger
    from stable_baselines3.common.type_aliases import MaybeCallback
    from stable_baselines3.common.vec_env import VecEnv

API_VERSION = 2
# Versions whose plugins still load, with a deprecation notice naming plugin and distribution:
# a v1 plugin runs unchanged under v2 unless it reads ``CurriculumContext.extras`` (now
# ``ctx.horizon``) or relies on ``EnvPlugin.default_agent``'s old default "ppo".
DEPRECATED_API_VERSIONS = frozenset({1})

# Snapshots draw from their own generator with this seed, so logging never moves a
# curriculum's RNG, and SNAPSHOT_SAMPLES contexts represent a distribution that has no
# particles of its own.
SNAPSHOT_SEED = 12345
SNAPSHOT_SAMPLES = 500

# The arrays the contracts exchange, by dtype (numpy's bare ``np.ndarray`` is ndarray[Any,
# dtype[Any]]): contexts, returns, observations and actions are float arrays (float64, or the
# float32 of GymBatchEnv's observations), flags bool, indices and lengths numpy's default int.
FloatArray: TypeAlias = npt.NDArray[np.float32 | np.float64]
BoolArray: TypeAlias = npt.NDArray[np.bool_]
IntArray: TypeAlias = npt.NDArray[np.intp]

# What a batch keeps of its noise for a checkpoint: numpy bit-generator states
# (``Generator.bit_generator.state``), one or one per env; None when there is nothing to keep.
RNGState: TypeAlias = "Mapping[str, object] | Sequence[Mapping[str, object]] | None"


# pydantic's BaseModel has Any in its own signatures (``__init__(**data: Any)``), which every
# subclass inherits; the flag cannot be met at the class statement.
class PluginParams(BaseModel):  # type: ignore[explicit-any]
    """Base of every plugin's parameter model: unknown keys are errors, not silently ignored,
    and so are NaN and inf (a NaN threshold fails every comparison: a curriculum that never
    moves). A plugin that means inf overrides ``model_config``."""

    model_config = ConfigDict(extra="forbid", arbitrary_types_allowed=True, allow_inf_nan=False)


# --------------------------------------------------------------------------- episodes


@dataclass(frozen=True)
class EpisodeRecord:
    """One finished episode, as every curriculum receives it (exactly once).

    ``discounted_return`` is sum_t gamma^t r_t with the env plugin's gamma; ``ret`` is the
    undiscounted return; ``initial_obs`` lets critic-based estimators evaluate V(s0, c).
    """

    context: FloatArray
    discounted_return: float
    ret: float
    success: bool
    length: int
    initial_obs: FloatArray | None = None


@dataclass
class EpisodeBatch:
    """The episodes finished since the last curriculum update, as arrays."""

    contexts: FloatArray  # (n, d)
    discounted_returns: FloatArray  # (n,)
    returns: FloatArray  # (n,)
    successes: BoolArray  # (n,)
    lengths: IntArray  # (n,)
    initial_obs: FloatArray | None = None  # (n, obs_dim)

    @classmethod
    def from_records(cls, records: Sequence[EpisodeRecord], dim: int) -> EpisodeBatch:
        if not records:
            return cls(
                contexts=np.zeros((0, dim)),
                discounted_returns=np.zeros(0),
                returns=np.zeros(0),
                successes=np.zeros(0, dtype=bool),
                lengths=np.zeros(0, dtype=int),
            )
        obs = [r.initial_obs for r in records]
        present = [o for o in obs if o is not None]
        return cls(
            contexts=np.stack([np.asarray(r.context, dtype=float) for r in records]),
            discounted_returns=np.array([r.discounted_return for r in records], dtype=float),
            returns=np.array([r.ret for r in records], dtype=float),
            successes=np.array([r.success for r in records], dtype=bool),
            lengths=np.array([r.length for r in records], dtype=int),
            initial_obs=None if len(present) < len(obs) else np.stack(present),
        )

    def __len__(self) -> int:
        return int(self.contexts.shape[0])


# --------------------------------------------------------------------------- batched envs


class BatchEnv(abc.ABC):
    """``num_envs`` copies of one contextual env, stepped together, without auto-reset.

    The loop's :class:`sprlcli.vecenv.CurriculumVecEnv` adds auto-reset with curriculum
    contexts and episode bookkeeping on top, so every env plugin gets per-episode contexts
    and exactly-once episode records for free. ``GymBatchEnv`` adapts any gymnasium env that
    accepts ``reset(options={"context": c})``; an env may ship a faster numpy batch.
    """

    num_envs: int
    observation_space: gym.spaces.Box
    action_space: gym.spaces.Box

    @abc.abstractmethod
    def reset(self, idx: IntArray, contexts: FloatArray) -> FloatArray:
        """Reset the envs ``idx`` to the given contexts; returns their observations."""

    @abc.abstractmethod
    def step(
        self, actions: FloatArray
    ) -> tuple[FloatArray, FloatArray, BoolArray, BoolArray, BoolArray]:
        """Advance all envs: (obs, reward, terminated, truncated, success), all batched."""

    def close(self) -> None:  # noqa: B027 - optional hook
        """Release simulator resources."""

    def rng_state(self) -> RNGState:
        """Optional: the state of the batch's own noise generator, for checkpoints.

        A checkpoint keeps it and a resume hands it to :meth:`set_rng_state`, so the env noise
        after a resume continues the stream instead of restarting it from the seed. ``None``
        (the default) means nothing to keep: such envs, ``GymBatchEnv`` included, restart
        their noise from the seed on a resume. Simulator states are never checkpointed; the
        episodes in flight are restarted either way.
        """
        return None

    def set_rng_state(self, state: RNGState) -> None:  # noqa: B027 - optional hook
        """Optional: restore what :meth:`rng_state` returned."""


class ContextualGymEnv(Protocol):
    """What :class:`GymBatchEnv` uses of a gymnasium env: any ``gym.Env`` (or wrapper) with
    array observations is one.

    A Protocol rather than ``gym.Env``: gymnasium's Env is invariant in its observation and
    action types, so no one parametrisation of it (short of Any) admits every such env.
    """

    @property
    def observation_space(self) -> gym.spaces.Space[object]: ...

    @property
    def action_space(self) -> gym.spaces.Space[object]: ...

    def reset(
        self, *, seed: int | None = None, options: dict[str, object] | None = None
    ) -> tuple[npt.ArrayLike, Mapping[str, object]]: ...

    def step(
        self, action: FloatArray, /
    ) -> tuple[npt.ArrayLike, SupportsFloat, bool, bool, Mapping[str, object]]: ...

    def close(self) -> None: ...


class GymBatchEnv(BatchEnv):
    """A :class:`BatchEnv` over a list of gymnasium envs (one per slot).

    Each env must take its context via ``reset(options={"context": c})`` and report success
    as ``info["is_success"]``. Truncation at the horizon is left to the env (a ``TimeLimit``).
    """

    def __init__(self, envs: Sequence[ContextualGymEnv], seed: int) -> None:
        self.envs = list(envs)
        self.num_envs = len(self.envs)
        # The contract (class docstring) asks for Box spaces; gymnasium types them as Space.
        self.observation_space = cast(gym.spaces.Box, self.envs[0].observation_space)
        self.action_space = cast(gym.spaces.Box, self.envs[0].action_space)
        self._seeds = np.random.SeedSequence(seed).generate_state(self.num_envs)
        self._seeded = [False] * self.num_envs

    def reset(self, idx: IntArray, contexts: FloatArray) -> FloatArray:
        out: list[npt.ArrayLike] = []
        for i, c in zip(idx, contexts, strict=True):
            seed = None if self._seeded[i] else int(self._seeds[i])
            self._seeded[i] = True
            obs, _ = self.envs[i].reset(seed=seed, options={"context": np.asarray(c)})
            out.append(obs)
        return np.stack(out).astype(np.float32)

    def step(
        self, actions: FloatArray
    ) -> tuple[FloatArray, FloatArray, BoolArray, BoolArray, BoolArray]:
        obs: list[npt.ArrayLike] = []
        rew: list[SupportsFloat] = []
        term: list[bool] = []
        trunc: list[bool] = []
        succ: list[bool] = []
        for env, a in zip(self.envs, actions, strict=True):
            o, r, te, tr, info = env.step(a)
            obs.append(o)
            rew.append(r)
            term.append(te)
            trunc.append(tr)
            succ.append(bool(info.get("is_success", False)))
        return (
            np.stack(obs).astype(np.float32),
            np.asarray(rew, dtype=np.float64),
            np.asarray(term, dtype=bool),
            np.asarray(trunc, dtype=bool),
            np.asarray(succ, dtype=bool),
        )

    def close(self) -> None:
        for env in self.envs:
            env.close()


# --------------------------------------------------------------------------- evaluation


@dataclass(frozen=True)
class EvalProtocol:
    """How an env evaluates a policy.

    ``contexts`` fixes a test set (e.g. the stump-tracks 10 x 10 grid); when it is ``None``
    the contexts are ``episodes`` samples of the target distribution. ``metrics`` lists the
    metric names the protocol reports (keys of :func:`sprlcli.evaluation.evaluate`'s
    result); ``primary`` is the one reproductions compare on.
    """

    episodes: int = 50
    contexts: FloatArray | None = None
    deterministic: bool = True
    primary: str = "discounted_return"
    mastery_threshold: float | None = None  # return above which a test task counts as mastered
    extra_targets: tuple[str, ...] = ()  # further named targets reported at evaluation


# --------------------------------------------------------------------------- plugins


class EnvPlugin(abc.ABC):
    """A contextual environment family.

    Subclasses set the class attributes and implement :meth:`make_batch`. ``gamma`` is the
    discount used for ``discounted_return`` and is handed to the agent.
    """

    api_version: ClassVar[int] = API_VERSION
    Params: ClassVar[type[PluginParams]] = PluginParams
    gamma: ClassVar[float] = 0.99
    horizon: ClassVar[int] = 1000
    # The agent plugin a run uses when it names none. No default here: the core names no
    # concrete plugin, so an env that leaves it unset needs `--agent` on every run.
    default_agent: ClassVar[str | None] = None
    default_target: ClassVar[str] = "uniform"
    # Algorithm 1's n_step (env steps per iteration) and n_offset (iterations without update).
    n_step: ClassVar[int] = 4096
    n_offset: ClassVar[int] = 0

    def __init__(self, params: PluginParams) -> None:
        self.params = params

    @classmethod
    def from_params(cls, params: Mapping[str, object] | PluginParams | None = None) -> EnvPlugin:
        """The plugin built from ``params``, validated by its ``Params`` (None: the defaults)."""
        if not isinstance(params, PluginParams):
            params = cls.Params.model_validate(dict(params or {}))
        return cls(params)

    @property
    @abc.abstractmethod
    def context_space(self) -> ContextSpace:
        """Bounds, names, and optional grid / finite support of the contexts."""

    @abc.abstractmethod
    def targets(self) -> dict[str, Distribution]:
        """The named target distributions ``mu``."""

    @abc.abstractmethod
    def initial_distribution(self, family: str) -> Distribution:
        """The initial curriculum distribution; ``family`` is 'gaussian' or 'particles'.

        G-SPRL asks for a Gaussian, the particle and grid methods for 'particles'.
        """

    @abc.abstractmethod
    def make_batch(self, n_envs: int, seed: int) -> BatchEnv:
        """Build ``n_envs`` environments stepped together."""

    def make_env(self, render_mode: str | None = None) -> gym.Env[FloatArray, FloatArray]:
        """One gymnasium env of this family, truncated at :attr:`horizon` (optional hook).

        It takes its context through ``reset(options={"context": c})``, observes what the
        batch envs observe and reports ``info["is_success"]``; ``render_mode="rgb_array"``
        makes ``render()`` return frames. ``sprl enjoy`` and ``sprl.make_env`` use it.
        """
        raise NotImplementedError(f"{type(self).__name__} does not provide a single gymnasium env")

    def evaluation(self) -> EvalProtocol:
        return EvalProtocol()

    # The paper's hyperparameters per agent and per curriculum on this env (e.g. PPO's
    # n_epochs, WB-SPRL's delta), keyed by entry-point name; agent_defaults and
    # curriculum_defaults read them, and `sprl plugins check` checks them against the
    # installed plugins' Params.
    # Values are whatever the plugin's Params accept (validated there, not here).
    agent_table: ClassVar[dict[str, dict[str, object]]] = {}
    curriculum_table: ClassVar[dict[str, dict[str, object]]] = {}

    def agent_defaults(self, agent: str) -> dict[str, object]:
        """The paper's hyperparameters of ``agent`` on this env (a copy; user settings override
        them)."""
        return copy.deepcopy(self.agent_table.get(agent, {}))

    def curriculum_defaults(self, curriculum: str) -> dict[str, object]:
        """The paper's hyperparameters of ``curriculum`` on this env (a copy, safe to edit)."""
        return copy.deepcopy(self.curriculum_table.get(curriculum, {}))

    def render(self, path: str, contexts: FloatArray | None = None, title: str = "") -> None:
        """Draw the env (and optionally a set of contexts over it) to a PNG at ``path``."""
        raise NotImplementedError(f"{type(self).__name__} cannot render")

    def initial_observations(self, contexts: FloatArray, rng: np.random.Generator) -> FloatArray:
        """Observations s0 for the given contexts (for critic estimators V(s0, c)).

        The default resets a fresh single env per context; envs with a closed form override.
        """
        batch = self.make_batch(1, int(rng.integers(2**31)))
        try:
            return np.concatenate([batch.reset(np.array([0]), c[None]) for c in contexts])
        finally:
            batch.close()


@dataclass(frozen=True)
class AgentContext:
    """What the loop tells an agent: its seed, the env's gamma, and the iteration size
    (so an on-policy agent can make one rollout per iteration: n_steps = steps / n_envs)."""

    seed: int
    gamma: float
    steps_per_iteration: int
    n_envs: int
    device: str = "cpu"


class Agent(abc.ABC):
    """An RL agent learning on a vectorised env that it does not own.

    ``learn`` is called once per iteration with n_step env steps and must continue from the
    env's current state (no reset between iterations). ``value`` is V(s) from the agent's
    critic; agents without one raise ``NotImplementedError``.
    """

    api_version: ClassVar[int] = API_VERSION
    Params: ClassVar[type[PluginParams]] = PluginParams

    @classmethod
    def default_n_envs(cls, n_step: int, horizon: int) -> int:
        """How many envs to step together when the run sets no ``train.n_envs``.

        ``n_step`` is the iteration's env steps and ``horizon`` the env's episode length. The
        loop requires ``n_step % n_envs == 0`` (every env advances equally); an agent whose
        update depends on ``n_envs`` (rollout length, replay ratio) chooses here. The
        default, 8, divides every power-of-two iteration of at least 8 steps.
        """
        return 8

    @classmethod
    def validate_iteration(cls, params: Mapping[str, object], n_step: int, n_envs: int) -> None:
        """Raise ``ValueError`` when ``params`` would not make one iteration of exactly
        ``n_step`` env steps on ``n_envs`` envs (e.g. an explicit rollout length that
        disagrees); resolution reports it before anything is written. The default accepts
        every setting."""
        return None

    @abc.abstractmethod
    def __init__(self, params: PluginParams, env: VecEnv, ctx: AgentContext) -> None: ...

    @classmethod
    def from_params(
        cls, params: Mapping[str, object] | PluginParams | None, env: VecEnv, ctx: AgentContext
    ) -> Self:
        """The agent built from ``params``, validated by its ``Params`` (None: the defaults),
        on the loop's ``env``."""
        if not isinstance(params, PluginParams):
            params = cls.Params.model_validate(dict(params or {}))
        return cls(params, env, ctx)

    @abc.abstractmethod
    def learn(self, n_steps: int, callback: MaybeCallback = None) -> None: ...

    @abc.abstractmethod
    def predict(self, obs: FloatArray, deterministic: bool = True) -> FloatArray: ...

    def value(self, obs: FloatArray) -> FloatArray:
        raise NotImplementedError(f"{type(self).__name__} has no critic V(s)")

    @abc.abstractmethod
    def save(self, path: str, include_buffers: bool = True) -> None:
        """Write the agent (weights and optimiser state) to ``path`` (a file).

        ``include_buffers=False`` (the final model) may leave out what only resuming needs,
        such as a replay buffer.
        """

    @abc.abstractmethod
    def load(self, path: str) -> None:
        """Restore what :meth:`save` wrote into this agent."""

    def load_policy(self, path: str) -> None:
        """Optional: restore only what acting needs from what :meth:`save` wrote to ``path``.

        ``sprl evaluate`` and ``sprl watch`` call it; resuming calls :meth:`load`. The default
        is :meth:`load`. An agent with large state that only training needs (SAC's replay
        buffer) skips reading it, so a checkpoint is evaluated without it.
        """
        self.load(path)

    def set_checkpoint_store(self, store: str) -> None:
        """Optional: a folder of the run that outlives single checkpoints, the agent's own.

        The loop calls it before the first checkpoint. Large state that changes little between
        checkpoints (SAC's replay buffer) can live there in pieces that a checkpoint's files
        name, so that :meth:`save` with buffers writes only what changed. :meth:`load` must
        find them from its ``path`` alone (by a path relative to it), files that a kept
        checkpoint names must not change, and the run keeps its last two checkpoints, each a
        folder beside the others. The default ignores it.
        """
        return None

    def set_logger(self, logger: Logger) -> None:
        """Send the agent's own diagnostics (losses, ...) to ``logger``; optional.

        ``logger`` is a stable-baselines3 ``Logger`` (``record(key, value)``) that the loop
        dumps once per iteration at the run's env steps (``train.loggers``); it must survive
        :meth:`load`. The default ignores it.
        """
        return None


def is_discount(value: object) -> bool:
    """Whether ``value`` can be a discount factor gamma: a real number in [0, 1] (not a bool,
    not NaN)."""
    ok = isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool)
    return ok and 0.0 <= float(value) <= 1.0  # type: ignore[arg-type]


@dataclass
class CurriculumContext:
    """What the loop hands a curriculum at construction.

    ``value_fn`` maps observations to V(s) (the agent's critic) and ``initial_obs_fn`` maps
    contexts to initial observations; together they give the critic estimator V(s0, c).
    ``initial(family)`` is the env's initial distribution p_0: 'gaussian' (G-SPRL) or
    'particles' (the others). ``horizon`` tells time-limit ends from terminations.
    """

    space: ContextSpace
    target: Distribution
    initial: Callable[[str], Distribution]
    rng: np.random.Generator
    gamma: float
    value_fn: Callable[[FloatArray], FloatArray] | None = None
    policy_fn: Callable[[FloatArray], FloatArray] | None = None
    initial_obs_fn: Callable[[FloatArray, np.random.Generator], FloatArray] | None = None
    steps_per_iteration: int = 0
    # The env's episode length T: an episode of T steps was cut by the time limit (bootstrap
    # from V(s_T)), a shorter one terminated. None: unknown, every end counts as a termination.
    horizon: int | None = None


@dataclass(frozen=True)
class Snapshot:
    """The curriculum's current distribution, for logs and plots.

    ``particles`` (n, d) with optional ``weights`` (n,) sum to one; ``extra`` holds
    representation-specific arrays (G-SPRL mean / covariance, NP-SPRL cell probabilities).
    Written to ``snapshots/iter_XXXXX.npz`` in the same format ``sprl barycenter`` reads.
    """

    particles: FloatArray
    weights: FloatArray | None = None
    extra: dict[str, FloatArray] = field(default_factory=dict)


P = TypeVar("P", bound=PluginParams)


def _state_key(name: str) -> str:
    # Private attributes keep readable keys: checkpoints name "log", not "_log".
    return name.lstrip("_")


def target_free(cls: type) -> bool:
    """Whether the curriculum class ``cls`` declares, in its own body, that it never reads
    the target (``uses_target = False``). An inherited False does not count: a subclass of
    Random that samples from ``ctx.target`` must not have its runs shared."""
    return cls.__dict__.get("uses_target", True) is False


def _stored(value: object) -> object:
    """What a checkpoint keeps of one state field: a copy, or the copied ``state_dict()`` of a
    field that has one (an estimator, a torch module or optimiser)."""
    state_dict = getattr(value, "state_dict", None)
    if callable(state_dict):
        return copy.deepcopy(state_dict())
    return copy.deepcopy(value)


class Curriculum(abc.ABC, Generic[P]):
    """A context distribution p_k and its update rule.

    The loop calls :meth:`sample` at episode resets (batched), :meth:`update` once per
    iteration after ``n_offset`` iterations with the episodes finished since the previous
    call, and :meth:`observe` with every batch of finished episodes (also during the offset,
    so estimators and buffers see all data).

    A subclass names its parameter model once, as the type argument: ``class
    MyCurriculum(Curriculum[MyParams])`` sets ``Params = MyParams`` and types ``self.params``.
    It declares the attributes a resumed run needs in ``state_fields``; :meth:`state_dict`
    and :meth:`load_state_dict` copy exactly those (each class lists its own, the base
    collects them over the class hierarchy) plus the curriculum's RNG, so a field cannot be
    saved and forgotten on load, and a resumed run draws the same next samples.
    """

    api_version: ClassVar[int] = API_VERSION
    Params: ClassVar[type[PluginParams]] = PluginParams
    params: P
    # Attributes that make up the curriculum's state (beyond its RNG). A field whose value has
    # state_dict() / load_state_dict() (an estimator, a torch module or optimiser) is stored
    # as its state_dict and loaded into the instance's own object; every other value is
    # copied. Checkpoint keys are the names without leading underscores.
    state_fields: ClassVar[tuple[str, ...]] = ()
    # Set True to receive every transition through observe_transitions (VDS needs them).
    needs_transitions: ClassVar[bool] = False
    # Set False when the curriculum never reads ctx.target (Random, ALP-GMM, ...): its runs
    # on different targets then train the same policy, so `sprl reproduce` trains one run per
    # seed and evaluates it on each target (docs/reproductions.md, "Shared runs"). It counts
    # only where a class sets it itself (target_free): a subclass that does not restate it
    # may read the target. A plugin kit check (sprlcli.testing) builds such a curriculum on
    # two targets and compares what it draws.
    uses_target: ClassVar[bool] = True
    # The name tables and figures show (e.g. "WB-SPRL"); empty: the entry-point name.
    display_name: ClassVar[str] = ""
    # CurriculumContext fields it cannot work without (e.g. "value_fn"); the training loop
    # always provides them, sprl.make_curriculum refuses to build without them.
    requires: ClassVar[tuple[str, ...]] = ()
    # Contexts a snapshot draws where the distribution has no particles of its own.
    snapshot_samples: ClassVar[int] = SNAPSHOT_SAMPLES

    def __init_subclass__(cls, **kwargs: object) -> None:
        super().__init_subclass__(**kwargs)
        declared = _params_argument(cls)
        if declared is None:
            return
        if "Params" not in cls.__dict__:
            cls.Params = declared
        elif not issubclass(cls.Params, declared):
            raise TypeError(
                f"{cls.__qualname__}.Params is {cls.Params.__qualname__}, but the class "
                f"derives from Curriculum[{declared.__qualname__}]"
            )

    def __init__(self, params: P, ctx: CurriculumContext) -> None:
        self.params = params
        self.ctx = ctx
        self.rng = ctx.rng

    @classmethod
    def from_params(
        cls, params: Mapping[str, object] | PluginParams | None, ctx: CurriculumContext
    ) -> Self:
        """The curriculum built from ``params``, validated by its ``Params`` (None: the
        defaults), on ``ctx``."""
        if not isinstance(params, PluginParams):
            params = cls.Params.model_validate(dict(params or {}))
        return cls(params, ctx)  # type: ignore[arg-type]  # Params is P (__init_subclass__)

    @abc.abstractmethod
    def sample(self, n: int) -> FloatArray:
        """Draw ``n`` contexts, shape (n, d), inside the context bounds."""

    def observe(self, batch: EpisodeBatch) -> None:  # noqa: B027 - optional hook
        """See finished episodes (called before :meth:`update` and during the offset)."""

    def observe_transitions(  # noqa: B027 - optional hook
        self,
        obs: FloatArray,
        actions: FloatArray,
        rewards: FloatArray,
        next_obs: FloatArray,
        dones: BoolArray,
        contexts: FloatArray,
    ) -> None:
        """See one vectorised step (only when ``needs_transitions``).

        Row i of every array belongs to env slot i; ``next_obs`` is the true successor (the
        terminal observation for a slot whose episode just ended, ``dones[i]`` True) and
        ``contexts`` the context slot i was playing during this step.
        """

    def episodes_abandoned(self) -> None:  # noqa: B027 - optional hook
        """Every env slot was just reset without finishing its episode (the start of training
        and after a resume): forget per-slot state of episodes in flight."""

    def update(self, batch: EpisodeBatch) -> dict[str, object]:
        """Update p_k; returns what decided the update (logged to ``updates.jsonl``, and its
        scalar entries as the ``cur_*`` columns of ``metrics.csv``)."""
        return {}

    @staticmethod
    def snapshot_rng() -> np.random.Generator:
        """A generator seeded with :data:`SNAPSHOT_SEED`: what snapshots draw from, so logging
        a snapshot never moves ``self.rng`` and equal distributions give equal snapshots."""
        return np.random.default_rng(SNAPSHOT_SEED)

    def snapshot(self) -> Snapshot:
        """The current p_k for logs and plots (``snapshots/iter_XXXXX.npz``).

        The default is ``snapshot_samples`` draws of :meth:`sample` with ``self.rng`` swapped
        for :meth:`snapshot_rng`; override it where ``sample`` changes other state (a counter,
        a queue) or where the distribution has particles or weights of its own.
        """
        rng, self.rng = self.rng, self.snapshot_rng()
        try:
            return Snapshot(particles=np.asarray(self.sample(self.snapshot_samples)))
        finally:
            self.rng = rng

    @classmethod
    def state_names(cls) -> tuple[str, ...]:
        """Every ``state_fields`` entry of the class and its bases, bases first."""
        names: list[str] = []
        for klass in reversed(cls.__mro__):
            for name in vars(klass).get("state_fields", ()):
                if name not in names:
                    names.append(name)
        return tuple(names)

    def state_dict(self) -> dict[str, object]:
        """The RNG's state and a copy of every state field (see ``state_fields``)."""
        state: dict[str, object] = {"rng": self.rng.bit_generator.state}
        for name in self.state_names():
            state[_state_key(name)] = _stored(getattr(self, name))
        return state

    def load_state_dict(self, state: Mapping[str, object]) -> None:
        """Restore what :meth:`state_dict` returned (copies: ``state`` stays the caller's)."""
        names = self.state_names()
        missing = [k for k in ("rng", *map(_state_key, names)) if k not in state]
        if missing:
            raise KeyError(
                f"{type(self).__name__} state lacks {', '.join(missing)} (a checkpoint of "
                "another curriculum, or of a version that did not keep them)"
            )
        rng_state = state["rng"]
        assert isinstance(rng_state, Mapping)  # what state_dict stored: bit_generator.state
        self.rng.bit_generator.state = rng_state
        for name in names:
            value = state[_state_key(name)]
            load = getattr(getattr(self, name, None), "load_state_dict", None)
            if value is not None and callable(load):
                load(copy.deepcopy(value))
            else:
                setattr(self, name, copy.deepcopy(value))


def _params_argument(cls: type) -> type[PluginParams] | None:
    """The Params model named by a ``Curriculum[X]`` base of ``cls`` (None: no such base)."""
    for base in cls.__dict__.get("__orig_bases__", ()):
        origin = typing.get_origin(base)
        args = typing.get_args(base)
        if isinstance(origin, type) and issubclass(origin, Curriculum) and args:
            arg = args[0]
            if isinstance(arg, type) and issubclass(arg, PluginParams):
                return arg
    return None


PLUGIN_KINDS: dict[str, type] = {"envs": EnvPlugin, "agents": Agent, "curricula": Curriculum}
