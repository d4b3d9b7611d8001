"""PPO and SAC from stable-baselines3 as sprl agents.

Every keyword of the SB3 constructor is a parameter (``--set agent.<name>=...``); names are
checked against the constructor's signature and values against its type hints, so a typo is
an error rather than a silently ignored key. The default network is the paper's: three
hidden layers of 128 units with tanh, for policy and value. In YAML, ``activation_fn`` is a
name (``tanh``, ``relu``, ``elu``, ...) rather than a Python class.
"""

from __future__ import annotations

import contextlib
import inspect
import math
import os
import re
import warnings
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
import torch
from pydantic import ConfigDict, TypeAdapter, ValidationError, model_validator
from stable_baselines3 import PPO, SAC
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.distributions import DiagGaussianDistribution
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.preprocessing import is_image_space

from sprlcli.api import API_VERSION, Agent, AgentContext, PluginParams
from sprlcli.errors import TrainingDiverged, did_you_mean, excerpt

from . import replay_store

ACTIVATIONS: dict[str, type[torch.nn.Module]] = {
    "tanh": torch.nn.Tanh,
    "relu": torch.nn.ReLU,
    "elu": torch.nn.ELU,
    "leaky_relu": torch.nn.LeakyReLU,
    "gelu": torch.nn.GELU,
    "silu": torch.nn.SiLU,
}
# Constructor arguments the loop owns.
_RESERVED = {"self", "policy", "env", "seed", "device", "verbose", "_init_setup_model"}
DEFAULT_POLICY_KWARGS: dict[str, Any] = {"net_arch": [128, 128, 128], "activation_fn": "tanh"}


def sb3_parameters(algo: type[BaseAlgorithm]) -> dict[str, inspect.Parameter]:
    """The user-settable constructor parameters of an SB3 algorithm."""
    sig = inspect.signature(algo.__init__)
    return {k: p for k, p in sig.parameters.items() if k not in _RESERVED}


def _check_value(algo: type[BaseAlgorithm], name: str, value: Any) -> Any:
    """``value`` coerced to the constructor's type hint (e.g. '1e-4' -> 0.0001)."""
    hint = sb3_parameters(algo)[name].annotation
    if hint is inspect.Parameter.empty or isinstance(hint, str):
        return value
    try:
        adapter = TypeAdapter(hint)
    except Exception:  # hints pydantic cannot express (SB3 classes) are not checked
        return value
    try:
        # Lax mode would read `n_epochs: true` as 1; a boolean must match a bool hint as is.
        coerced = adapter.validate_python(value, strict=isinstance(value, bool))
    except ValidationError as exc:
        raise ValueError(
            f"{name}={excerpt(value)} is not a valid {hint}: {exc.errors()[0]['msg']}"
        ) from None
    # Keep callables (schedules) and containers as given; take coerced scalars.
    return coerced if isinstance(coerced, (int, float, str, bool)) else value


@dataclass(frozen=True)
class Range:
    """The values a numeric SB3 parameter may take: ``low`` < / <= value <= ``high``."""

    low: float | None = None
    high: float | None = None
    low_open: bool = False
    also: tuple[float, ...] = ()  # special values SB3 gives a meaning (gradient_steps=-1)

    def describe(self) -> str:
        parts = []
        if self.low is not None:
            parts.append(f"{'>' if self.low_open else '>='} {self.low:g}")
        if self.high is not None:
            parts.append(f"<= {self.high:g}")
        text = " and ".join(parts) or "finite"
        return text + "".join(f" (or {a:g})" for a in self.also)

    def holds(self, value: float) -> bool:
        if value in self.also:
            return True
        if self.low is not None and (value <= self.low if self.low_open else value < self.low):
            return False
        return self.high is None or value <= self.high


# What SB3 and torch need of each parameter. SB3 asserts only a few of these, some only when
# training starts (after the run directory exists), and accepts the rest silently (gamma=2,
# n_epochs=0, clip_range=-0.2 train nonsense); torch's Adam refuses a negative or NaN rate.
PARAM_RANGES: dict[str, Range] = {
    "learning_rate": Range(0.0),
    "n_steps": Range(1),
    "batch_size": Range(1),
    "n_epochs": Range(1),
    "gamma": Range(0.0, 1.0),
    "gae_lambda": Range(0.0, 1.0),
    "clip_range": Range(0.0, low_open=True),
    "clip_range_vf": Range(0.0, low_open=True),
    "max_grad_norm": Range(0.0, low_open=True),
    "target_kl": Range(0.0, low_open=True),
    "stats_window_size": Range(1),
    "buffer_size": Range(1),
    "learning_starts": Range(0),
    "tau": Range(0.0, 1.0),
    "train_freq": Range(1),
    "gradient_steps": Range(1, also=(-1,)),
    "target_update_interval": Range(1),
    "sde_sample_freq": Range(1, also=(-1,)),
}


def check_ranges(name: str, value: Any) -> None:
    """ValueError naming ``name`` when a numeric value is non-finite or outside its range.

    Schedules, strings ('auto' entropy) and None are SB3's to interpret and pass unchecked.
    """
    if name == "train_freq" and isinstance(value, (list, tuple)) and value:
        value = value[0]  # (frequency, unit)
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return
    rng = PARAM_RANGES.get(name, Range())
    if not math.isfinite(value) or not rng.holds(value):
        raise ValueError(f"{name}={excerpt(value)} is out of range: it must be {rng.describe()}")


def check_tensorboard_log(value: Any) -> None:
    """SB3 creates the folder when training starts; check now that it can."""
    if value is None:
        return
    path = Path(str(value)).expanduser()
    probe = path
    while not probe.exists() and probe != probe.parent:
        probe = probe.parent
    if not probe.is_dir() or not os.access(probe, os.W_OK | os.X_OK):
        raise ValueError(
            f"tensorboard_log={excerpt(str(value))}: {probe} is not a writable folder, so SB3 "
            "could not create its logs there"
        )


# Keyword dicts SB3 passes on to another class: the parameter that chooses the class (None:
# always the algorithm's "MlpPolicy") and the arguments SB3 itself gives that class.
_FORWARDED: dict[str, tuple[str | None, set[str]]] = {
    "policy_kwargs": (None, {"observation_space", "action_space", "lr_schedule"}),
    "rollout_buffer_kwargs": (
        "rollout_buffer_class",
        {"buffer_size", "observation_space", "action_space", "device", "gamma", "gae_lambda"}
        | {"n_envs"},
    ),
    "replay_buffer_kwargs": (
        "replay_buffer_class",
        {"buffer_size", "observation_space", "action_space", "device", "n_envs"}
        | {"optimize_memory_usage"},
    ),
}


def check_forwarded_kwargs(algo: type[BaseAlgorithm], extra: Mapping[str, Any]) -> None:
    """ValueError naming a key of ``policy_kwargs`` / ``rollout_buffer_kwargs`` /
    ``replay_buffer_kwargs`` that the class SB3 builds from them does not take.

    SB3 would raise a TypeError only when the agent is built, after a run folder exists (and
    ``sprl reproduce --dry-run`` would pass). A custom class (``rollout_buffer_class`` ...) or
    one taking ``**kwargs`` is left to SB3.
    """
    from stable_baselines3.common.buffers import ReplayBuffer, RolloutBuffer

    defaults: dict[str, type] = {
        "policy_kwargs": algo.policy_aliases["MlpPolicy"],
        "rollout_buffer_kwargs": RolloutBuffer,
        "replay_buffer_kwargs": ReplayBuffer,
    }
    for name, (chooser, given_by_sb3) in _FORWARDED.items():
        kwargs = extra.get(name)
        if not isinstance(kwargs, Mapping) or (chooser and extra.get(chooser) is not None):
            continue
        params = inspect.signature(defaults[name]).parameters  # the constructor's, less self
        if any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values()):
            continue
        allowed = sorted(set(params) - given_by_sb3)
        for key in kwargs:
            if key not in allowed:
                why = "SB3 sets it itself" if key in given_by_sb3 else "unknown key"
                hint = did_you_mean(str(key), allowed, clause=True) or "."
                raise ValueError(
                    f"{name}.{key}: {why} for {defaults[name].__name__}{hint} "
                    f"Allowed: {', '.join(allowed) or 'none'}"
                )


def check_net_arch(net_arch: Any) -> None:
    """A list of positive layer widths, or a dict of such lists (pi / vf / qf)."""
    layers = net_arch.values() if isinstance(net_arch, dict) else [net_arch]
    for widths in layers:
        ok = isinstance(widths, (list, tuple)) and all(
            isinstance(w, int) and not isinstance(w, bool) and w >= 1 for w in widths
        )
        if not ok:
            raise ValueError(
                f"policy_kwargs.net_arch={excerpt(net_arch)}: give hidden layer widths as "
                "positive integers, e.g. [128, 128] or {pi: [64], vf: [64]}"
            )


class SB3Params(PluginParams):
    """Any keyword of the SB3 constructor; checked against ``algo``'s signature."""

    model_config = ConfigDict(extra="allow")
    algo: ClassVar[type[BaseAlgorithm]]

    @model_validator(mode="after")
    def _known_keys(self) -> SB3Params:
        allowed = sb3_parameters(self.algo)
        extra = self.model_extra
        assert extra is not None  # extra="allow" keeps the SB3 keyword arguments in a dict
        for key, value in extra.items():
            if key == "tensorboard_log":
                raise ValueError(
                    "tensorboard_log is not an agent parameter in sprl: use --logger "
                    "tensorboard (train.loggers), which writes RUN/tensorboard/ with the "
                    "metrics rows and SB3's losses, keyed by env steps"
                )
            if key not in allowed:
                hint = did_you_mean(key, allowed, clause=True) or "."
                raise ValueError(
                    f"unknown parameter '{key}' of {self.algo.__name__}{hint} "
                    f"Allowed: {', '.join(sorted(allowed))}"
                )
            value = extra[key] = _check_value(self.algo, key, value)
            check_ranges(key, value)
        check_tensorboard_log(extra.get("tensorboard_log"))
        check_forwarded_kwargs(self.algo, extra)
        build_policy_kwargs(extra.get("policy_kwargs"))  # names must resolve
        return self

    @classmethod
    def extra_parameters(cls) -> list[dict[str, Any]]:
        """Every settable SB3 keyword with SB3's default and docstring text, for ``sprl
        plugins show``; where sprl chooses the default instead, that choice is shown."""
        docs = _param_docs(cls.algo)
        rows = []
        for name, p in sb3_parameters(cls.algo).items():
            required = p.default is inspect.Parameter.empty
            default = SPRL_DEFAULTS.get(name, None if required else p.default)
            ann = p.annotation
            rows.append(
                {
                    "name": name,
                    "type": ann if isinstance(ann, str) else _hint_name(ann),
                    "default": default
                    if isinstance(default, (int, float, str, bool, dict, list)) or default is None
                    else repr(default),
                    "required": False,  # the loop supplies what SB3 requires (env, policy)
                    "description": docs.get(name, ""),
                }
            )
        return rows


# Defaults sprl sets where SB3's would not fit the loop (shown by `sprl plugins show`).
SPRL_DEFAULTS: dict[str, Any] = {
    "policy_kwargs": DEFAULT_POLICY_KWARGS,
    "gamma": "the env's gamma",
    "n_steps": "steps_per_iteration / n_envs (PPO: one rollout per iteration)",
    "batch_size": "min(64, rollout) for PPO; SB3's for SAC",
    "gradient_steps": "n_envs for SAC (the single-env replay ratio)",
}


def _hint_name(ann: Any) -> str:
    if ann is inspect.Parameter.empty:
        return "any"
    return ann.__name__ if isinstance(ann, type) else str(ann).replace("typing.", "")


def _param_docs(algo: type[BaseAlgorithm]) -> dict[str, str]:
    """``:param name: text`` entries of an SB3 class docstring, each on one line."""
    doc = inspect.getdoc(algo) or ""
    found = re.findall(r":param (\w+):(.*?)(?=\n\s*:param |\n\s*:\w|\Z)", doc, re.DOTALL)
    return {name: " ".join(text.split()) for name, text in found}


class PPOParams(SB3Params):
    algo = PPO


class SACParams(SB3Params):
    algo = SAC


def build_policy_kwargs(
    raw: dict[str, Any] | None, default_optimizer_kwargs: dict[str, Any] | None = None
) -> dict[str, Any]:
    """Policy kwargs with the paper's default net and activation names resolved.

    With SB3's default optimizer (Adam) the fused implementation is used unless the
    optimizer kwargs choose otherwise: the same update, one kernel for all parameters instead
    of a Python loop over them (about 15 % of a point-mass PPO update on a CPU). SB3's
    policies fill their own optimizer defaults only when no optimizer kwargs are given at all
    (PPO's: Adam ``eps=1e-5``), so an agent passes them as ``default_optimizer_kwargs`` to keep
    them when the kwargs are built here.
    """
    kw: dict[str, Any] = dict(DEFAULT_POLICY_KWARGS)
    kw.update(raw or {})
    check_net_arch(kw.get("net_arch"))
    if "optimizer_class" not in kw:
        given = kw.get("optimizer_kwargs")
        opt = dict(default_optimizer_kwargs or {}) if given is None else dict(given)
        if not {"fused", "foreach", "differentiable"} & opt.keys():
            opt["fused"] = True
        kw["optimizer_kwargs"] = opt
    act = kw.get("activation_fn")
    if isinstance(act, str):
        if act not in ACTIVATIONS:
            raise ValueError(f"unknown activation_fn '{act}'; allowed: {', '.join(ACTIVATIONS)}")
        kw["activation_fn"] = ACTIVATIONS[act]
    return kw


@contextlib.contextmanager
def without_distribution_checks() -> Iterator[None]:
    """torch.distributions' argument checks off, restored afterwards.

    SB3 builds a fresh ``Normal`` for every rollout step and minibatch, and checking its
    parameters and samples is about 10 % of a point-mass PPO iteration. The one failure they
    catch, a diverged policy emitting NaN, the loop's VecEnv reports itself (non-finite
    actions, :class:`sprlcli.errors.TrainingDiverged`).
    """
    dist = torch.distributions.Distribution
    before = dist._validate_args  # no public getter
    dist.set_default_validate_args(False)
    try:
        yield
    finally:
        dist.set_default_validate_args(before)


def _predicts_gaussian_mean(policy: Any, obs: np.ndarray) -> bool:
    """Whether ``policy.predict(obs, deterministic=True)`` is SB3's ActorCriticPolicy taking
    the mean of a diagonal Gaussian over a Box action space, unsquashed, for a batch of
    non-image Box observations (what :meth:`PPOAgent.predict` computes directly)."""
    cls = type(policy)
    return (
        isinstance(policy, ActorCriticPolicy)
        and all(
            getattr(cls, name) is getattr(ActorCriticPolicy, name)
            for name in ("predict", "_predict", "get_distribution", "_get_action_dist_from_latent")
        )
        and type(policy.action_dist) is DiagGaussianDistribution
        and not policy.squash_output
        and isinstance(policy.action_space, gym.spaces.Box)
        and isinstance(policy.observation_space, gym.spaces.Box)
        and not is_image_space(policy.observation_space)
        and obs.ndim == len(policy.observation_space.shape) + 1
        and obs.shape[1:] == policy.observation_space.shape
    )


class SB3Agent(Agent):
    """Shared adapter: the loop's VecEnv goes in, ``learn`` continues where it stopped."""

    api_version = API_VERSION
    algo: ClassVar[type[BaseAlgorithm]]
    # What the algorithm's SB3 policy uses when given no optimizer kwargs.
    sb3_optimizer_defaults: ClassVar[dict[str, Any]] = {}

    def __init__(self, params: SB3Params, env: Any, ctx: AgentContext) -> None:
        self.params = params
        self.ctx = ctx
        self.env = env
        self._logger: Any = None
        kwargs = self.constructor_kwargs(params, ctx)
        with warnings.catch_warnings():
            # PPO warns when n_steps * n_envs is not a multiple of batch_size; sprl's defaults
            # and the paper's settings choose that (the last minibatch is smaller), so the
            # raw UserWarning on every run is noise.
            warnings.filterwarnings("ignore", message="You have specified a mini-batch size")
            self.model = self.algo(
                "MlpPolicy", env, seed=ctx.seed, device=ctx.device, verbose=0, **kwargs
            )

    def constructor_kwargs(self, params: SB3Params, ctx: AgentContext) -> dict[str, Any]:
        kwargs = dict(params.model_extra or {})
        kwargs.setdefault("gamma", ctx.gamma)
        kwargs["policy_kwargs"] = build_policy_kwargs(
            kwargs.get("policy_kwargs"), self.sb3_optimizer_defaults
        )
        return kwargs

    def learn(self, n_steps: int, callback: Any = None) -> None:
        with without_distribution_checks():
            self.model.learn(total_timesteps=n_steps, callback=callback, reset_num_timesteps=False)
        # Checked before the loop evaluates or checkpoints, so no NaN policy is ever saved.
        bad = [
            name
            for name, p in self.model.policy.named_parameters()
            if not bool(torch.isfinite(p).all())
        ]
        if bad:
            raise TrainingDiverged(
                f"the {self.algo.__name__} update made non-finite (NaN or inf) weights in "
                f"{', '.join(bad[:3])}{' and more' if len(bad) > 3 else ''}: training has "
                "diverged (a learning rate too large for this task, or NaN / inf in the "
                "observations or rewards)."
            )

    def predict(self, obs: np.ndarray, deterministic: bool = True) -> np.ndarray:
        # The checks of the Normal SB3 builds per call only check; SB3's actions are the same.
        with without_distribution_checks():
            action, _ = self.model.predict(obs, deterministic=deterministic)
        return action

    def save(self, path: str, include_buffers: bool = True) -> None:
        self.model.save(path)

    def load(self, path: str) -> None:
        # algo.load (not set_parameters) also restores num_timesteps and the schedules'
        # progress, so SAC does not repeat its random warm-up after a resume.
        self.model = self.algo.load(path, env=self.env, device=self.ctx.device)
        if self._logger is not None:  # a loaded model starts with SB3's default logger
            self.model.set_logger(self._logger)

    def set_logger(self, logger: Any) -> None:
        self._logger = logger
        self.model.set_logger(logger)


class PPOAgent(SB3Agent):
    """PPO (Schulman et al., 2017). One rollout of n_step env steps per iteration by default:
    ``n_steps = steps_per_iteration // n_envs`` unless set."""

    Params = PPOParams
    algo = PPO
    model: PPO  # what algo builds and loads: its policy has the critic (predict_values)
    sb3_optimizer_defaults: ClassVar[dict[str, Any]] = {"eps": 1e-5}  # ActorCriticPolicy's

    @classmethod
    def default_n_envs(cls, n_step: int, horizon: int) -> int:
        """32 or 16 envs when they fit the iteration, else 8.

        PPO collects one rollout of ``n_step`` env steps per iteration whatever ``n_envs`` is
        (``n_steps = n_step // n_envs``), so more envs cut the per-step overhead of the loop
        (one policy forward and SB3's bookkeeping per vectorised step) but also cut every
        env's rollout into shorter pieces, each ending in a bootstrapped (biased, early in
        training) GAE tail. The largest of 32 and 16 that divides ``n_step`` and leaves every
        env a rollout of at least one horizon is used (point-mass: 32, 128 >= 100 steps; maze:
        16, 625 >= 200): over 12 seeds x 30 point-mass iterations, 16 and 32 envs learn alike
        within seed noise while 64 (rollouts of 64 < 100 steps) lags (docs/performance.md).
        """
        for n in (32, 16):
            if n_step % n == 0 and n_step // n >= horizon:
                return n
        return super().default_n_envs(n_step, horizon)

    @classmethod
    def validate_iteration(cls, params: Mapping[str, Any], n_step: int, n_envs: int) -> None:
        """An explicit n_steps must make one rollout of exactly n_step env steps."""
        n_steps = params.get("n_steps")
        if n_steps is not None and n_steps * n_envs != n_step:
            raise ValueError(
                f"agent.n_steps={n_steps} x train.n_envs={n_envs} = {n_steps * n_envs} env "
                f"steps per rollout, but train.steps_per_iteration={n_step}: PPO "
                "would then collect a different number of steps per iteration. Leave n_steps "
                f"unset (it becomes {n_step // n_envs}) or make them agree."
            )

    def constructor_kwargs(self, params: SB3Params, ctx: AgentContext) -> dict[str, Any]:
        kwargs = super().constructor_kwargs(params, ctx)
        kwargs.setdefault("n_steps", max(1, ctx.steps_per_iteration // ctx.n_envs))
        rollout = kwargs["n_steps"] * ctx.n_envs
        kwargs.setdefault("batch_size", min(64, rollout))
        kwargs["batch_size"] = min(kwargs["batch_size"], rollout)
        return kwargs

    def value(self, obs: np.ndarray) -> np.ndarray:
        policy = self.model.policy
        with torch.no_grad():
            t, _ = policy.obs_to_tensor(obs)
            return policy.predict_values(t).cpu().numpy().reshape(-1)

    def predict(self, obs: np.ndarray, deterministic: bool = True) -> np.ndarray:
        """Actions for a batch of observations, those of ``PPO.predict``.

        The deterministic action of SB3's default policy (a diagonal Gaussian, Box spaces) is
        the Gaussian's mean, mu(s) = action_net(forward_actor(features(s))), clipped to the
        action box. This computes it with the same modules, without SB3's per-call checks, its
        switch of every module to eval mode and the ``Normal`` it builds only to read its mean:
        the same actions bit for bit (a test pins it) in about 40 % less time a call (290 us
        against 470 us for 50 point-mass observations), and the calls are most of an
        evaluation (its episodes step together, one call a step). Anything else goes through
        SB3.
        """
        policy = self.model.policy
        obs = np.asarray(obs)
        if not (deterministic and _predicts_gaussian_mean(policy, obs)):
            return super().predict(obs, deterministic)
        space = policy.action_space
        assert isinstance(space, gym.spaces.Box)  # _predicts_gaussian_mean checked it
        if policy.training:  # as SB3 sets it (all modules at once), at ~80 us a call
            policy.set_training_mode(False)
        with torch.no_grad():
            features = super(ActorCriticPolicy, policy).extract_features(
                torch.as_tensor(obs, device=policy.device), policy.pi_features_extractor
            )
            mean = policy.action_net(policy.mlp_extractor.forward_actor(features))
        actions = mean.cpu().numpy().reshape((-1, *space.shape))
        return np.clip(actions, space.low, space.high)


class SACAgent(SB3Agent):
    """SAC (Haarnoja et al., 2018). V(s) is estimated as min_k Q_k(s, pi(s)) with the
    deterministic policy action. The replay buffer is checkpointed with the weights, in
    segments: a checkpoint writes only those its iteration changed (:mod:`.replay_store`).

    SB3 counts ``train_freq`` in vectorised steps, so ``n_envs`` would change the replay ratio
    were ``gradient_steps`` not n_envs (below): SAC keeps the base default of 8 envs.
    """

    Params = SACParams
    algo = SAC
    model: SAC  # what algo builds and loads: actor, critics and the replay buffer's save/load

    def __init__(self, params: SB3Params, env: Any, ctx: AgentContext) -> None:
        super().__init__(params, env, ctx)
        self._store_dir: Path | None = None  # set by the loop: checkpoints/agent_store
        self._replay: replay_store.SegmentedReplayStore | None = None

    def constructor_kwargs(self, params: SB3Params, ctx: AgentContext) -> dict[str, Any]:
        kwargs = super().constructor_kwargs(params, ctx)
        # SB3 counts train_freq in vectorised steps (n_envs transitions each); n_envs gradient
        # steps per update keep the replay ratio of the single-env algorithm.
        kwargs.setdefault("gradient_steps", ctx.n_envs)
        return kwargs

    def value(self, obs: np.ndarray) -> np.ndarray:
        policy = self.model.policy
        with torch.no_grad():
            t, _ = policy.obs_to_tensor(obs)
            act = policy.actor(t, deterministic=True)
            q = torch.cat(policy.critic(t, act), dim=1)
            return q.min(dim=1).values.cpu().numpy()

    def set_checkpoint_store(self, store: str) -> None:
        self._store_dir = Path(store)

    def save(self, path: str, include_buffers: bool = True) -> None:
        """The weights to ``path``; with ``include_buffers`` also the replay buffer: its changed
        segments into the checkpoint store and a manifest to ``path + '.replay.json'``
        (:mod:`.replay_store`), or, without a store, all of it pickled to ``path + '.replay.pkl'``.
        """
        super().save(path)
        if not include_buffers:  # checkpoints need the buffer to resume; a final model does not
            return
        buffer = self.model.replay_buffer
        if self._store_dir is None or buffer is None or not replay_store.supports(buffer):
            self.model.save_replay_buffer(path + ".replay.pkl")
            return
        # The state of the last load or save says which segments are new, if it was this store.
        if self._replay is None or self._replay.store.resolve() != self._store_dir.resolve():
            self._replay = replay_store.SegmentedReplayStore(self._store_dir)
        self._replay.save(
            buffer, Path(path + replay_store.MANIFEST_SUFFIX), self.model.num_timesteps
        )

    def load_policy(self, path: str) -> None:
        """The actor and critics of ``path`` without its replay buffer (evaluating, watching)."""
        super().load(path)
        self._replay = None

    def load(self, path: str) -> None:
        super().load(path)
        self._replay = None
        manifest = Path(path + replay_store.MANIFEST_SUFFIX)
        buffer = path + ".replay.pkl"
        if manifest.exists():
            assert self.model.replay_buffer is not None  # SAC.load builds it
            store = replay_store.SegmentedReplayStore(manifest.parent)
            self.model.replay_buffer = store.load(
                self.model.replay_buffer, manifest, self.model.num_timesteps
            )
            self._replay = store
        elif os.path.exists(buffer):
            self.model.load_replay_buffer(buffer)
