"""CURROT: curriculum RL via constrained optimal transport (Klink et al., ICML 2022).

The successor of WB-SPRL, beyond the paper. Like WB-SPRL it keeps N particles c_n and the Monge
map T_mu = T_{q->mu} to fresh target samples, but instead of one global beta every particle moves
by its own t_n in [0, 1] along its displacement d_n = T_mu(c_n) - c_n:

    min_t  sum_n (1 - t_n)^2 |d_n|^2          (remaining distance to mu)
    s.t.   1/N sum_n t_n^2 |d_n|^2 <= epsilon (squared-distance trust region)
           J(pi, c_n + t_n d_n) >= delta      (per particle)

Particles whose estimated J is below delta are first repaired: they jump to their image under
the Monge map from the particles to the success buffer, recently observed contexts whose
episode value reached delta. Particles still below delta then stay where they are.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np
from pydantic import Field

from sprl_curricula.particles import (
    OTBackend,
    OTBlur,
    OTScaling,
    ParticleCurriculum,
    ParticleParams,
)
from sprlcli import ot
from sprlcli.api import CurriculumContext, EpisodeBatch
from sprlcli.estimators import EstimatorParams, episode_values

PerfFn = Callable[[np.ndarray], np.ndarray]


# --------------------------------------------------------------------------- pure functions


def feasible_extent(
    c: np.ndarray,
    d: np.ndarray,
    perf_fn: PerfFn,
    delta: float,
    n_grid: int = 10,
    n_bisect: int = 6,
) -> np.ndarray:
    """Per particle, the largest t_max in [0, 1] with J(c_n + s d_n) >= delta for s <= t_max.

    J is checked on ``n_grid`` equal steps along the displacement, then the first failing step
    is refined by ``n_bisect`` bisections. A particle with J(c_n) < delta gets 0. Requiring the
    whole segment (not just its end) to stay above delta keeps particles from jumping across
    contexts the agent cannot solve, and makes each particle's feasible set the interval
    [0, t_max], which :func:`budget_steps` solves exactly.
    """
    n, dim = c.shape
    if n == 0:
        return np.zeros(0)
    start_ok = perf_fn(c) >= delta
    ts = np.linspace(0.0, 1.0, n_grid + 1)[1:]
    pts = c[:, None, :] + ts[None, :, None] * d[:, None, :]
    feas = (perf_fn(pts.reshape(-1, dim)) >= delta).reshape(n, n_grid)
    k = np.cumprod(feas, axis=1).sum(axis=1)  # feasible grid steps before the first failure
    lo = np.where(k > 0, ts[np.maximum(k - 1, 0)], 0.0)
    hi = np.where(k < n_grid, ts[np.minimum(k, n_grid - 1)], 1.0)
    refine = start_ok & (k < n_grid)
    if refine.any():
        idx = np.flatnonzero(refine)
        a, b = lo[idx], hi[idx]
        for _ in range(n_bisect):
            mid = 0.5 * (a + b)
            good = perf_fn(c[idx] + mid[:, None] * d[idx]) >= delta
            a, b = np.where(good, mid, a), np.where(good, b, mid)
        lo[idx] = a
    return np.where(start_ok, lo, 0.0)


def budget_steps(
    t_max: np.ndarray, sq_dist: np.ndarray, epsilon: float, n_bisect: int = 60
) -> tuple[np.ndarray, float]:
    """Exact solution t of the separable problem given per-particle caps t_max.

    min sum (1 - t_n)^2 D_n s.t. 1/N sum t_n^2 D_n <= epsilon, 0 <= t_n <= t_max_n (D_n =
    |d_n|^2) is convex; its KKT conditions give t_n = min(t_max_n, s) with one common s =
    1 / (1 + lambda) in [0, 1], the largest that fits the trust region (found by bisection).
    Returns (t, s).
    """

    def used(s: float) -> float:
        return float(np.mean(np.minimum(t_max, s) ** 2 * sq_dist)) if len(t_max) else 0.0

    if used(1.0) <= epsilon:
        return np.minimum(t_max, 1.0), 1.0
    lo, hi = 0.0, 1.0
    for _ in range(n_bisect):
        mid = 0.5 * (lo + hi)
        if used(mid) <= epsilon:
            lo = mid
        else:
            hi = mid
    return np.minimum(t_max, lo), lo


def update_success_buffer(
    buffer: np.ndarray, contexts: np.ndarray, values: np.ndarray, delta: float, size: int
) -> np.ndarray:
    """Append the contexts whose episode value reached delta; keep the ``size`` most recent."""
    return np.concatenate([buffer, contexts[values >= delta]])[-size:]


# --------------------------------------------------------------------------- plugin


class CURROTParams(ParticleParams):
    """CURROT's parameters (defaults: the point-mass values of WB-SPRL, REFERENCE Table 1)."""

    delta: float = Field(
        4.0, description="performance threshold delta, per particle J(c_n) >= delta"
    )
    epsilon: float = Field(
        0.25, gt=0, description="trust region 1/N sum_n t_n^2 |T_mu(c_n) - c_n|^2 <= epsilon"
    )
    n_particles: int = Field(500, ge=2, description="N, particles representing q and mu")
    buffer_size: int | None = Field(
        None, ge=1, description="successful contexts kept for repairs (None: n_particles)"
    )
    n_line_search: int = Field(
        10, ge=1, description="grid steps checking J >= delta along each particle's path"
    )
    blur: OTBlur = 0.01
    scaling: OTScaling = 0.9
    ot_backend: OTBackend = "auto"
    estimator: EstimatorParams = Field(default_factory=EstimatorParams)


class CURROT(ParticleCurriculum[CURROTParams]):
    """Constrained-OT curriculum with a success buffer (entry point ``currot``)."""

    display_name = "CURROT"
    state_fields = ("buffer",)

    def __init__(self, params: CURROTParams, ctx: CurriculumContext) -> None:
        super().__init__(params, ctx)
        self.buffer = np.zeros((0, ctx.space.dim))

    @property
    def _buffer_size(self) -> int:
        return self.params.buffer_size or self.params.n_particles

    def observe(self, batch: EpisodeBatch) -> None:
        super().observe(batch)
        if len(batch):
            values = episode_values(batch, self.params.estimator.value)
            self.buffer = update_success_buffer(
                self.buffer, batch.contexts, values, self.params.delta, self._buffer_size
            )

    def _map(self, x: np.ndarray, targets: np.ndarray) -> np.ndarray:
        p = self.params
        return ot.monge_map(x, targets, backend=p.ot_backend, blur=p.blur, scaling=p.scaling)

    def _w2(self, x: np.ndarray, y: np.ndarray) -> float:
        p = self.params
        return float(ot.w2(x, y, backend=p.ot_backend, blur=p.blur, scaling=p.scaling))

    def update(self, batch: EpisodeBatch) -> dict[str, Any]:
        t0 = time.perf_counter()
        p = self.params
        predict = self.estimator.predict
        c = self.particles.copy()
        n = len(c)

        low = predict(c) < p.delta
        n_repaired = 0
        if low.any() and len(self.buffer):
            targets = self.buffer[self.rng.integers(len(self.buffer), size=n)]
            c[low] = self._map(c, targets)[low]
            n_repaired = int(low.sum())

        mu = self.ctx.space.project(self.ctx.target.sample(n, self.rng))
        d = self._map(c, mu) - c
        sq = np.sum(d * d, axis=1)
        t_max = feasible_extent(c, d, predict, p.delta, n_grid=p.n_line_search)
        t, s = budget_steps(t_max, sq, p.epsilon)
        # Continuous (clipped) particles: snapping to a finite support here would undo every
        # step shorter than half its spacing; sample() snaps the contexts played instead.
        new = self.ctx.space.clip(c + t[:, None] * d)

        j_new = predict(new)
        active = t_max > 0
        target_move = float(np.mean(t**2 * sq))
        w2: dict[str, float] = {}
        if self.w2_due():
            w2["w2_to_mu_before"] = self._w2(self.particles, mu)
            w2["w2_to_mu"] = self._w2(new, mu)
        self.n_updates += 1
        # Mean squared move including repairs (which the trust region does not bound).
        move = float(np.mean(np.sum((new - self.particles) ** 2, axis=1)))
        self.particles = new
        if active.any():
            phase = "repair+interpolate" if n_repaired else "interpolate"
            reason = "per-particle steps within the trust region and J >= delta"
        elif n_repaired:
            phase, reason = "repair", "no particle at J >= delta after the repairs"
        else:
            phase = "wait"
            reason = "no particle at J >= delta and no successful context to repair towards"
        return {
            "phase": phase,
            "accepted": True,
            "reason": reason,
            "n_below_delta": int(low.sum()),
            "n_repaired": n_repaired,
            "buffer_size": len(self.buffer),
            "n_active": int(active.sum()),
            "step_scale": s,
            "mean_t": float(np.mean(t)),
            "target_move": target_move,
            "move_constraint": p.epsilon - target_move,
            "move": move,
            "performance": float(np.mean(j_new)),
            "min_performance_active": float(j_new[active].min()) if active.any() else None,
            "fraction_at_delta": float(np.mean(j_new >= p.delta)),
            **w2,
            "seconds": time.perf_counter() - t0,
        }
