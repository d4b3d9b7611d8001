"""ALP-GMM (Portelas et al., 2019): sample where the absolute learning progress is high.

Each finished episode (context c, value R) gets an absolute learning progress
ALP = |R - R_nn|, R_nn the value of the nearest previous context (kd-tree over the last
s_buffer episodes). Every n_rollout episodes Gaussian mixtures with k = k_min..k_max
components are fitted to the last n_rollout points (c, ALP) and the one with the lowest AIC
is kept. A context is drawn uniformly with probability p_rand (and always during the first
n_rollout episodes), otherwise from a mixture component chosen in proportion to its mean ALP.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from pydantic import Field, model_validator
from scipy.spatial import cKDTree
from sklearn.mixture import GaussianMixture

from sprlcli.api import Curriculum, CurriculumContext, EpisodeBatch, PluginParams, Snapshot
from sprlcli.estimators import EpisodeValue, episode_values
from sprlcli.threads import single_threaded


def absolute_learning_progress(
    contexts: np.ndarray,
    values: np.ndarray,
    history_contexts: np.ndarray,
    history_values: np.ndarray,
) -> np.ndarray:
    """ALP_i = |R_i - R_nn(i)| with nn(i) the nearest context among the history and the
    episodes before i in this batch (episodes are taken in order); 0 when there is none."""
    n = len(contexts)
    alps = np.zeros(n)
    if len(history_contexts):
        dist_h, idx_h = cKDTree(history_contexts).query(contexts, k=1)
    else:
        dist_h, idx_h = np.full(n, np.inf), np.zeros(n, dtype=int)
    for i in range(n):
        best_d, best_v = dist_h[i], history_values[idx_h[i]] if len(history_values) else None
        if i > 0:
            # The batch prefix is small (one iteration's episodes): brute force is enough.
            d = np.linalg.norm(contexts[:i] - contexts[i], axis=1)
            j = int(np.argmin(d))
            if d[j] < best_d:
                best_d, best_v = d[j], values[j]
        if best_v is not None and np.isfinite(best_d):
            alps[i] = abs(values[i] - best_v)
    return alps


def fit_gmm_by_aic(
    data: np.ndarray, ks: range, seed: int, n_init: int = 1
) -> tuple[GaussianMixture, list[float]]:
    """Fit one GMM per k in ``ks`` (k <= number of points) and keep the lowest-AIC one."""
    models, aics = [], []
    # A few hundred points: BLAS threads only add overhead and contend with the agent's.
    with single_threaded():
        for k in ks:
            if k > len(data):
                break
            gmm = GaussianMixture(
                n_components=k, covariance_type="full", random_state=seed, n_init=n_init
            )
            gmm.fit(data)
            models.append(gmm)
            aics.append(float(gmm.aic(data)))
    return models[int(np.argmin(aics))], aics


def component_probabilities(alp_means: np.ndarray) -> np.ndarray:
    """P(component j) ∝ its mean ALP (the last coordinate of its mean); uniform if all are 0."""
    w = np.clip(np.asarray(alp_means, dtype=float), 0.0, None)
    if w.sum() <= 0:
        return np.full(len(w), 1.0 / len(w))
    return w / w.sum()


def sample_alp_gmm(
    means: np.ndarray,
    covariances: np.ndarray,
    n: int,
    rng: np.random.Generator,
    low: np.ndarray,
    high: np.ndarray,
) -> np.ndarray:
    """Draw n contexts: a component ∝ mean ALP, a Gaussian sample of it, ALP dropped, clipped."""
    probs = component_probabilities(means[:, -1])
    comps = rng.choice(len(probs), size=n, p=probs)
    out = np.empty((n, means.shape[1] - 1))
    for j in np.unique(comps):
        m = comps == j
        out[m] = rng.multivariate_normal(means[j], covariances[j], size=int(m.sum()))[:, :-1]
    return np.clip(out, low, high)


class ALPGMMParams(PluginParams):
    """ALP-GMM's parameters (defaults: Portelas et al.'s)."""

    p_rand: float = Field(0.2, ge=0.0, le=1.0, description="p_rand: share of uniform samples")
    n_rollout: int = Field(
        100, ge=2, description="n_rollout: episodes between GMM fits (and bootstrap length)"
    )
    s_buffer: int = Field(
        500, ge=1, description="s_buffer: past episodes kept for the nearest-neighbour ALP"
    )
    k_min: int = Field(2, ge=1, description="smallest number of mixture components tried")
    k_max: int = Field(10, ge=1, description="largest number of mixture components tried")
    n_init: int = Field(1, ge=1, description="EM restarts per fitted mixture")
    value: EpisodeValue = Field(
        "discounted_return", description="episode value R whose progress is measured"
    )

    @model_validator(mode="after")
    def _components_fit(self) -> ALPGMMParams:
        if self.k_min > self.k_max:
            raise ValueError(f"k_min ({self.k_min}) must not exceed k_max ({self.k_max})")
        if self.k_min > self.n_rollout:
            # Each fit sees the n_rollout latest episodes; a mixture needs a point per component.
            raise ValueError(
                f"k_min ({self.k_min}) must not exceed n_rollout ({self.n_rollout}), the "
                "episodes each mixture is fitted to"
            )
        return self


class ALPGMM(Curriculum[ALPGMMParams]):
    """Absolute-learning-progress Gaussian mixture teacher."""

    display_name = "ALP-GMM"
    uses_target = False  # never reads ctx.target
    state_fields = (
        *("hist_contexts", "hist_values", "fit_data", "n_episodes", "_fits"),  # episodes seen
        *("gmm_weights", "gmm_means", "gmm_covariances"),  # the mixture, None until fitted
    )

    def __init__(self, params: ALPGMMParams, ctx: CurriculumContext) -> None:
        super().__init__(params, ctx)
        d = ctx.space.dim
        self.hist_contexts = np.zeros((0, d))  # the s_buffer most recent (c, R)
        self.hist_values = np.zeros(0)
        self.fit_data = np.zeros((0, d + 1))  # the n_rollout most recent (c, ALP)
        self.n_episodes = 0
        self.gmm_weights: np.ndarray | None = None
        self.gmm_means: np.ndarray | None = None
        self.gmm_covariances: np.ndarray | None = None
        self._fits: list[dict[str, Any]] = []

    # ------------------------------------------------------------------ sampling
    def sample(self, n: int) -> np.ndarray:
        space, rng = self.ctx.space, self.rng
        if self.gmm_means is None:
            return space.uniform(n, rng)
        assert self.gmm_covariances is not None  # _fit sets the whole mixture at once
        out = sample_alp_gmm(self.gmm_means, self.gmm_covariances, n, rng, space.low, space.high)
        rand = rng.random(n) < self.params.p_rand
        if rand.any():
            out[rand] = space.uniform(int(rand.sum()), rng)
        return space.project(out)

    # ------------------------------------------------------------------ learning
    def observe(self, batch: EpisodeBatch) -> None:
        if len(batch) == 0:
            return
        p = self.params
        contexts = np.asarray(batch.contexts, dtype=float)
        values = episode_values(batch, p.value)
        alps = absolute_learning_progress(contexts, values, self.hist_contexts, self.hist_values)
        self.hist_contexts = np.concatenate([self.hist_contexts, contexts])[-p.s_buffer :]
        self.hist_values = np.concatenate([self.hist_values, values])[-p.s_buffer :]
        new = np.concatenate([contexts, alps[:, None]], axis=1)
        # Fit exactly at every multiple of n_rollout episodes, as the per-episode original does.
        for row in new:
            self.fit_data = np.concatenate([self.fit_data, row[None]])[-p.n_rollout :]
            self.n_episodes += 1
            if self.n_episodes % p.n_rollout == 0:
                self._fit()

    def _fit(self) -> None:
        p = self.params
        seed = int(self.rng.integers(2**31))
        gmm, aics = fit_gmm_by_aic(self.fit_data, range(p.k_min, p.k_max + 1), seed, p.n_init)
        self.gmm_weights = gmm.weights_.copy()
        self.gmm_means = gmm.means_.copy()
        self.gmm_covariances = gmm.covariances_.copy()
        self._fits.append(
            {
                "episodes": self.n_episodes,
                "k": int(gmm.n_components),
                "aic": float(min(aics)),
                "mean_alp": float(self.fit_data[:, -1].mean()),
                "component_alp": [float(a) for a in gmm.means_[:, -1]],
            }
        )

    def update(self, batch: EpisodeBatch) -> dict[str, Any]:
        fits, self._fits = self._fits, []
        return {
            "episodes": self.n_episodes,
            "fits": fits,
            "k": None if self.gmm_means is None else int(len(self.gmm_means)),
            "bootstrapping": self.gmm_means is None,
        }

    # ------------------------------------------------------------------ io
    def snapshot(self) -> Snapshot:
        # Samples of the mixture (the base class's), with the mixture itself once fitted.
        particles = super().snapshot().particles
        if self.gmm_means is None:
            return Snapshot(particles=particles)
        # _fit sets the whole mixture at once.
        assert self.gmm_weights is not None and self.gmm_covariances is not None
        mixture = {
            "gmm_weights": self.gmm_weights,
            "gmm_means": self.gmm_means,
            "gmm_covariances": self.gmm_covariances,
        }
        return Snapshot(particles=particles, extra=mixture)
