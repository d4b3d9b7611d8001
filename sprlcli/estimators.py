"""Estimators of the expected performance J(pi, c) of the current policy in context c.

The self-paced curricula constrain the expected performance J(pi, p) = E_p[J(pi, c)] >= delta
and so need J(pi, c) at contexts other than the ones just played. Three estimators:

* ``kernel``: Nadaraya-Watson regression over the most recent ``history`` episodes (the paper's
  "estimate J from D = {(c_i, R_i)}"), the default for continuous context spaces;
* ``critic``: the agent's value of the initial state, V(s0(c), c);
* ``window``: the mean over the last ``window`` episodes of each point of a finite support
  (pick-and-place's recorded demonstration states), as in the paper.

``auto`` picks ``window`` when the context space has a finite support, ``kernel`` otherwise.
Curricula build one with :func:`build_estimator` from an :class:`EstimatorParams` field of their
own params, feed it every finished episode via :meth:`PerformanceEstimator.observe` and query it
with :meth:`PerformanceEstimator.predict`.
"""

from __future__ import annotations

import abc
from collections.abc import Callable
from typing import Any, Literal

import numpy as np
from pydantic import Field
from scipy.spatial.distance import cdist

from sprlcli.api import CurriculumContext, EpisodeBatch, FloatArray, PluginParams
from sprlcli.contexts import ContextSpace
from sprlcli.errors import ConfigError

# Kernel weight of one pseudo-observation of the fallback value: that of a single episode at three
# bandwidths. It only matters where the nearest data is several bandwidths away.
PRIOR_LOG_WEIGHT = -0.5 * 3.0**2
DEFAULT_BANDWIDTH_FRACTION = 0.1

# The per-episode value a curriculum learns from (the sample of J(pi, c), or of its progress).
EpisodeValue = Literal["discounted_return", "return", "success"]


class EstimatorParams(PluginParams):
    """Which J(pi, c) estimator a curriculum uses, and its settings."""

    kind: Literal["auto", "kernel", "critic", "window"] = Field(
        default="auto", description="auto: window for finite supports, kernel otherwise"
    )
    value: EpisodeValue = Field(
        default="discounted_return", description="which per-episode value is the sample of J(pi, c)"
    )
    bandwidth: float | None = Field(
        default=None,
        gt=0,
        description="Nadaraya-Watson bandwidth h in context units (all axes); "
        "None: 0.1 * (high - low) per axis",
    )
    history: int = Field(default=500, ge=1, description="episodes kept for kernel regression")
    window: int = Field(default=10, ge=1, description="per-context sliding window length")


# --------------------------------------------------------------------------- pure functions


def episode_values(batch: EpisodeBatch, value: EpisodeValue | str) -> np.ndarray:
    """The per-episode samples v_i of J(pi, c_i) chosen by ``value``."""
    if value == "discounted_return":
        return np.asarray(batch.discounted_returns, dtype=float)
    if value == "return":
        return np.asarray(batch.returns, dtype=float)
    if value == "success":
        return np.asarray(batch.successes, dtype=float)
    raise ConfigError(
        f"estimator value must be discounted_return, return or success, not {value!r}"
    )


def default_bandwidth(space: ContextSpace) -> np.ndarray:
    """Per-axis bandwidth rule used when none is given: a tenth of the box's side lengths."""
    return DEFAULT_BANDWIDTH_FRACTION * (space.high - space.low)


def nadaraya_watson(
    query: np.ndarray,
    contexts: np.ndarray,
    values: np.ndarray,
    bandwidth: np.ndarray | float,
    fallback: float,
    prior_log_weight: float = PRIOR_LOG_WEIGHT,
) -> np.ndarray:
    """Gaussian-kernel regression J(c) = sum_i K(c, c_i) v_i / sum_i K(c, c_i), with a prior.

    One pseudo-observation of ``fallback`` with kernel weight ``exp(prior_log_weight)`` is added,
    so a query far from all data (where every kernel weight underflows) predicts ``fallback``
    instead of the value of whichever point happens to be least far; near data its influence is
    negligible. Each row's log weights are shifted by their maximum (the prior's included)
    before exponentiating, so the largest weight is 1 and the result is exact for any distance.

    This is the softmax-weighted mean of the log-space formulation
    ``exp(logk - logsumexp(logk)) @ y`` written without scipy's ``logsumexp`` and without
    appending the prior as a column: equal to round-off (a relative 1e-15, tested), and 7x
    faster at 500 x 500 (WB-SPRL's weight problem calls it ~30 times per update).
    """
    query = np.atleast_2d(np.asarray(query, dtype=float))
    if len(values) == 0:
        return np.full(len(query), float(fallback))
    h = np.broadcast_to(np.asarray(bandwidth, dtype=float), (query.shape[1],))
    k = cdist(query / h, np.asarray(contexts, dtype=float) / h, "sqeuclidean")
    k *= -0.5  # in place from here on: the log kernel weights, then the weights
    shift = np.maximum(k.max(axis=1), prior_log_weight)
    k -= shift[:, None]
    np.exp(k, out=k)
    prior = np.exp(prior_log_weight - shift)
    y = np.asarray(values, dtype=float)
    return (k @ y + prior * float(fallback)) / (k.sum(axis=1) + prior)


def nearest_support_index(contexts: np.ndarray, support: np.ndarray) -> np.ndarray:
    """Index of the support point nearest to each context (Euclidean)."""
    contexts = np.atleast_2d(np.asarray(contexts, dtype=float))
    d2 = ((contexts[:, None, :] - support[None]) ** 2).sum(-1)
    return np.argmin(d2, axis=1)


# --------------------------------------------------------------------------- estimators


class PerformanceEstimator(abc.ABC):
    """J(pi, c) from finished episodes (or the agent's critic)."""

    def observe(self, batch: EpisodeBatch) -> None:  # noqa: B027 - the critic needs no data
        """See finished episodes."""

    @abc.abstractmethod
    def predict(self, contexts: np.ndarray) -> np.ndarray:
        """J(pi, c) for contexts (n, d) -> (n,)."""

    @abc.abstractmethod
    def state_dict(self) -> dict[str, Any]: ...

    @abc.abstractmethod
    def load_state_dict(self, state: dict[str, Any]) -> None: ...


class KernelEstimator(PerformanceEstimator):
    """Nadaraya-Watson regression over the most recent ``history`` episodes.

    Where there is no data nearby it predicts the lowest value among the kept episodes: the
    curriculum should not believe unexplored contexts are easy. With no data at all it predicts 0.
    """

    def __init__(self, params: EstimatorParams, space: ContextSpace) -> None:
        self.params = params
        self.bandwidth = (
            default_bandwidth(space)
            if params.bandwidth is None
            else np.full(space.dim, float(params.bandwidth))
        )
        self.contexts: FloatArray = np.zeros((0, space.dim))
        self.values: FloatArray = np.zeros(0)

    def observe(self, batch: EpisodeBatch) -> None:
        if len(batch) == 0:
            return
        n = self.params.history
        self.contexts = np.concatenate([self.contexts, batch.contexts])[-n:]
        self.values = np.concatenate([self.values, episode_values(batch, self.params.value)])[-n:]

    def fallback(self) -> float:
        return float(self.values.min()) if len(self.values) else 0.0

    def predict(self, contexts: np.ndarray) -> np.ndarray:
        return nadaraya_watson(
            contexts, self.contexts, self.values, self.bandwidth, self.fallback()
        )

    def state_dict(self) -> dict[str, Any]:
        return {"contexts": self.contexts.copy(), "values": self.values.copy()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.contexts = np.asarray(state["contexts"], dtype=float).reshape(
            -1, self.contexts.shape[1]
        )
        self.values = np.asarray(state["values"], dtype=float)


class WindowEstimator(PerformanceEstimator):
    """Mean of the last ``window`` episode values at each point of a finite support.

    Contexts are snapped to the nearest support point. A point never played gets the lowest
    window mean among the points played so far (0 before any episode), pessimistic for the same
    reason as the kernel estimator's fallback.
    """

    def __init__(self, params: EstimatorParams, space: ContextSpace) -> None:
        if space.support is None:
            raise ConfigError(
                "estimator kind 'window' needs a context space with a finite support; "
                "use kind 'kernel' or 'auto' for continuous contexts"
            )
        self.params = params
        self.support = space.support
        m = len(self.support)
        # Ring buffers: values (m, window), how many were written per point.
        self.buffer = np.zeros((m, params.window))
        self.count = np.zeros(m, dtype=int)

    def observe(self, batch: EpisodeBatch) -> None:
        if len(batch) == 0:
            return
        idx = nearest_support_index(batch.contexts, self.support)
        for i, v in zip(idx, episode_values(batch, self.params.value), strict=True):
            self.buffer[i, self.count[i] % self.params.window] = v
            self.count[i] += 1

    def means(self) -> np.ndarray:
        """Window mean per support point; the documented default where never played."""
        filled = np.minimum(self.count, self.params.window)
        seen = filled > 0
        out = np.zeros(len(self.support))
        if seen.any():
            sums = self.buffer.sum(axis=1)  # unwritten slots are zero
            out[seen] = sums[seen] / filled[seen]
            out[~seen] = out[seen].min()
        return out

    def predict(self, contexts: np.ndarray) -> np.ndarray:
        return self.means()[nearest_support_index(contexts, self.support)]

    def state_dict(self) -> dict[str, Any]:
        return {"buffer": self.buffer.copy(), "count": self.count.copy()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.buffer = np.asarray(state["buffer"], dtype=float).copy()
        self.count = np.asarray(state["count"], dtype=int).copy()


class CriticEstimator(PerformanceEstimator):
    """V(s0(c), c) from the agent's critic: ``ctx.value_fn(ctx.initial_obs_fn(c, rng))``.

    Its own generator (seeded once from the curriculum's) draws the initial states, so querying
    it does not shift the curriculum's samples.
    """

    def __init__(self, ctx: CurriculumContext) -> None:
        _critic_fns(ctx)
        self.ctx = ctx
        self.rng = np.random.default_rng(int(ctx.rng.integers(2**63)))

    def predict(self, contexts: np.ndarray) -> np.ndarray:
        contexts = np.atleast_2d(np.asarray(contexts, dtype=float))
        value_fn, initial_obs_fn = _critic_fns(self.ctx)
        obs = initial_obs_fn(contexts, self.rng)
        try:
            v = value_fn(obs)
        except NotImplementedError as e:
            raise ConfigError(
                f"estimator kind 'critic' needs an agent with a critic: {e}; "
                "choose kind 'kernel' (or 'auto') instead"
            ) from e
        return np.asarray(v, dtype=float).reshape(len(contexts))

    def state_dict(self) -> dict[str, Any]:
        return {"rng": self.rng.bit_generator.state}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.rng.bit_generator.state = state["rng"]


ValueFn = Callable[[np.ndarray], np.ndarray]
InitialObsFn = Callable[[np.ndarray, np.random.Generator], np.ndarray]


def _critic_fns(ctx: CurriculumContext) -> tuple[ValueFn, InitialObsFn]:
    """The context's critic and initial-observation functions; a ConfigError if it lacks one."""
    if ctx.value_fn is None or ctx.initial_obs_fn is None:
        raise ConfigError(
            "estimator kind 'critic' needs an agent with a critic V(s) and an env that "
            "provides initial observations; choose kind 'kernel' (or 'auto') instead"
        )
    return ctx.value_fn, ctx.initial_obs_fn


def resolve_kind(params: EstimatorParams, space: ContextSpace) -> str:
    """``auto`` -> ``window`` on a finite support, ``kernel`` otherwise."""
    if params.kind != "auto":
        return params.kind
    return "window" if space.support is not None else "kernel"


def build_estimator(params: EstimatorParams, ctx: CurriculumContext) -> PerformanceEstimator:
    """The estimator ``params`` asks for, on the curriculum's context space."""
    kind = resolve_kind(params, ctx.space)
    if kind == "kernel":
        return KernelEstimator(params, ctx.space)
    if kind == "window":
        return WindowEstimator(params, ctx.space)
    return CriticEstimator(ctx)
