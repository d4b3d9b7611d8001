"""A curriculum driving any gymnasium env in anyone's training loop.

:class:`CurriculumWrapper` plays the part of sprl's own ``CurriculumVecEnv`` for a single
gymnasium env, in the manner of Syllabus's task wrappers: each ``reset`` draws the episode's
context from the curriculum and passes it as ``reset(options={"context": c})``; each finished
episode goes back to the curriculum as an :class:`~sprlcli.api.EpisodeRecord` (its
``observe``), and the curriculum updates its distribution when the user calls
:meth:`CurriculumWrapper.update` or, with ``update_every=n``, after every n finished episodes.

Each wrapper keeps the episodes it reported since its last update; with several wrapped envs
sharing one curriculum, call one wrapper's ``update`` per round or give each the same
``update_every``.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from sprlcli.api import Curriculum, EpisodeBatch, EpisodeRecord, is_discount
from sprlcli.contexts import as_context
from sprlcli.errors import ConfigError, TrainingDiverged, excerpt


class CurriculumWrapper(gym.Wrapper):
    """Contexts from ``curriculum`` at every reset; finished episodes reported back to it.

    ``env`` must take its context through ``reset(options={"context": c})`` and may report
    ``info["is_success"]`` (an episode succeeds if any of its steps did). A context the caller
    passes in ``options`` is used as given (and reported like a drawn one). Discounted returns
    use ``gamma`` (default: the curriculum's ``ctx.gamma``). Curricula with
    ``needs_transitions`` also see every step, as a batch of one.
    """

    def __init__(
        self,
        env: gym.Env,
        curriculum: Curriculum,
        update_every: int | None = None,
        gamma: float | None = None,
    ) -> None:
        super().__init__(env)
        if not isinstance(curriculum, Curriculum):
            raise ConfigError(
                f"CurriculumWrapper(curriculum={excerpt(curriculum)}): give a curriculum, e.g. "
                "sprl.make_curriculum('wb_sprl', env='point_mass')."
            )
        if update_every is not None and (
            isinstance(update_every, bool)
            or not isinstance(update_every, (int, np.integer))
            or update_every < 1
        ):
            raise ConfigError(
                f"CurriculumWrapper(update_every={update_every!r}): update_every must be a "
                "positive number of episodes, or None to call update() yourself."
            )
        g = curriculum.ctx.gamma if gamma is None else gamma
        if not is_discount(g):
            raise ConfigError(
                f"CurriculumWrapper(gamma={excerpt(g)}): gamma is a number in [0, 1]."
            )
        self.curriculum = curriculum
        self.update_every = update_every
        self.gamma = float(g)
        self.episodes = 0  # finished episodes reported by this wrapper
        self.update_log: list[dict[str, Any]] = []
        self.context: np.ndarray | None = None
        self._pending: list[EpisodeRecord] = []
        self._in_flight = False
        self._started = False

    # -- the gymnasium interface ------------------------------------------------------------

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        if self._in_flight or not self._started:
            # The episode in flight (or, at the start, whatever the curriculum assumed) is
            # abandoned, as the training loop tells its curricula when all its envs reset.
            self.curriculum.episodes_abandoned()
        self._started = True
        options = dict(options or {})
        if options.get("context") is None:
            options["context"] = self.next_context()
        self.context = self._checked_context(options["context"])
        obs, info = self.env.reset(seed=seed, options=options)
        self._obs = np.asarray(obs)
        self._initial_obs = np.asarray(obs, dtype=np.float32).copy()
        self._ret = self._disc = 0.0
        self._discount = 1.0
        self._length = 0
        self._success = False
        self._in_flight = True
        return obs, info

    def step(self, action):
        if not self._in_flight:
            # After the end an episode is reported; a further step would start an unreported
            # one with the old context (gymnasium's own rule: reset first).
            raise gym.error.ResetNeeded(
                "CurriculumWrapper.step() before reset()"
                if not self._started
                else "CurriculumWrapper.step() after the episode ended: call reset() for the "
                "next context first"
            )
        obs, reward, terminated, truncated, info = self.env.step(action)
        reward = float(reward)
        self._ret += reward
        self._disc += self._discount * reward
        self._discount *= self.gamma
        self._length += 1
        self._success = self._success or bool(info.get("is_success", False))
        done = bool(terminated or truncated)
        if self.curriculum.needs_transitions:
            assert self.context is not None  # set by reset(), which step() follows
            self.curriculum.observe_transitions(
                self._obs[None],
                np.asarray(action)[None],
                np.array([reward]),
                np.asarray(obs)[None],
                np.array([done]),
                self.context[None],
            )
        self._obs = np.asarray(obs)
        if done:
            self._finish()
        return obs, reward, terminated, truncated, info

    # -- the curriculum side ----------------------------------------------------------------

    def next_context(self) -> np.ndarray:
        """One context from the curriculum, inside its context space."""
        space = self.curriculum.ctx.space
        return space.project(self.curriculum.sample(1))[0]

    def update(self) -> dict[str, Any]:
        """Update the curriculum with the episodes finished since the last update.

        Returns what decided the update; ``update_log`` gets it with ``after_episodes`` (this
        wrapper's finished episodes so far) and ``batch_episodes`` (how many it saw).
        ``Curriculum.update`` takes that batch of episodes, which is why the wrapper, which
        holds them, is the one to call.
        """
        dim = self.curriculum.ctx.space.dim
        batch = EpisodeBatch.from_records(self._pending, dim)
        self._pending = []
        info = self.curriculum.update(batch) or {}
        # Which episodes the update saw, then the curriculum's own account of it.
        self.update_log.append(
            {"after_episodes": self.episodes, "batch_episodes": len(batch), **info}
        )
        return info

    def _checked_context(self, context: Any) -> np.ndarray:
        space = self.curriculum.ctx.space
        c = as_context(context, space.dim)
        if c is None:
            raise ConfigError(
                f"CurriculumWrapper.reset(): the context {excerpt(context)} is not "
                f"{space.dim} finite numbers ({', '.join(space.names)}), the curriculum's "
                "contexts."
            )
        return c

    def _finish(self) -> None:
        assert self.context is not None  # set by reset(), which step() follows
        if not (np.isfinite(self._ret) and np.isfinite(self._disc)):
            # A NaN return would reach the curriculum's update (numpy's "probabilities contain
            # NaN" in a sampler, far from its cause).
            raise TrainingDiverged(
                f"CurriculumWrapper: the episode with context {excerpt(self.context.tolist())} "
                f"returned {self._ret} (a NaN or infinite reward: a NaN action, or an env "
                "that diverged); it was not reported to the curriculum."
            )
        record = EpisodeRecord(
            context=self.context.copy(),
            discounted_return=self._disc,
            ret=self._ret,
            success=self._success,
            length=self._length,
            initial_obs=self._initial_obs,
        )
        self._in_flight = False
        self._pending.append(record)
        self.episodes += 1
        self.curriculum.observe(EpisodeBatch.from_records([record], record.context.size))
        if self.update_every and self.episodes % self.update_every == 0:
            self.update()
