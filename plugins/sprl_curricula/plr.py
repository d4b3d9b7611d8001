"""Prioritized Level Replay (Jiang et al., 2021) for continuous contexts.

New levels (contexts) are drawn uniformly; with probability p a level is replayed from a
bounded buffer instead, drawn from P = (1 - rho) P_S + rho P_C: P_S ranks the levels by
score S (h = 1 / rank, P_S ∝ h^(1 / beta)) and P_C favours levels not sampled for long
(staleness). A new level enters the buffer while it has room, or in place of the
lowest-scored level when it scores higher.

A level's score is its last episode's, by one of two rules (``score``):

- ``max_mc`` (default, the paper's reference code): mean_t max(R_max - V(s_t), 0) over the
  episode's states s_0 .. s_T, with R_max the highest discounted return seen on the level
  (Jiang et al.'s MaxMC, clipped at 0);
- ``gae``: Jiang et al.'s positive value loss, mean_t max(A_t, 0) with A_t the GAE
  advantages (lambda ``lam``).

V is the agent's critic. On the point-mass paper budget ``gae`` stays below Default on the
target (success 0.12 over 10 seeds) while ``max_mc`` learns both gates (0.85), as the paper
reports (docs/results/point_mass-paper). Unlike the reference code, replay waits until ``min_fill``
levels are in the buffer and staleness counts sampled levels, as in Jiang et al.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Literal

import numpy as np
from pydantic import Field

from sprlcli.api import Curriculum, CurriculumContext, EpisodeBatch, PluginParams, Snapshot
from sprlcli.errors import ConfigError


def gae(
    rewards: np.ndarray,
    values: np.ndarray,
    next_values: np.ndarray,
    terminal: np.ndarray,
    gamma: float,
    lam: float,
) -> np.ndarray:
    """Generalised advantage estimates A_t of one episode (delta_t summed with (gamma lam)^k)."""
    deltas = rewards + gamma * next_values * (1.0 - terminal) - values
    adv = np.zeros_like(deltas)
    acc = 0.0
    for t in range(len(deltas) - 1, -1, -1):
        acc = deltas[t] + gamma * lam * (1.0 - terminal[t]) * acc
        adv[t] = acc
    return adv


def positive_value_loss(advantages: np.ndarray) -> float:
    """PLR's score: the mean of the positive part of the advantages."""
    return float(np.mean(np.clip(advantages, 0.0, None))) if len(advantages) else 0.0


def max_mc_score(max_return: float, values: np.ndarray) -> float:
    """The reference code's score: mean_t max(R_max - V(s_t), 0) over the episode's states.

    R_max is the highest discounted return seen on the level (Jiang et al.'s MaxMC, clipped);
    a level the agent can reach more return on than its critic expects scores high.
    """
    return float(np.mean(np.clip(max_return - values, 0.0, None))) if len(values) else 0.0


def rank_probabilities(scores: np.ndarray, beta: float) -> np.ndarray:
    """P_S(l_i) ∝ (1 / rank(S_i))^(1 / beta), rank 1 for the highest score."""
    order = np.argsort(-scores, kind="stable")
    ranks = np.empty(len(scores))
    ranks[order] = np.arange(1, len(scores) + 1)
    h = (1.0 / ranks) ** (1.0 / beta)
    return h / h.sum()


def staleness_probabilities(last_sampled: np.ndarray, now: int) -> np.ndarray:
    """P_C(l_i) = (c - C_i) / sum_j (c - C_j); uniform when every level is fresh."""
    stale = np.clip(now - last_sampled, 0, None).astype(float)
    if stale.sum() <= 0:
        return np.full(len(stale), 1.0 / len(stale))
    return stale / stale.sum()


def replay_probabilities(
    scores: np.ndarray, last_sampled: np.ndarray, now: int, beta: float, rho: float
) -> np.ndarray:
    """P_replay = (1 - rho) P_S + rho P_C."""
    return (1.0 - rho) * rank_probabilities(scores, beta) + rho * staleness_probabilities(
        last_sampled, now
    )


class PLRParams(PluginParams):
    """PLR's parameters (defaults: Jiang et al.'s rho, beta, p; the reference code's score)."""

    rho: float = Field(0.3, ge=0.0, le=1.0, description="rho: staleness share of P_replay")
    beta: float = Field(0.3, gt=0.0, description="beta: temperature of the rank prioritisation")
    p: float = Field(0.7, ge=0.0, le=1.0, description="p: replay probability")
    buffer_size: int = Field(100, ge=1, description="levels kept in the replay buffer")
    min_fill: int | None = Field(
        None, ge=1, description="levels needed before replay starts (default: buffer_size)"
    )
    score: Literal["max_mc", "gae"] = Field(
        "max_mc",
        description="max_mc: mean positive R_max - V(s_t) over the episode's states (the "
        "paper's reference code); gae: mean positive GAE advantage (Jiang et al.)",
    )
    lam: float = Field(0.95, ge=0.0, le=1.0, description="GAE lambda of the gae score")


class PLR(Curriculum[PLRParams]):
    """Prioritized level replay over a bounded buffer of continuous contexts."""

    display_name = "PLR"
    uses_target = False  # never reads ctx.target
    needs_transitions = True
    requires = ("value_fn",)  # both scores read the agent's critic
    state_fields = (
        # the buffer
        *("levels", "scores", "max_returns", "last_sampled", "clock", "n_replayed", "n_new"),
        # the steps of the episodes in flight, scored when they end
        *("_obs_steps", "_rew_steps", "_base", "_now", "_start", "_scored"),
    )

    def __init__(self, params: PLRParams, ctx: CurriculumContext) -> None:
        super().__init__(params, ctx)
        d = ctx.space.dim
        self.levels = np.zeros((0, d))
        self.scores = np.zeros(0)
        self.max_returns = np.zeros(0)  # per level, the highest discounted return seen (max_mc)
        self.last_sampled = np.zeros(0, dtype=np.int64)
        self.clock = 0  # levels sampled so far: the staleness clock c
        self.n_replayed = 0
        self.n_new = 0
        self._obs_steps: list[np.ndarray] = []  # the steps of the running episodes
        self._rew_steps: list[np.ndarray] = []
        self._base = 0  # global step index of _obs_steps[0]
        self._now = 0  # steps seen
        self._start: np.ndarray | None = None  # per env slot, the step its episode began
        self._scored: list[float] = []

    # ------------------------------------------------------------------ sampling
    @property
    def _min_fill(self) -> int:
        p = self.params
        fill = min(p.buffer_size, p.min_fill if p.min_fill is not None else p.buffer_size)
        support = self.ctx.space.support
        # A finite support has only so many distinct levels (pick-and-place: 51).
        return fill if support is None else min(fill, len(support))

    def _replay_ready(self) -> bool:
        return len(self.levels) >= self._min_fill

    def sample(self, n: int) -> np.ndarray:
        p = self.params
        out = np.empty((n, self.ctx.space.dim))
        for k in range(n):
            self.clock += 1
            if self._replay_ready() and self.rng.random() < p.p:
                probs = replay_probabilities(
                    self.scores, self.last_sampled, self.clock, p.beta, p.rho
                )
                i = int(self.rng.choice(len(probs), p=probs))
                self.last_sampled[i] = self.clock
                out[k] = self.levels[i]
                self.n_replayed += 1
            else:
                out[k] = self.ctx.space.uniform(1, self.rng)[0]
                self.n_new += 1
        return out

    # ------------------------------------------------------------------ scoring
    def observe_transitions(self, obs, actions, rewards, next_obs, dones, contexts) -> None:
        n = len(dones)
        if self._start is None or len(self._start) != n:
            self._start = np.full(n, self._now, dtype=np.int64)
        # Whole steps are stored (one array per step, not per slot): scoring an episode then
        # slices its slot's column out of the steps since it began.
        self._obs_steps.append(np.array(obs, dtype=np.float32).reshape(n, -1))
        self._rew_steps.append(np.array(rewards, dtype=float).reshape(n))
        self._now += 1
        idx = np.flatnonzero(np.asarray(dones, dtype=bool))
        if idx.size == 0:
            return
        lo = int(self._start[idx].min()) - self._base
        obs_block = np.stack(self._obs_steps[lo:])  # (T, n, obs_dim)
        rew_block = np.stack(self._rew_steps[lo:])
        finals = np.asarray(next_obs, dtype=np.float32).reshape(n, -1)[idx]
        seqs = [int(self._start[i]) - self._base - lo for i in idx]
        self._score_episodes(
            [obs_block[k:, i] for k, i in zip(seqs, idx, strict=True)],
            [rew_block[k:, i] for k, i in zip(seqs, idx, strict=True)],
            finals,
            np.asarray(contexts, dtype=float)[idx],
        )
        self._start[idx] = self._now
        drop = int(self._start.min()) - self._base  # steps no running episode needs any more
        if drop > 0:
            del self._obs_steps[:drop], self._rew_steps[:drop]
            self._base += drop

    def _score_episodes(
        self,
        obs: list[np.ndarray],
        rewards: list[np.ndarray],
        finals: np.ndarray,
        contexts: np.ndarray,
    ) -> None:
        if self.ctx.value_fn is None:
            raise RuntimeError("PLR needs the agent's critic: CurriculumContext.value_fn is None")
        lengths = [len(r) for r in rewards]
        states = np.concatenate(obs)
        # One critic call for every state of every episode that just ended.
        v = np.asarray(self.ctx.value_fn(np.concatenate([states, finals])), dtype=float).reshape(-1)
        v_states, v_finals = v[: len(states)], v[len(states) :]
        horizon = self.ctx.horizon
        start = 0
        for context, rew, n, v_last in zip(contexts, rewards, lengths, v_finals, strict=True):
            values = v_states[start : start + n]
            start += n
            # An episode cut by the time limit bootstraps from V(s_T); one that terminated does
            # not. Without a known horizon every end counts as a termination.
            truncated = horizon is not None and n >= horizon
            next_values = np.append(values[1:], v_last if truncated else 0.0)
            terminal = np.zeros(n)
            terminal[-1] = 0.0 if truncated else 1.0
            ret = float(np.sum(rew * self.ctx.gamma ** np.arange(n)))
            i = self._level_index(context)
            best = ret if i is None else max(float(self.max_returns[i]), ret)
            if self.params.score == "gae":
                adv = gae(rew, values, next_values, terminal, self.ctx.gamma, self.params.lam)
                score = positive_value_loss(adv)
            else:  # max_mc over V(s_0) .. V(s_T), as the reference code
                score = max_mc_score(best, np.append(values, v_last))
            self._keep(context, i, score, best)

    def _level_index(self, context: np.ndarray) -> int | None:
        """The buffer slot holding context (a replayed level), or None."""
        if not len(self.levels):
            return None
        tol = 1e-6 * (self.ctx.space.high - self.ctx.space.low)
        same = np.all(np.abs(self.levels - context) <= tol, axis=1)
        return int(np.argmax(same)) if same.any() else None

    def _keep(self, context: np.ndarray, i: int | None, score: float, best: float) -> None:
        """Rescore buffer slot i, or add a new level if there is room or it beats the worst."""
        self._scored.append(score)
        if i is not None:
            self.scores[i], self.max_returns[i] = score, best
            return
        if len(self.levels) < self.params.buffer_size:
            self.levels = np.concatenate([self.levels, context[None]])
            self.scores = np.append(self.scores, score)
            self.max_returns = np.append(self.max_returns, best)
            self.last_sampled = np.append(self.last_sampled, self.clock)
            return
        worst = int(np.argmin(self.scores))
        if score > self.scores[worst]:
            self.levels[worst] = context
            self.scores[worst] = score
            self.max_returns[worst] = best
            self.last_sampled[worst] = self.clock

    def update(self, batch: EpisodeBatch) -> dict[str, Any]:
        scored, self._scored = self._scored, []
        out = {
            "buffer": int(len(self.levels)),
            "replaying": self._replay_ready(),
            "episodes_scored": len(scored),
            "mean_new_score": float(np.mean(scored)) if scored else None,
            "buffer_score_mean": float(self.scores.mean()) if len(self.scores) else None,
            "buffer_score_max": float(self.scores.max()) if len(self.scores) else None,
            "replayed": self.n_replayed,
            "new": self.n_new,
        }
        self.n_replayed = self.n_new = 0
        return out

    # ------------------------------------------------------------------ io
    def snapshot(self) -> Snapshot:
        """Samples of the current mixture (1 - p) uniform + p P_replay, staleness frozen."""
        rng = self.snapshot_rng()
        p = self.params
        out = self.ctx.space.uniform(self.snapshot_samples, rng)
        extra: dict[str, np.ndarray] = {"levels": self.levels.copy(), "scores": self.scores.copy()}
        if self._replay_ready():
            probs = replay_probabilities(self.scores, self.last_sampled, self.clock, p.beta, p.rho)
            replay = rng.random(self.snapshot_samples) < p.p
            out[replay] = self.levels[rng.choice(len(probs), size=int(replay.sum()), p=probs)]
            extra["replay_probabilities"] = probs
        return Snapshot(particles=out, extra=extra)

    def load_state_dict(self, state: Mapping[str, object]) -> None:
        # A checkpoint without best returns was written before `score` existed, so it was
        # trained with gae; continuing it under max_mc would switch the score mid-run.
        if "max_returns" not in state:
            if self.params.score != "gae":
                raise ConfigError(
                    "this PLR checkpoint was trained with the gae score (it keeps no best "
                    "returns: sprl before PLR's `score` parameter); to resume it, set "
                    "`score: gae` under curriculum.params in the run's config.yaml."
                )
            n_levels = len(np.asarray(state.get("levels", ())))
            state = {**state, "max_returns": np.full(n_levels, -np.inf)}  # gae never reads them
        super().load_state_dict(state)

    def episodes_abandoned(self) -> None:
        """The loop reset every slot: the steps of episodes in flight belong to no episode."""
        self._obs_steps, self._rew_steps = [], []
        self._base = self._now
        self._start = None
