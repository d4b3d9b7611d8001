"""The stable-baselines3 ``VecEnv`` through which every agent sees a contextual env.

It adds to a :class:`sprlcli.api.BatchEnv` what Algorithm 1 needs: at every reset of a slot
a context is drawn from the curriculum (batched over the slots that reset together), every
finished episode becomes one :class:`EpisodeRecord` (exactly once) and a Monitor-style
``info["episode"]`` (``r``, ``l``, ``t``) for SB3's episode statistics, and the horizon is
enforced uniformly. Success of an episode means the env reported success at any step.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np
from stable_baselines3.common.vec_env import VecEnv

from sprlcli.api import BatchEnv, EpisodeBatch, EpisodeRecord, FloatArray
from sprlcli.errors import TrainingDiverged

ContextSource = Callable[[int], np.ndarray]
TransitionHook = Callable[
    [np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray], None
]


class CurriculumVecEnv(VecEnv):
    """Auto-resetting vector env with per-episode contexts and episode records."""

    def __init__(
        self,
        batch: BatchEnv,
        context_source: ContextSource,
        gamma: float,
        horizon: int,
        transition_hook: TransitionHook | None = None,
        reset_hook: Callable[[], None] | None = None,
    ) -> None:
        super().__init__(batch.num_envs, batch.observation_space, batch.action_space)
        self.batch = batch
        self.context_source = context_source
        self.gamma = gamma
        self.horizon = horizon
        self.transition_hook = transition_hook
        self.reset_hook = reset_hook  # told when every slot's episode is dropped by reset()
        n = batch.num_envs
        self.contexts = np.zeros((n, 0))
        self._ret = np.zeros(n)
        self._disc = np.zeros(n)
        self._discount = np.ones(n)
        self._len = np.zeros(n, dtype=int)
        self._success = np.zeros(n, dtype=bool)
        # Typed as the batch's observations: step() stores whatever float dtype they come in.
        self._obs: FloatArray = np.zeros((n, *batch.observation_space.shape), dtype=np.float32)
        self._initial_obs = self._obs.copy()
        self._actions: np.ndarray | None = None
        # Per step with finished episodes: (contexts, disc, ret, success, len, initial_obs).
        self._finished: list[tuple[np.ndarray, ...]] = []
        self.total_steps = 0
        self._t0 = time.perf_counter()  # Monitor's "t": seconds since the env was made

    # -- VecEnv API ---------------------------------------------------------------------------

    def reset(self) -> np.ndarray:
        if self.reset_hook is not None:
            self.reset_hook()
        self._obs = self._obs.copy()  # an earlier caller may still hold the old array
        self._reset_slots(np.arange(self.num_envs))
        return self._obs

    def step_async(self, actions: np.ndarray) -> None:
        actions = np.asarray(actions)
        # Agents may run without torch's distribution checks (sprl_agents.sb3), so a diverged
        # policy is caught here, before NaN reaches the env and the episode records.
        if not np.isfinite(actions).all():
            bad = ~np.isfinite(actions.reshape(len(actions), -1)).all(axis=1)
            raise TrainingDiverged(
                f"the agent sent non-finite actions (NaN or inf) to env slots "
                f"{np.flatnonzero(bad).tolist()} after {self.total_steps} env steps: training "
                "has diverged (a learning rate too large for this task, or NaN / inf in the "
                "observations or rewards)."
            )
        self._actions = actions

    def step_wait(self):
        assert self._actions is not None, "step_wait() without step_async()"
        obs, rew, term, trunc, succ = self.batch.step(self._actions)
        # One copy into an array this env owns: SB3 keeps it as its last observation while
        # _reset_slots writes the new episodes' first observations into it.
        obs = np.array(obs, dtype=np.float32)
        self.total_steps += self.num_envs
        self._ret += rew
        self._disc += self._discount * rew
        self._discount *= self.gamma
        self._len += 1
        self._success |= succ
        trunc = trunc | (self._len >= self.horizon)
        done = term | trunc
        if self.transition_hook is not None:
            # Copies: the resets below overwrite these rows with the next episodes' starts.
            self.transition_hook(
                self._obs.copy(), self._actions, rew, obs.copy(), done, self.contexts.copy()
            )
        infos: list[dict] = [{} for _ in range(self.num_envs)]
        idx = np.flatnonzero(done)
        if idx.size:
            self._record(idx)
            terminal = obs[idx]  # fancy indexing copies: the resets below overwrite obs[idx]
            time_limit = (trunc[idx] & ~term[idx]).tolist()
            success = self._success[idx].tolist()
            returns, lengths = self._ret[idx].tolist(), self._len[idx].tolist()
            elapsed = round(time.perf_counter() - self._t0, 6)
            for j, i in enumerate(idx.tolist()):
                infos[i] = {
                    "terminal_observation": terminal[j],
                    "TimeLimit.truncated": time_limit[j],
                    "is_success": success[j],
                    # Monitor's record, so SB3's ep_info_buffer (rollout/ep_rew_mean) fills.
                    "episode": {"r": returns[j], "l": lengths[j], "t": elapsed},
                }
            self._obs = obs
            self._reset_slots(idx)
        else:
            self._obs = obs
        return self._obs, rew.astype(np.float32), done, infos

    def _record(self, idx: np.ndarray) -> None:
        """Keep the finished episodes of slots ``idx`` as arrays (records are built on pop)."""
        self._finished.append(
            (
                self.contexts[idx],
                self._disc[idx],
                self._ret[idx],
                self._success[idx],
                self._len[idx],
                self._initial_obs[idx],
            )
        )

    def _reset_slots(self, idx: np.ndarray) -> None:
        contexts = np.asarray(self.context_source(len(idx)), dtype=np.float64)
        if self.contexts.shape[1] != contexts.shape[1]:
            self.contexts = np.zeros((self.num_envs, contexts.shape[1]))
        self.contexts[idx] = contexts
        self._obs[idx] = self.batch.reset(idx, contexts)
        self._initial_obs[idx] = self._obs[idx]
        self._ret[idx] = 0.0
        self._disc[idx] = 0.0
        self._discount[idx] = 1.0
        self._len[idx] = 0
        self._success[idx] = False

    @property
    def finished(self) -> list[EpisodeRecord]:
        """The episodes finished since the last pop, in the order they finished."""
        return [
            EpisodeRecord(
                context=c.copy(),
                discounted_return=float(d),
                ret=float(r),
                success=bool(s),
                length=int(n),
                initial_obs=o.copy(),
            )
            for chunk in self._finished
            for c, d, r, s, n, o in zip(*chunk, strict=True)
        ]

    def pop_finished(self) -> list[EpisodeRecord]:
        out = self.finished
        self._finished = []
        return out

    def pop_finished_batch(self, dim: int) -> EpisodeBatch:
        """The episodes finished since the last pop as one :class:`EpisodeBatch` (no records).

        Equal to ``EpisodeBatch.from_records(self.pop_finished(), dim)``, built from the
        per-step arrays with one concatenation per field.
        """
        chunks, self._finished = self._finished, []
        if not chunks:
            return EpisodeBatch.from_records([], dim)
        c, d, r, s, n, o = (np.concatenate(f) for f in zip(*chunks, strict=True))
        return EpisodeBatch(
            contexts=c.astype(float, copy=False),
            discounted_returns=d,
            returns=r,
            successes=s,
            lengths=n,
            initial_obs=o,
        )

    def close(self) -> None:
        self.batch.close()

    # SB3 calls these for wrappers and seeding; the batch owns its own seeding.
    def get_attr(self, attr_name, indices=None):
        return [getattr(self, attr_name, None) for _ in self._indices(indices)]

    def set_attr(self, attr_name, value, indices=None) -> None:
        setattr(self, attr_name, value)

    def env_method(self, method_name, *args, indices=None, **kwargs):
        raise AttributeError(f"CurriculumVecEnv has no per-env method {method_name!r}")

    def env_is_wrapped(self, wrapper_class, indices=None):
        return [False for _ in self._indices(indices)]

    def seed(self, seed=None):
        return [None] * self.num_envs

    def _indices(self, indices):
        if indices is None:
            return range(self.num_envs)
        if isinstance(indices, int):
            return [indices]
        return indices
