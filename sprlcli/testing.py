"""A test kit for sprl plugins, as stable-baselines3 ships ``check_env``.

Call the checks from a plugin's own pytest suite::

    from sprlcli.testing import check_curriculum

    def test_my_curriculum_meets_the_contract():
        check_curriculum(MyCurriculum, {"n_particles": 50})

:func:`check_curriculum` drives a curriculum through the training loop's own
:class:`~sprlcli.vecenv.CurriculumVecEnv` on a tiny synthetic contextual env (no simulator, no
agent: stand-in critic and policy functions), :func:`check_env_plugin` steps an env plugin a
few times, and :func:`check_agent` builds an agent on the synthetic env, learns a few steps and
saves and loads it. Each raises :class:`PluginCheckError` (an ``AssertionError``, so pytest
shows it as a failed assertion) naming the plugin and the property it breaks. sprl's own suite
runs them over every installed entry point (``tests/test_plugin_kit.py``).
"""

from __future__ import annotations

import copy
import dataclasses
import pickle
import shutil
import tempfile
from collections.abc import Callable, Collection, Mapping, Sequence
from pathlib import Path
from typing import Any, cast

import gymnasium as gym
import numpy as np

from sprlcli import state_pickle
from sprlcli.api import (
    Agent,
    AgentContext,
    BatchEnv,
    Curriculum,
    CurriculumContext,
    EnvPlugin,
    EpisodeBatch,
    EvalProtocol,
    PluginParams,
    Snapshot,
    target_free,
)
from sprlcli.contexts import ContextSpace, Distribution, Gaussian

__all__ = [
    "PluginCheckError",
    "SPACE",
    "SyntheticBatch",
    "check_agent",
    "check_curriculum",
    "check_env_plugin",
    "make_curriculum_context",
    "synthetic_initial_obs",
]


class PluginCheckError(AssertionError):
    """A plugin breaks a property of its contract; the message names both."""

    def __init__(self, plugin: str, prop: str, detail: str) -> None:
        self.plugin = plugin
        self.prop = prop
        self.detail = detail
        super().__init__(f"{plugin} fails '{prop}': {detail}")


def _label(kind: str, cls: type) -> str:
    return f"{kind} {cls.__module__}:{cls.__qualname__}"


# --------------------------------------------------------------------------- synthetic env

# The point-mass box with a coarse grid, so grid curricula (NP-SPRL, ACL) stay cheap.
SPACE = ContextSpace(
    low=np.array([-4.0, 0.5]), high=np.array([4.0, 8.0]), names=("c0", "c1"), grid=(10, 10)
)
ACTION_SPACE = gym.spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
GAMMA = 0.95
HORIZON = 4  # short episodes: many finished episodes from few steps
N_ENVS = 8
STEPS = 20  # vectorised steps per iteration: 160 env steps, about 40 episodes


def _unit(space: ContextSpace, contexts: np.ndarray) -> np.ndarray:
    return (np.asarray(contexts, dtype=float) - space.low) / (space.high - space.low)


def default_target(space: ContextSpace) -> Gaussian:
    """A narrow target in one corner of the box, with a density (G- and NP-SPRL need one)."""
    width = space.high - space.low
    mean = space.low + 0.75 * width
    return Gaussian(mean, np.diag((0.1 * width) ** 2), space.low, space.high)


def far_target(space: ContextSpace) -> Gaussian:
    """A target in the opposite corner from :func:`default_target` (the ``uses_target``
    check builds a curriculum on both)."""
    width = space.high - space.low
    return Gaussian(space.low + 0.25 * width, np.diag((0.1 * width) ** 2), space.low, space.high)


def synthetic_value(space: ContextSpace, contexts: np.ndarray) -> np.ndarray:
    """J(c) of the synthetic env: 10 at the target's mean, falling off over the box, so
    the SPRL methods' performance threshold (delta = 4) holds in part of it only."""
    u = _unit(space, contexts)
    return 10.0 * np.exp(-np.sum((u - 0.75) ** 2, axis=-1) / (2 * 0.25**2))


def synthetic_initial_obs(space: ContextSpace) -> Callable[[np.ndarray, Any], np.ndarray]:
    """``initial_obs_fn`` of :class:`SyntheticBatch`: s0 = (0, normalised context)."""

    def initial_obs(contexts: np.ndarray, rng: Any = None) -> np.ndarray:
        u = _unit(space, np.atleast_2d(contexts))
        return np.concatenate([np.zeros((len(u), 1)), u], axis=1).astype(np.float32)

    return initial_obs


class SyntheticBatch(BatchEnv):
    """``num_envs`` copies of a deterministic contextual env with no simulator.

    The observation is (t / horizon, normalised context); every step pays
    ``(J(c) - 0.1 |a|^2) / horizon``; an episode whose J(c) exceeds 8 succeeds and terminates
    after two steps (so episodes of both lengths reach the curriculum), every other episode
    is cut at the horizon by the loop's VecEnv.
    """

    def __init__(self, num_envs: int, space: ContextSpace = SPACE, horizon: int = HORIZON) -> None:
        self.num_envs = num_envs
        self.space = space
        self.horizon = horizon
        self.observation_space = gym.spaces.Box(
            -np.inf, np.inf, shape=(1 + space.dim,), dtype=np.float32
        )
        self.action_space = ACTION_SPACE
        self.contexts = np.tile(space.low, (num_envs, 1))
        self.t = np.zeros(num_envs, dtype=int)

    def _obs(self) -> np.ndarray:
        u = _unit(self.space, self.contexts)
        return np.concatenate([(self.t / self.horizon)[:, None], u], axis=1).astype(np.float32)

    def reset(self, idx: np.ndarray, contexts: np.ndarray) -> np.ndarray:
        self.contexts[idx] = contexts
        self.t[idx] = 0
        return self._obs()[idx]

    def step(
        self, actions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        a = np.asarray(actions, dtype=float).reshape(self.num_envs, -1)
        self.t += 1
        j = synthetic_value(self.space, self.contexts)
        reward = (j - 0.1 * np.sum(a**2, axis=1)) / self.horizon
        success = (j > 8.0) & (self.t >= 2)
        none = np.zeros(self.num_envs, dtype=bool)
        return self._obs(), reward, success.copy(), none, success


def standin_value_fn(obs: np.ndarray) -> np.ndarray:
    """A critic V(s) for curricula that need one: smooth and deterministic, shape (n,)."""
    obs = np.asarray(obs, dtype=float).reshape(len(obs), -1)
    return np.tanh(obs.mean(axis=1))


def standin_policy_fn(action_space: gym.spaces.Box) -> Callable[[np.ndarray], np.ndarray]:
    """A deterministic policy pi(s) inside ``action_space``, shape (n, *action_shape)."""
    low = np.asarray(action_space.low, dtype=float)
    high = np.asarray(action_space.high, dtype=float)
    mid, half = (low + high) / 2.0, (high - low) / 2.0

    def policy(obs: np.ndarray) -> np.ndarray:
        obs = np.asarray(obs, dtype=float).reshape(len(obs), -1)
        phase = np.tanh(obs.sum(axis=1) - 1.0).reshape((-1,) + (1,) * len(low.shape))
        return (mid + 0.5 * half * phase).astype(np.float32)

    return policy


# --------------------------------------------------------------------------- fixture builder


def _as_env(env: EnvPlugin | type[EnvPlugin] | None) -> EnvPlugin | None:
    if env is None or isinstance(env, EnvPlugin):
        return env
    return env.from_params()


def make_curriculum_context(
    space: ContextSpace | Sequence[Any] | None = None,
    target: Distribution | str | None = None,
    initial: Distribution | Callable[[str], Distribution] | None = None,
    seed: int = 0,
    *,
    env: EnvPlugin | type[EnvPlugin] | None = None,
    gamma: float | None = None,
    horizon: int | None = None,
    steps_per_iteration: int = N_ENVS * STEPS,
    action_space: gym.spaces.Box | None = None,
    value_fn: Callable[[np.ndarray], np.ndarray] | None = None,
    policy_fn: Callable[[np.ndarray], np.ndarray] | None = None,
    initial_obs_fn: Callable[[np.ndarray, np.random.Generator], np.ndarray] | None = None,
) -> CurriculumContext:
    """A :class:`CurriculumContext` for a curriculum's unit tests, every field filled.

    It is the context ``sprl.make_curriculum`` builds (same defaults, same code), plus
    stand-ins for what the training loop would take from the agent: ``value_fn``,
    ``policy_fn`` (actions in ``action_space``, default a 2-D box [-1, 1]) and, without an
    env, ``initial_obs_fn`` (that of :class:`SyntheticBatch`). Without ``env`` the space
    defaults to :data:`SPACE` and the target to a narrow Gaussian in its corner; with it, to
    the env's space and default target, its initial distributions, gamma and horizon. Set a
    field to ``None`` afterwards to test a curriculum without it.
    """
    from sprlcli.pyapi import _as_space, curriculum_context

    plugin = _as_env(env)
    if plugin is None:
        space = SPACE if space is None else _as_space(space)
        if target is None:
            target = default_target(space)
    ctx = curriculum_context(
        env=plugin,
        space=space,
        target=target,
        initial=initial,
        seed=seed,
        gamma=gamma if gamma is not None else (None if plugin else GAMMA),
        value_fn=value_fn or standin_value_fn,
        policy_fn=policy_fn or standin_policy_fn(action_space or ACTION_SPACE),
        initial_obs_fn=initial_obs_fn,
        steps_per_iteration=steps_per_iteration,
        horizon=horizon if horizon is not None else (None if plugin else HORIZON),
        where="sprlcli.testing.make_curriculum_context",
    )
    if ctx.initial_obs_fn is None:
        ctx.initial_obs_fn = synthetic_initial_obs(ctx.space)
    return ctx


# --------------------------------------------------------------------------- small checks


def _require(ok: bool, plugin: str, prop: str, detail: str) -> None:
    if not ok:
        raise PluginCheckError(plugin, prop, detail)


def _validate_params(
    cls: type[EnvPlugin] | type[Agent] | type[Curriculum[Any]],
    params: PluginParams | Mapping[str, Any] | None,
    plugin: str,
) -> PluginParams:
    if isinstance(params, PluginParams):
        return params
    try:
        return cls.Params.model_validate(dict(params or {}))
    except Exception as exc:  # a pydantic ValidationError, or a validator's own error
        raise PluginCheckError(
            plugin, "Params", f"Params({dict(params or {})}) does not validate: {exc}"
        ) from exc


def _check_contexts(
    x: Any, n: int | None, space: ContextSpace, plugin: str, prop: str, what: str
) -> np.ndarray:
    """``x`` is (n, d), finite and inside the box (up to rounding)."""
    x = np.asarray(x)
    _require(
        x.ndim == 2 and x.shape[1] == space.dim,
        plugin,
        prop,
        f"{what} has shape {x.shape}, expected (n, {space.dim})",
    )
    if n is not None:
        _require(len(x) == n, plugin, prop, f"{what} has {len(x)} rows, expected {n}")
    _require(bool(np.isfinite(x).all()), plugin, prop, f"{what} has non-finite values")
    _check_in_box(x, space, 1e-9, plugin, prop, what)
    return x


def _check_in_box(
    x: np.ndarray, space: ContextSpace, spill: float, plugin: str, prop: str, what: str
) -> None:
    """Every row of ``x`` inside the box widened by ``spill`` of each axis' range."""
    margin = spill * (space.high - space.low)
    outside = ~np.all((x >= space.low - margin) & (x <= space.high + margin), axis=1)
    if outside.any():
        raise PluginCheckError(
            plugin,
            prop,
            f"{what}: {int(outside.sum())} of {len(x)} contexts outside the box "
            f"[{space.low}, {space.high}], e.g. {x[outside][0]}",
        )


def _check_snapshot(snap: Any, space: ContextSpace, plugin: str) -> None:
    prop = "snapshot"
    _require(isinstance(snap, Snapshot), plugin, prop, f"snapshot() returned {type(snap)}")
    p = _check_contexts(snap.particles, None, space, plugin, prop, "Snapshot.particles")
    _require(len(p) > 0, plugin, prop, "Snapshot.particles is empty")
    if snap.weights is not None:
        w = np.asarray(snap.weights, dtype=float)
        _require(
            w.shape == (len(p),),
            plugin,
            prop,
            f"Snapshot.weights has shape {w.shape}, expected ({len(p)},)",
        )
        _require(
            bool(np.isfinite(w).all() and (w >= 0).all()),
            plugin,
            prop,
            "Snapshot.weights has negative or non-finite entries",
        )
        _require(
            abs(w.sum() - 1.0) < 1e-6, plugin, prop, f"Snapshot.weights sum to {w.sum():.9g}, not 1"
        )
    for key, value in snap.extra.items():
        # Snapshots are written to .npz files: object arrays would need pickle to read.
        _require(
            np.asarray(value).dtype != object,
            plugin,
            prop,
            f"Snapshot.extra['{key}'] is not a numeric array",
        )


def _same(a: np.ndarray, b: np.ndarray) -> bool:
    return a.shape == b.shape and bool(np.array_equal(a, b, equal_nan=True))


# --------------------------------------------------------------------------- curricula


class _Driver:
    """Plays a curriculum as Algorithm 1 does, through the loop's own ``CurriculumVecEnv``:
    contexts drawn at resets, transitions to ``observe_transitions`` when asked for, the
    finished episodes to ``observe`` and ``update``. Actions come from ``ctx.policy_fn``."""

    def __init__(self, cur: Curriculum, batch: BatchEnv, horizon: int) -> None:
        # Imported when a check runs (here and below): it imports stable-baselines3 and
        # torch, which importing the kit for make_curriculum_context alone does not need.
        from sprlcli.vecenv import CurriculumVecEnv

        self.cur = cur
        space = cur.ctx.space
        self.drawn: list[np.ndarray] = []

        def source(n: int) -> np.ndarray:
            c = np.asarray(cur.sample(n))
            self.drawn.append(c)
            return space.project(c)

        hook = cur.observe_transitions if type(cur).needs_transitions else None
        self.vec = CurriculumVecEnv(
            batch,
            source,
            cur.ctx.gamma,
            horizon,
            transition_hook=hook,
            reset_hook=cur.episodes_abandoned,
        )
        self.obs = self.vec.reset()

    def iteration(self, steps: int) -> tuple[EpisodeBatch, Any]:
        # CurriculumVecEnv passes on its BatchEnv's Box spaces and observes plain arrays.
        action_space = cast(gym.spaces.Box, self.vec.action_space)
        policy = self.cur.ctx.policy_fn or standin_policy_fn(action_space)
        for _ in range(steps):
            obs, *_ = self.vec.step(policy(self.obs))
            self.obs = cast(np.ndarray, obs)
        batch = self.vec.pop_finished_batch(self.cur.ctx.space.dim)
        self.cur.observe(batch)
        return batch, self.cur.update(batch)

    def close(self) -> None:
        self.vec.close()


class _CurriculumCheck:
    """The properties :func:`check_curriculum` checks, one method each, over instances that
    :meth:`build` makes alike (same params and context, differing only in the seed)."""

    def __init__(
        self,
        cls: type[Curriculum],
        params: PluginParams,
        env: EnvPlugin | None,
        seed: int,
        n_envs: int,
        steps: int,
        horizon: int,
        n: int,
    ) -> None:
        self.cls, self.params, self.env, self.seed = cls, params, env, seed
        self.n_envs, self.steps, self.horizon, self.n = n_envs, steps, horizon, n
        self.plugin = _label("curriculum", cls)
        self.space = env.context_space if env else SPACE
        self.action_space: gym.spaces.Box = ACTION_SPACE
        if env is not None:  # the stand-in policy must act in the env's action space
            probe = env.make_batch(1, seed)
            self.action_space = probe.action_space
            probe.close()

    def fail(self, prop: str, detail: str) -> PluginCheckError:
        return PluginCheckError(self.plugin, prop, detail)

    def build(self, seed: int, target: Distribution | None = None) -> Curriculum:
        ctx = make_curriculum_context(
            seed=seed,
            target=target,
            env=self.env,
            horizon=self.horizon,
            action_space=self.action_space,
            steps_per_iteration=self.n_envs * self.steps,
        )
        try:
            return self.cls(self.params, ctx)
        except Exception as exc:
            detail = f"{self.cls.__name__}(params, ctx) raised {exc!r}"
            raise self.fail("construct", detail) from exc

    def batch_env(self, k: int) -> BatchEnv:
        """The envs of play number ``k``: the same for every instance played ``k``-th."""
        if self.env is None:
            return SyntheticBatch(self.n_envs, self.space, self.horizon)
        return self.env.make_batch(self.n_envs, self.seed + 1000 * k)

    def samples(self, cur: Curriculum, what: str) -> np.ndarray:
        return _check_contexts(cur.sample(self.n), self.n, self.space, self.plugin, "sample", what)

    def play(self, cur: Curriculum, k: int, iterations: int) -> None:
        """``iterations`` iterations of the loop; checks samples, update and snapshot."""
        driver = _Driver(cur, self.batch_env(k), self.horizon)
        try:
            for _ in range(iterations):
                _, info = driver.iteration(self.steps)
                if not (info is None or isinstance(info, Mapping)):
                    raise self.fail(
                        "update", f"update() returned {type(info).__name__}, expected a dict"
                    )
                for c in driver.drawn:
                    _check_contexts(c, None, self.space, self.plugin, "sample", "sample() output")
                driver.drawn.clear()
                _check_snapshot(cur.snapshot(), self.space, self.plugin)
        finally:
            driver.close()

    def snapshot_keeps_state(self, cur: Curriculum, twin: Curriculum) -> None:
        """``cur`` and ``twin`` are alike; a snapshot of ``cur`` must change nothing."""
        before = cur.rng.bit_generator.state
        cur.snapshot()
        if cur.rng.bit_generator.state != before:
            raise self.fail(
                "snapshot keeps the rng",
                "snapshot() drew from self.rng, so logging a snapshot changes the contexts "
                "that follow",
            )
        if not _same(cur.sample(self.n), twin.sample(self.n)):
            raise self.fail(
                "snapshot keeps the state",
                "after snapshot() the next samples differ from those of a twin (same seed, "
                "same episodes) that took no snapshot: snapshot() changes the state, or the "
                "curriculum draws randomness outside ctx.rng",
            )

    def declared_state(self, cur: Curriculum) -> None:
        """``state_fields`` names attributes the instance has."""
        missing = [name for name in type(cur).state_names() if not hasattr(cur, name)]
        if missing:
            raise self.fail(
                "state_fields",
                f"state_fields names {missing}, which a freshly built instance does not have",
            )

    def fields_round_trip(self, cur: Curriculum, state: Mapping[str, Any]) -> None:
        """Loaded into an instance built as a resumed run builds it (same seed), ``cur``'s
        state gives back every attribute: the declared fields, and no state left undeclared."""
        twin = self.build(self.seed)
        twin.load_state_dict(copy.deepcopy(state))
        declared = set(type(cur).state_names())
        for name, value in vars(cur).items():
            if name in _NOT_STATE or name not in vars(twin):
                continue
            if _equal(value, vars(twin)[name]):
                continue
            if name in declared:
                detail = (
                    f"the declared state field '{name}' differs after state_dict() / "
                    "load_state_dict(): an override of either drops or alters it"
                )
            else:
                detail = (
                    f"the attribute '{name}' differs after state_dict() / load_state_dict(): "
                    f"it is state a resumed run would lose; add it to state_fields"
                )
            raise self.fail("state fields round trip", detail)

    def round_trip(self, cur: Curriculum) -> None:
        """A fresh instance that loads ``cur``'s pickled state continues exactly as ``cur``."""
        try:
            state = pickle.loads(state_pickle.dumps(cur.state_dict()))  # as a checkpoint does
        except Exception as exc:
            raise self.fail(
                "state_dict pickles", f"checkpoints pickle state_dict(), which raised {exc!r}"
            ) from exc
        self.fields_round_trip(cur, state)
        other = self.build(self.seed + 1)
        other.load_state_dict(state)
        if not _same(cur.sample(self.n), other.sample(self.n)):
            raise self.fail(
                "state round trip",
                "a fresh instance loaded with state_dict() draws other next samples: a resumed "
                "run would not continue the same curriculum (a field missing from state_dict / "
                "load_state_dict?)",
            )
        self.play(cur, 1, 1)
        self.play(other, 1, 1)
        if not _same(cur.sample(self.n), other.sample(self.n)):
            raise self.fail(
                "state round trip",
                "a loaded instance and the original, given the same episodes, drift apart after "
                "one more update (state that update() uses is missing from state_dict?)",
            )
        if not _same_snapshot(cur.snapshot(), other.snapshot()):
            raise self.fail(
                "state round trip",
                "a loaded instance and the original give different snapshots after one more update",
            )

    def ignores_target(self) -> None:
        """With ``uses_target = False``, two instances built on different targets (same seed)
        draw the same contexts through the same episodes: ``sprl reproduce`` trains such a
        curriculum once per seed for all targets."""
        other = far_target(self.space)
        a, b = self.build(self.seed), self.build(self.seed, target=other)
        same = _same(a.sample(self.n), b.sample(self.n))
        if same:
            self.play(a, 2, 2)
            self.play(b, 2, 2)
            same = _same(a.sample(self.n), b.sample(self.n))
            same = same and _same_snapshot(a.snapshot(), b.snapshot())
        if not same:
            raise self.fail(
                "uses_target",
                "uses_target is False, but an instance built on another target draws other "
                "contexts: the curriculum reads ctx.target, and runs on different targets "
                "would not train the same policy. Leave uses_target True",
            )

    def empty_update(self, cur: Curriculum) -> None:
        empty = EpisodeBatch.from_records([], self.space.dim)
        try:
            cur.observe(empty)
            cur.update(empty)
        except Exception as exc:
            raise self.fail(
                "empty update",
                "observe / update of an empty batch (an iteration in which no episode ended) "
                f"raised {exc!r}",
            ) from exc
        self.samples(cur, "sample() after an empty update")


# What every curriculum holds that is not its state: the construction arguments and the RNG
# (whose state the base class keeps).
_NOT_STATE = frozenset({"params", "ctx", "rng"})


def _equal(a: Any, b: Any) -> bool:
    """Equal values as a checkpoint sees them: arrays and tensors element-wise (NaN equal to
    NaN), containers item by item, objects with a ``state_dict`` by it. Other objects
    (functions, distributions, caches of derived values) are not state and compare equal."""
    if callable(getattr(a, "state_dict", None)) and callable(getattr(b, "state_dict", None)):
        return _equal(a.state_dict(), b.state_dict())
    if type(a).__module__.startswith("torch") and hasattr(a, "shape"):
        import torch

        return isinstance(b, torch.Tensor) and a.shape == b.shape and bool(torch.equal(a, b))
    if isinstance(a, (np.ndarray, np.generic)) or isinstance(b, (np.ndarray, np.generic)):
        x, y = np.asarray(a), np.asarray(b)
        if x.dtype == object or y.dtype == object:
            return x.shape == y.shape and all(map(_equal, x.ravel(), y.ravel()))
        return x.shape == y.shape and bool(np.array_equal(x, y, equal_nan=x.dtype.kind in "fc"))
    if isinstance(a, Mapping) and isinstance(b, Mapping):
        return a.keys() == b.keys() and all(_equal(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(map(_equal, a, b))
    if isinstance(a, float) and isinstance(b, float) and a != a and b != b:
        return True  # NaN
    if a is None or b is None or isinstance(a, (bool, int, float, str, complex)):
        return a == b
    return True


def _same_snapshot(a: Snapshot, b: Snapshot) -> bool:
    if not _same(np.asarray(a.particles), np.asarray(b.particles)):
        return False
    if a.weights is None or b.weights is None:
        return a.weights is None and b.weights is None
    return _same(np.asarray(a.weights), np.asarray(b.weights))


def check_curriculum(
    cls: type[Curriculum],
    params: PluginParams | Mapping[str, Any] | None = None,
    *,
    env: EnvPlugin | type[EnvPlugin] | None = None,
    seed: int = 0,
    iterations: int = 2,
    n_envs: int = N_ENVS,
    steps: int = STEPS,
    horizon: int = HORIZON,
    n: int = 16,
) -> None:
    """Check a curriculum class against the contract; raise :class:`PluginCheckError`.

    The curriculum is built from ``params`` (a ``Params`` instance or a mapping; default:
    its defaults) with :func:`make_curriculum_context`, and played for ``iterations``
    iterations of ``steps`` vectorised steps on ``n_envs`` envs: the synthetic env, or with
    ``env`` that env plugin's own batch envs, episodes cut at ``horizon`` steps. Checked:

    - ``requires`` names fields of :class:`CurriculumContext`, and ``state_fields``
      attributes of the instance;
    - ``sample(n)`` is (n, d), finite and inside the box, before and after every update;
    - ``update`` returns a dict (or None) and ``snapshot()`` stays valid: particles in the
      box, weights non-negative and summing to one when given, numeric extras;
    - ``snapshot()`` does not move the RNG: the next samples equal those of a twin built
      with the same seed and played alike that took no snapshot;
    - ``state_dict()`` pickles; an instance built with the same seed (as a resumed run is)
      that loads it has every attribute of the original back, declared state fields and
      undeclared plain values (arrays, numbers, containers) alike, so state left out of
      ``state_fields`` is named; a fresh instance built with another seed that loads it
      draws the same next samples and stays in lockstep through one more iteration;
    - ``observe`` and ``update`` accept an empty batch (an iteration in which no episode
      ended);
    - with ``uses_target = False`` in the class's own body (:func:`sprlcli.api.target_free`),
      an instance built on another target draws the same contexts and snapshots through the
      same episodes.
    """
    plugin = _label("curriculum", cls)
    fields = [f.name for f in dataclasses.fields(CurriculumContext)]
    unknown = [f for f in getattr(cls, "requires", ()) if f not in fields]
    _require(
        not unknown,
        plugin,
        "requires",
        f"requires names {unknown}, which are not CurriculumContext fields ({', '.join(fields)})",
    )
    check = _CurriculumCheck(
        cls, _validate_params(cls, params, plugin), _as_env(env), seed, n_envs, steps, horizon, n
    )
    cur, twin = check.build(seed), check.build(seed)
    check.declared_state(cur)
    check.samples(cur, f"sample({n}) before any update")
    twin.sample(n)
    _check_snapshot(cur.snapshot(), check.space, plugin)
    twin.snapshot()
    check.play(cur, 0, iterations)
    check.play(twin, 0, iterations)
    check.snapshot_keeps_state(cur, twin)
    check.round_trip(cur)
    check.empty_update(twin)
    if target_free(cls):
        check.ignores_target()


# --------------------------------------------------------------------------- envs

# Targets and initial distributions may spill out of the box by noise (the point-mass gates
# are Gaussians of std 0.01 on its lower edge); the loop projects every context into it.
SPILL = 0.05  # allowed share of each axis' range


def _check_distribution(
    dist: Any,
    space: ContextSpace,
    rng: np.random.Generator,
    plugin: str,
    what: str,
    spill: float = SPILL,
) -> None:
    prop = "distributions"
    _require(
        isinstance(dist, Distribution),
        plugin,
        prop,
        f"{what} is a {type(dist).__name__}, not a sprlcli.contexts.Distribution",
    )
    x = np.asarray(dist.sample(64, rng))
    _require(
        x.shape == (64, space.dim),
        plugin,
        prop,
        f"{what}.sample(64) has shape {x.shape}, expected (64, {space.dim})",
    )
    _require(bool(np.isfinite(x).all()), plugin, prop, f"{what} samples non-finite contexts")
    _check_in_box(x, space, spill, plugin, prop, f"{what}.sample(64)")


def _check_step(out: Any, n: int, obs_shape: tuple[int, ...], plugin: str) -> None:
    prop = "make_batch step"
    _require(
        isinstance(out, tuple) and len(out) == 5,
        plugin,
        prop,
        "step() must return (obs, reward, terminated, truncated, success)",
    )
    obs, rew, term, trunc, succ = (np.asarray(v) for v in out)
    _require(
        obs.shape == (n, *obs_shape),
        plugin,
        prop,
        f"step() obs has shape {obs.shape}, expected {(n, *obs_shape)}",
    )
    _require(bool(np.isfinite(obs).all()), plugin, prop, "step() returned non-finite obs")
    for name, v in (("reward", rew), ("terminated", term), ("truncated", trunc), ("success", succ)):
        _require(
            v.shape == (n,), plugin, prop, f"step() {name} has shape {v.shape}, expected ({n},)"
        )
    _require(bool(np.isfinite(rew.astype(float)).all()), plugin, prop, "non-finite reward")


def _check_env_attributes(cls: type[EnvPlugin], plugin: str) -> None:
    prop = "class attributes"
    _require(0.0 < float(cls.gamma) <= 1.0, plugin, prop, f"gamma={cls.gamma} not in (0, 1]")
    agent = cls.default_agent
    _require(
        agent is None or (isinstance(agent, str) and bool(agent)),
        plugin,
        prop,
        f"default_agent={agent!r} is not an agent name (or None)",
    )
    for name in ("horizon", "n_step"):
        value = getattr(cls, name)
        _require(
            isinstance(value, int) and value >= 1,
            plugin,
            prop,
            f"{name}={value!r} is not a positive int",
        )
    _require(
        isinstance(cls.n_offset, int) and cls.n_offset >= 0,
        plugin,
        prop,
        f"n_offset={cls.n_offset!r} is not a non-negative int",
    )


def _check_space(space: Any, plugin: str) -> ContextSpace:
    prop = "context_space"
    _require(
        isinstance(space, ContextSpace),
        plugin,
        prop,
        f"context_space is a {type(space).__name__}, not a ContextSpace",
    )
    finite = np.isfinite(space.low).all() and np.isfinite(space.high).all()
    _require(bool(finite), plugin, prop, "the box has non-finite bounds")
    if space.grid is not None:
        _require(
            len(space.grid) == space.dim and all(int(g) >= 1 for g in space.grid),
            plugin,
            prop,
            f"grid={space.grid} does not give >= 1 cell per axis",
        )
    if space.support is not None:
        _check_contexts(space.support, None, space, plugin, prop, "support")
    return space


def _check_targets(
    env: EnvPlugin,
    space: ContextSpace,
    rng: np.random.Generator,
    plugin: str,
    outside_targets: Collection[str],
) -> dict[str, Distribution]:
    targets = env.targets()
    prop = "targets"
    _require(
        isinstance(targets, dict) and bool(targets),
        plugin,
        prop,
        "targets() must be a non-empty dict of named distributions",
    )
    default = type(env).default_target
    _require(
        default in targets,
        plugin,
        prop,
        f"default_target '{default}' is not one of {sorted(targets)}",
    )
    for name, dist in targets.items():
        spill = np.inf if name in outside_targets else SPILL
        _check_distribution(dist, space, rng, plugin, f"target '{name}'", spill)
    for family in ("gaussian", "particles"):
        dist = env.initial_distribution(family)
        _check_distribution(dist, space, rng, plugin, f"initial_distribution('{family}')")
    return targets


def _check_evaluation(
    env: EnvPlugin, space: ContextSpace, targets: Mapping[str, Any], plugin: str
) -> None:
    protocol = env.evaluation()
    prop = "evaluation"
    _require(
        isinstance(protocol, EvalProtocol),
        plugin,
        prop,
        f"evaluation() returned {type(protocol).__name__}, not an EvalProtocol",
    )
    _require(protocol.episodes >= 1, plugin, prop, f"episodes={protocol.episodes} < 1")
    unknown = [t for t in protocol.extra_targets if t not in targets]
    _require(not unknown, plugin, prop, f"extra_targets {unknown} are not targets")
    if protocol.contexts is not None:
        _check_contexts(protocol.contexts, None, space, plugin, prop, "EvalProtocol.contexts")


def _random_actions(space: gym.spaces.Box, n: int, rng: np.random.Generator) -> np.ndarray:
    return rng.uniform(space.low, space.high, size=(n, *space.shape)).astype(space.dtype)


def _check_batch(
    batch: Any,
    n_envs: int,
    contexts: np.ndarray,
    steps: int,
    rng: np.random.Generator,
    plugin: str,
) -> tuple[int, ...]:
    """``make_batch``'s envs reset and step with the shapes they declare; the obs shape."""
    prop = "make_batch"
    _require(
        isinstance(batch, BatchEnv),
        plugin,
        prop,
        f"make_batch returned {type(batch).__name__}, not a BatchEnv",
    )
    _require(
        batch.num_envs == n_envs,
        plugin,
        prop,
        f"make_batch({n_envs}) has num_envs={batch.num_envs}",
    )
    for name in ("observation_space", "action_space"):
        box = isinstance(getattr(batch, name), gym.spaces.Box)
        _require(box, plugin, prop, f"its {name} is not a gymnasium Box")
    obs_shape = tuple(batch.observation_space.shape)
    obs = np.asarray(batch.reset(np.arange(n_envs), contexts))
    _require(
        obs.shape == (n_envs, *obs_shape),
        plugin,
        "make_batch reset",
        f"reset() obs has shape {obs.shape}, expected {(n_envs, *obs_shape)}",
    )
    for _ in range(steps):
        out = batch.step(_random_actions(batch.action_space, n_envs, rng))
        _check_step(out, n_envs, obs_shape, plugin)
    one = np.asarray(batch.reset(np.array([0]), contexts[:1]))
    _require(
        one.shape == (1, *obs_shape),
        plugin,
        "make_batch reset",
        f"reset of one slot gives obs of shape {one.shape}",
    )
    return obs_shape


def _check_records(
    batch: BatchEnv,
    cls: type[EnvPlugin],
    space: ContextSpace,
    target: Distribution,
    steps: int,
    rng: np.random.Generator,
    plugin: str,
) -> None:
    """The loop's VecEnv over ``batch``, episodes cut at ``steps``: one record per episode,
    each with a context that was played and a finite discounted return."""
    from sprlcli.vecenv import CurriculumVecEnv

    drawn: list[np.ndarray] = []

    def source(k: int) -> np.ndarray:
        drawn.append(space.project(target.sample(k, rng)))
        return drawn[-1]

    cut = min(cls.horizon, steps)
    vec = CurriculumVecEnv(batch, source, cls.gamma, cut)
    vec.reset()
    for _ in range(cut):
        vec.step(_random_actions(batch.action_space, batch.num_envs, rng))
    episodes = vec.pop_finished_batch(space.dim)
    prop = "episode records"
    _require(
        len(episodes) >= batch.num_envs,
        plugin,
        prop,
        f"{len(episodes)} episodes recorded from {batch.num_envs} envs cut at {cut} steps",
    )
    played = np.concatenate(drawn)
    known = [any(np.array_equal(c, p) for p in played) for c in episodes.contexts]
    _require(all(known), plugin, prop, "an episode record has a context never played")
    finite = np.isfinite(episodes.discounted_returns).all()
    _require(bool(finite), plugin, prop, "non-finite discounted returns")


def _check_single_env(
    env: EnvPlugin, context: np.ndarray, obs_shape: tuple[int, ...], seed: int, plugin: str
) -> None:
    """``make_env`` (optional): observes what the batch observes, reports success."""
    try:
        single = env.make_env()
    except NotImplementedError:
        return
    prop = "make_env"
    try:
        o, _ = single.reset(seed=seed, options={"context": context})
        shape = np.asarray(o).shape
        _require(
            shape == obs_shape,
            plugin,
            prop,
            f"make_env() obs has shape {shape}, the batch's {obs_shape}",
        )
        single.action_space.seed(seed)
        step = single.step(single.action_space.sample())
        _require(
            len(step) == 5 and "is_success" in step[4],
            plugin,
            prop,
            "make_env() step must give (obs, r, term, trunc, info) with info['is_success']",
        )
    finally:
        single.close()


def check_env_plugin(
    cls: type[EnvPlugin],
    params: PluginParams | Mapping[str, Any] | None = None,
    *,
    n_envs: int = 2,
    steps: int = 5,
    seed: int = 0,
    table: bool = True,
    outside_targets: Collection[str] = (),
) -> None:
    """Check an env plugin class against the contract; raise :class:`PluginCheckError`.

    Checked: the class attributes (gamma in (0, 1], horizon, n_step, n_offset); the context
    space; ``default_target`` is a target; every target and both initial distributions
    sample (n, d) contexts inside the box (up to a 5 % spill; the targets named in
    ``outside_targets`` may lie anywhere, for envs that offer targets meant for another
    configuration of the env); the evaluation protocol names known targets and contexts in
    the box; ``make_batch`` resets and steps ``steps`` times with the shapes it declares; the
    loop's VecEnv over it records every episode with a context it played;
    ``initial_observations`` and, when provided, ``make_env`` observe what the batch
    observes. With ``table`` the env's ``agent_table`` and ``curriculum_table`` are checked
    against the installed agents and curricula, as ``sprl plugins check`` does.
    """
    plugin = _label("env", cls)
    params = _validate_params(cls, params, plugin)
    try:
        env = cls(params)
    except Exception as exc:
        detail = f"{cls.__name__}(params) raised {exc!r}"
        raise PluginCheckError(plugin, "construct", detail) from exc
    _check_env_attributes(cls, plugin)
    space = _check_space(env.context_space, plugin)
    rng = np.random.default_rng(seed)
    targets = _check_targets(env, space, rng, plugin, outside_targets)
    _check_evaluation(env, space, targets, plugin)

    target = targets[cls.default_target]
    contexts = space.project(target.sample(n_envs, rng))
    batch = env.make_batch(n_envs, seed)
    try:
        obs_shape = _check_batch(batch, n_envs, contexts, steps, rng, plugin)
        _check_records(batch, cls, space, target, steps, rng, plugin)
    finally:
        batch.close()

    s0 = np.asarray(env.initial_observations(contexts, np.random.default_rng(seed)))
    expected = (len(contexts), *obs_shape)
    prop = "initial_observations"
    _require(s0.shape == expected, plugin, prop, f"shape {s0.shape}, expected {expected}")
    _require(bool(np.isfinite(s0).all()), plugin, prop, "non-finite initial observations")
    _check_single_env(env, contexts[0], obs_shape, seed, plugin)

    if table:
        from sprlcli.registry import env_table_problems

        problems = env_table_problems(cls)
        _require(not problems, plugin, "paper-default tables", "; ".join(problems))


# --------------------------------------------------------------------------- agents


def _check_agent_hooks(
    cls: type[Agent], params: PluginParams, n_envs: int, n_step: int, plugin: str
) -> None:
    """The resolution hooks: a usable default n_envs, and the agent's own iteration check
    accepting the settings it is built with below (as resolution would call it)."""
    for steps, horizon in ((4096, 100), (n_step, HORIZON)):
        n = cls.default_n_envs(steps, horizon)
        _require(
            isinstance(n, int) and not isinstance(n, bool) and n >= 1,
            plugin,
            "default_n_envs",
            f"default_n_envs({steps}, {horizon}) = {n!r}, not a positive int",
        )
    dumped = params.model_dump(mode="json") | dict(params.model_extra or {})
    try:
        cls.validate_iteration(dumped, n_step, n_envs)
    except ValueError as exc:
        raise PluginCheckError(
            plugin,
            "validate_iteration",
            f"validate_iteration(params, {n_step}, {n_envs}) refuses the params the check "
            f"builds the agent with: {exc}",
        ) from exc


def check_agent(
    cls: type[Agent],
    params: PluginParams | Mapping[str, Any] | None = None,
    *,
    n_envs: int = 2,
    learn_steps: int = 64,
    seed: int = 0,
) -> None:
    """Check an agent class against the contract; raise :class:`PluginCheckError`.

    The agent is built on the loop's VecEnv over :class:`SyntheticBatch` and learns
    ``learn_steps`` env steps (0: none). Checked: ``default_n_envs`` gives a positive number of
    envs, and ``validate_iteration`` accepts ``params`` for an iteration of ``n_envs`` x k
    steps; ``predict`` gives one finite action per observation; ``value``, when provided, one
    finite value per observation; ``save`` then ``load`` into an agent built with another seed
    gives the same predictions and values, and the loaded agent can learn on; so does a
    checkpoint saved after ``set_checkpoint_store``, loaded from a run folder that was moved;
    ``load_policy`` of the final model (``include_buffers=False``) gives the same actions.
    """
    from sprlcli.vecenv import CurriculumVecEnv

    plugin = _label("agent", cls)
    params = _validate_params(cls, params, plugin)
    _check_agent_hooks(cls, params, n_envs, learn_steps or 64, plugin)
    context_rng = np.random.default_rng(seed)

    def build(s: int) -> Agent:
        vec = CurriculumVecEnv(
            SyntheticBatch(n_envs), lambda k: SPACE.uniform(k, context_rng), GAMMA, HORIZON
        )
        ctx = AgentContext(
            seed=s, gamma=GAMMA, steps_per_iteration=learn_steps or 64, n_envs=n_envs
        )
        try:
            return cls(params, vec, ctx)
        except Exception as exc:
            raise PluginCheckError(
                plugin, "construct", f"{cls.__name__}(params, vec_env, ctx) raised {exc!r}"
            ) from exc

    def outputs(agent: Agent) -> tuple[np.ndarray, np.ndarray | None]:
        actions = np.asarray(agent.predict(probe, deterministic=True))
        try:
            values = np.asarray(agent.value(probe))
        except NotImplementedError:
            values = None  # agents without a critic may say so
        return actions, values

    probe = synthetic_initial_obs(SPACE)(SPACE.uniform(5, np.random.default_rng(seed + 7)), None)
    agent = build(seed)
    if learn_steps:
        agent.learn(learn_steps)
    actions, values = outputs(agent)
    act_shape = tuple(ACTION_SPACE.shape)
    _require(
        actions.shape == (5, *act_shape),
        plugin,
        "predict",
        f"predict of 5 observations has shape {actions.shape}, expected {(5, *act_shape)}",
    )
    _require(bool(np.isfinite(actions).all()), plugin, "predict", "non-finite actions")
    if values is not None:
        _require(
            values.shape == (5,),
            plugin,
            "value",
            f"value of 5 observations has shape {values.shape}, expected (5,)",
        )
        _require(bool(np.isfinite(values).all()), plugin, "value", "non-finite values")

    def same_actions(loaded: Agent, what: str) -> None:
        _require(
            bool(np.allclose(actions, outputs(loaded)[0], rtol=1e-6, atol=1e-7)),
            plugin,
            "save / load",
            f"a fresh agent that loaded {what} predicts other actions",
        )

    with tempfile.TemporaryDirectory() as tmp:
        path = str(Path(tmp) / "agent.zip")
        agent.save(path, include_buffers=True)
        agent.save(str(Path(tmp) / "final.zip"), include_buffers=False)
        other = build(seed + 1)
        other.load(path)
        same_actions(other, "save()")
        values2 = outputs(other)[1]
        if values is not None:
            _require(
                values2 is not None and bool(np.allclose(values, values2, rtol=1e-6, atol=1e-7)),
                plugin,
                "save / load",
                "a fresh agent that loaded save() gives other values",
            )
        if learn_steps:
            other.learn(learn_steps)  # the resume path: learning continues after load
        # A checkpoint as the loop writes it (with the run's checkpoint store), then the run
        # folder moved: load must find everything from the path alone.
        ckpt = Path(tmp) / "run" / "checkpoints" / "iter_00001"
        ckpt.mkdir(parents=True)
        agent.set_checkpoint_store(str(ckpt.parent / "agent_store"))
        agent.save(str(ckpt / "agent.zip"), include_buffers=True)
        moved = Path(tmp) / "moved"
        shutil.move(str(Path(tmp) / "run"), moved)
        third = build(seed + 2)
        third.load(str(moved / "checkpoints" / "iter_00001" / "agent.zip"))
        same_actions(
            third, "a checkpoint saved with set_checkpoint_store() from a moved run folder"
        )
        if learn_steps:
            third.learn(learn_steps)
        # What `sprl evaluate` and `sprl watch` do: only the policy, from the final model.
        fourth = build(seed + 3)
        fourth.load_policy(str(Path(tmp) / "final.zip"))
        same_actions(fourth, "the final model (save(include_buffers=False)) with load_policy()")
