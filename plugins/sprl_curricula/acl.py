"""ACL (Graves et al., 2017): an Exp3.S bandit whose arms are the cells of a context grid.

Playing arm a (a context drawn uniformly inside cell a) yields the absolute learning progress
|R - R_last(a)| since the arm was last played. As in the paper (appendix D), that progress is
normalised to [-1, 1] by the running min / max over the whole history instead of Graves'
quantiles. Exp3.S then updates the weights w and samples cells from
pi = (1 - eps) softmax(w) + eps / K.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from pydantic import Field, PositiveInt
from scipy.special import logsumexp, softmax

from sprlcli.api import Curriculum, CurriculumContext, EpisodeBatch, PluginParams, Snapshot
from sprlcli.contexts import grid_cells
from sprlcli.estimators import EpisodeValue, episode_values


def exp3s_policy(w: np.ndarray, eps: float) -> np.ndarray:
    """pi = (1 - eps) softmax(w) + eps / K."""
    return (1.0 - eps) * softmax(w) + eps / len(w)


def normalise_min_max(r: float, r_min: float, r_max: float) -> float:
    """Map r into [-1, 1] by the history's min / max (0 while they coincide)."""
    if r_max <= r_min:
        return 0.0
    return float(np.clip(2.0 * (r - r_min) / (r_max - r_min) - 1.0, -1.0, 1.0))


def exp3s_update(
    w: np.ndarray,
    arm: int,
    reward: float,
    pi: np.ndarray,
    eta: float,
    alpha: float,
    beta: float = 0.0,
) -> np.ndarray:
    """One Exp3.S step (Graves et al., 2017, Alg. 2):
    w_i <- log[(1 - alpha) exp(w_i + eta r~_i) + alpha / (K - 1) sum_{j != i} exp(w_j + eta r~_j)]
    with the importance-weighted reward r~_i = (r 1[i = a] + beta) / pi_i."""
    k = len(w)
    r_tilde = np.full(k, beta)
    r_tilde[arm] += reward
    r_tilde = r_tilde / pi
    z = w + eta * r_tilde
    if k == 1:
        return z - z.max()
    total = logsumexp(z)
    # log sum_{j != i} exp(z_j), stable via log(exp(total) - exp(z_i)).
    others = total + np.log1p(-np.exp(np.minimum(z - total, -1e-12)))
    with np.errstate(divide="ignore"):  # alpha = 1 (t = 1) gives log(0) = -inf, which is fine
        new = np.logaddexp(np.log1p(-alpha) + z, np.log(alpha / (k - 1)) + others)
    # Weights only matter up to a constant (softmax); re-centring keeps them bounded.
    return new - new.max()


def cell_of(contexts: np.ndarray, centers: np.ndarray) -> np.ndarray:
    """Index of the grid cell (nearest centre) of each context."""
    d2 = ((contexts[:, None, :] - centers[None]) ** 2).sum(-1)
    return np.argmin(d2, axis=1)


class ACLParams(PluginParams):
    """ACL's parameters (defaults: the paper's appendix D)."""

    eta: float = Field(0.01, gt=0.0, description="eta: Exp3.S step size of the arm weights")
    eps: float = Field(0.2, ge=0.0, le=1.0, description="epsilon: uniform exploration share")
    grid: PositiveInt | list[PositiveInt] | None = Field(
        None, description="cells per axis (default: the space's grid, then 50)"
    )
    beta: float = Field(0.0, ge=0.0, description="Exp3.S reward offset beta (Graves: 0)")
    alpha: float | None = Field(
        None, ge=0.0, le=1.0, description="Exp3.S weight sharing alpha (None: 1 / t)"
    )
    value: EpisodeValue = Field(
        "discounted_return", description="episode value R whose progress is the reward"
    )


class ACL(Curriculum[ACLParams]):
    """Exp3.S over grid cells with min/max-normalised absolute learning progress."""

    display_name = "ACL"
    uses_target = False  # never reads ctx.target
    state_fields = ("w", "last_value", "r_min", "r_max", "t", "n_plays", "_log")

    def __init__(self, params: ACLParams, ctx: CurriculumContext) -> None:
        super().__init__(params, ctx)
        self.centers, self.half_widths, _ = grid_cells(ctx.space, params.grid)
        k = len(self.centers)
        self.w = np.zeros(k)
        self.last_value = np.full(k, np.nan)  # R_last(a), NaN until arm a is first played
        self.r_min = np.inf
        self.r_max = -np.inf
        self.t = 0  # bandit updates so far
        self.n_plays = np.zeros(k, dtype=int)
        self._log: list[float] = []

    def policy(self) -> np.ndarray:
        return exp3s_policy(self.w, self.params.eps)

    def sample(self, n: int) -> np.ndarray:
        cells = self.rng.choice(len(self.centers), size=n, p=self.policy())
        u = self.rng.uniform(-1.0, 1.0, size=(n, self.ctx.space.dim))
        return self.ctx.space.project(self.centers[cells] + u * self.half_widths)

    def observe(self, batch: EpisodeBatch) -> None:
        if len(batch) == 0:
            return
        values = episode_values(batch, self.params.value)
        arms = cell_of(np.asarray(batch.contexts, dtype=float), self.centers)
        # Exp3.S divides by the probability the arm was sampled with: the whole batch was
        # drawn under the weights as they stood before this call.
        pi_sampled = self.policy()
        for arm, v in zip(arms, values, strict=True):
            self.n_plays[arm] += 1
            last = self.last_value[arm]
            self.last_value[arm] = v
            if np.isnan(last):
                # No progress is defined on an arm's first play: nothing to reward yet.
                continue
            alp = abs(v - last)
            self.r_min, self.r_max = min(self.r_min, alp), max(self.r_max, alp)
            reward = normalise_min_max(alp, self.r_min, self.r_max)
            self.t += 1
            alpha = self.params.alpha if self.params.alpha is not None else 1.0 / self.t
            self.w = exp3s_update(
                self.w, int(arm), reward, pi_sampled, self.params.eta, alpha, self.params.beta
            )
            self._log.append(alp)

    def update(self, batch: EpisodeBatch) -> dict[str, Any]:
        log, self._log = self._log, []
        pi = self.policy()
        entropy = float(-(pi * np.log(pi + 1e-300)).sum())
        return {
            "bandit_updates": len(log),
            "mean_alp": float(np.mean(log)) if log else None,
            "alp_min": None if not np.isfinite(self.r_min) else float(self.r_min),
            "alp_max": None if not np.isfinite(self.r_max) else float(self.r_max),
            "policy_entropy": entropy,
            "policy_max": float(pi.max()),
            "arms_played": int((self.n_plays > 0).sum()),
        }

    def snapshot(self) -> Snapshot:
        # Samples of the policy over cells (the base class's), with the cells' probabilities.
        return Snapshot(
            particles=super().snapshot().particles,
            extra={"cell_centers": self.centers, "cell_probabilities": self.policy()},
        )
