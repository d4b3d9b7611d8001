"""WB-SPRL: self-paced RL with Wasserstein barycenters over particles (paper section 4.2, app. C).

The context distribution q is N particles c_n. An update interpolates between q, the target mu
and the "value distribution" p_J(c) ∝ exp(eta J(pi, c)) with the Monge maps T_mu = T_{q->mu} and
T_J = T_{q->p_J}, computed once per update:

    c_n(beta) = (1 - b_J - b_mu) c_n + b_J T_J(c_n) + b_mu T_mu(c_n),   b_J, b_mu >= 0, sum <= 1,

with beta = (b_J, b_mu) from the weight problem (paper appendix C)

    min_beta  sum_n |T_mu(c_n) - c_n(beta)|^2
    s.t.      1/N sum_n J(pi, c_n(beta)) >= delta,   1/N sum_n |c_n(beta) - c_n|^2 <= eps_M.

eta is fixed before the weight problem so that E_{p_J}[J] >= delta_H (> delta): then moving
towards p_J always regains performance.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from pydantic import Field, model_validator
from scipy.optimize import minimize

from sprl_curricula.particles import (
    OTBackend,
    OTBlur,
    OTScaling,
    ParticleCurriculum,
    ParticleParams,
)
from sprlcli import ot
from sprlcli.api import CurriculumContext, EpisodeBatch
from sprlcli.estimators import EstimatorParams

log = logging.getLogger(__name__)

PerfFn = Callable[[np.ndarray], np.ndarray]
# Relative slack on the trust region: SLSQP lands on an active constraint up to round-off.
MOVE_RTOL = 1e-9
# eta that makes p_J (almost) uniform over the best candidates when E_{p_J}[J] >= delta_H is out
# of reach: the weight of a candidate one J-range below the best is exp(-ETA_MAX_RANGE).
ETA_MAX_RANGE = 50.0
# J's spread (max - min over the candidates and particles), relative to max(1, |delta_H|), at or
# below which J carries no information (e.g. a sparse reward before the first success): p_J is
# then uniform over the box, and moving towards it would only diffuse the particles.
FLAT_J_RTOL = 1e-6


# --------------------------------------------------------------------------- pure functions


def interpolate(
    c: np.ndarray, t_j: np.ndarray, t_mu: np.ndarray, beta: tuple[float, float] | np.ndarray
) -> np.ndarray:
    """c(beta) = (1 - b_J - b_mu) c + b_J T_J(c) + b_mu T_mu(c), row-wise over particles."""
    b_j, b_mu = float(beta[0]), float(beta[1])
    return (1.0 - b_j - b_mu) * c + b_j * t_j + b_mu * t_mu


def mean_sq_move(c_old: np.ndarray, c_new: np.ndarray) -> float:
    """1/N sum_n |c_new_n - c_old_n|^2, the pessimistic substitute for W2(p_beta, q)^2."""
    return float(np.mean(np.sum((c_new - c_old) ** 2, axis=1)))


def pj_weights(j: np.ndarray, eta: float) -> np.ndarray:
    """Self-normalised weights ∝ exp(eta J) of uniform candidates: the particle p_J."""
    logw = eta * (j - np.max(j))
    w = np.exp(logw)
    return w / w.sum()


def choose_eta(j: np.ndarray, delta_h: float, n_bisect: int = 60) -> tuple[float, float, bool]:
    """The smallest eta >= 0 with E_{p_J}[J] >= delta_H, p_J ∝ exp(eta J) over candidates.

    ``j`` holds J at candidates drawn uniformly over the context space, so the weighted
    candidates represent the maximum-entropy p_J. E_{p_J}[J] grows with eta (its derivative
    is Var_{p_J}[J]), so bisection finds the smallest such eta, keeping p_J as broad as the
    threshold allows. Returns (eta, E_{p_J}[J], feasible); when even the best candidate is
    below delta_H, eta concentrates p_J on the best candidates and feasible is False.
    """
    j = np.asarray(j, dtype=float)
    expected = float(np.mean(j))
    if expected >= delta_h:
        return 0.0, expected, True
    spread = float(np.max(j) - np.min(j))
    if spread <= 0.0:
        return 0.0, expected, False

    def e_pj(eta: float) -> float:
        return float(pj_weights(j, eta) @ j)

    if np.max(j) < delta_h:
        eta = ETA_MAX_RANGE / spread
        return eta, e_pj(eta), False
    lo, hi = 0.0, 1.0 / spread
    for _ in range(200):
        if e_pj(hi) >= delta_h:
            break
        lo, hi = hi, 2.0 * hi
    for _ in range(n_bisect):
        mid = 0.5 * (lo + hi)
        if e_pj(mid) >= delta_h:
            hi = mid
        else:
            lo = mid
    value = e_pj(hi)
    return hi, value, value >= delta_h


def _gram(c: np.ndarray, t_j: np.ndarray, t_mu: np.ndarray) -> tuple[float, float, float]:
    """Mean inner products of the displacements a = T_J - c and m = T_mu - c: (aa, am, mm)."""
    a, m = t_j - c, t_mu - c
    return (
        float(np.mean(np.sum(a * a, axis=1))),
        float(np.mean(np.sum(a * m, axis=1))),
        float(np.mean(np.sum(m * m, axis=1))),
    )


def _residual(beta: np.ndarray, g: tuple[float, float, float]) -> float:
    # 1/N sum |T_mu - c(beta)|^2 = 1/N sum |(1 - b_mu) m - b_J a|^2, quadratic in beta.
    aa, am, mm = g
    b_j, b_mu = beta
    return (1 - b_mu) ** 2 * mm - 2 * b_j * (1 - b_mu) * am + b_j**2 * aa


def _residual_grad(beta: np.ndarray, g: tuple[float, float, float]) -> np.ndarray:
    aa, am, mm = g
    b_j, b_mu = beta
    return np.array([-2 * (1 - b_mu) * am + 2 * b_j * aa, -2 * (1 - b_mu) * mm + 2 * b_j * am])


def _move(beta: np.ndarray, g: tuple[float, float, float]) -> float:
    # 1/N sum |b_J a + b_mu m|^2.
    aa, am, mm = g
    b_j, b_mu = beta
    return b_j**2 * aa + 2 * b_j * b_mu * am + b_mu**2 * mm


def _move_grad(beta: np.ndarray, g: tuple[float, float, float]) -> np.ndarray:
    aa, am, mm = g
    b_j, b_mu = beta
    return np.array([2 * b_j * aa + 2 * b_mu * am, 2 * b_j * am + 2 * b_mu * mm])


def _max_step(sq: float, epsilon: float) -> float:
    """Largest b in [0, 1] with b^2 sq <= eps_M (moving along one map only)."""
    return 1.0 if sq <= epsilon else float(np.sqrt(epsilon / sq))


@dataclass(frozen=True)
class BetaSolution:
    """The weight problem's answer; ``feasible`` is False when no beta met both constraints."""

    beta: tuple[float, float]
    objective: float  # 1/N sum |T_mu(c) - c(beta)|^2
    performance: float  # 1/N sum J(c(beta))
    move: float  # 1/N sum |c(beta) - c|^2
    feasible: bool
    message: str


def solve_beta(
    c: np.ndarray,
    t_j: np.ndarray,
    t_mu: np.ndarray,
    perf_fn: PerfFn,
    delta: float,
    epsilon: float,
    maxiter: int = 100,
) -> BetaSolution:
    """Solve the weight problem for beta = (b_J, b_mu) with SLSQP (paper appendix C).

    Objective and trust region are quadratics in beta with exact gradients; the performance
    constraint calls ``perf_fn`` (J per particle) with finite differences. SLSQP starts from
    the best feasible of a few cheap candidates (stay; the largest steps along T_mu or T_J
    alone); a result that violates a constraint by round-off is pulled back along the segment
    to that start until it holds, so a returned feasible beta satisfies both constraints.
    """
    g = _gram(c, t_j, t_mu)
    cache: dict[tuple[float, float], float] = {}

    def perf(beta: np.ndarray) -> float:
        key = (float(beta[0]), float(beta[1]))
        if key not in cache:
            cache[key] = float(np.mean(perf_fn(interpolate(c, t_j, t_mu, key))))
        return cache[key]

    def ok(beta: np.ndarray) -> bool:
        return bool(
            beta.min() >= 0.0
            and beta.sum() <= 1.0 + 1e-12
            and _move(beta, g) <= epsilon * (1.0 + MOVE_RTOL)
            and perf(beta) >= delta
        )

    candidates = [
        np.zeros(2),
        np.array([0.0, _max_step(g[2], epsilon)]),
        np.array([_max_step(g[0], epsilon), 0.0]),
    ]
    # Lowest objective first; the first feasible one is the best start (one J query usually).
    candidates.sort(key=lambda b: _residual(b, g))
    feasible = next(([b] for b in candidates if ok(b)), [])
    start = feasible[0] if feasible else np.zeros(2)

    res = minimize(
        lambda b: _residual(b, g),
        start,
        jac=lambda b: _residual_grad(b, g),
        method="SLSQP",
        bounds=[(0.0, 1.0), (0.0, 1.0)],
        constraints=[
            {"type": "ineq", "fun": lambda b: perf(b) - delta},
            {
                "type": "ineq",
                "fun": lambda b: epsilon - _move(b, g),
                "jac": lambda b: -_move_grad(b, g),
            },
            {"type": "ineq", "fun": lambda b: 1.0 - b[0] - b[1], "jac": lambda b: -np.ones(2)},
        ],
        options={"maxiter": maxiter, "ftol": 1e-10},
    )
    x = np.clip(np.asarray(res.x, dtype=float), 0.0, 1.0)
    if x.sum() > 1.0:
        x = x / x.sum()
    message = str(res.message)
    if not ok(x) and feasible:
        # Pull back towards the feasible start: the largest fraction s of the step that holds.
        lo, hi = 0.0, 1.0
        for _ in range(30):
            mid = 0.5 * (lo + hi)
            if ok(start + mid * (x - start)):
                lo = mid
            else:
                hi = mid
        x = start + lo * (x - start)
        message += f" (pulled back to {lo:.3g} of the step to satisfy the constraints)"
    if feasible and _residual(x, g) > _residual(start, g):
        x, message = start, message + " (kept the better feasible start)"
    return BetaSolution(
        beta=(float(x[0]), float(x[1])),
        objective=_residual(x, g),
        performance=perf(x),
        move=_move(x, g),
        feasible=ok(x),
        message=message,
    )


def j_is_flat(j: np.ndarray, delta_h: float, rtol: float = FLAT_J_RTOL) -> bool:
    """True when the J estimates are all equal up to ``rtol`` * max(1, |delta_H|)."""
    j = np.asarray(j, dtype=float)
    return bool(j.size == 0 or np.ptp(j) <= rtol * max(1.0, abs(delta_h)))


def maximise_performance(
    c: np.ndarray, t_j: np.ndarray, perf_fn: PerfFn, epsilon: float, n_grid: int = 11
) -> tuple[float, float]:
    """b_J in [0, b_max] maximising 1/N sum J(c(b_J, 0)), b_max from the trust region eps_M.

    The phase before delta is reached (and the fallback when the weight problem is
    infeasible): like G-SPRL's "maximise J", but along the barycentric path towards p_J only.
    A grid over the step is exact enough (J is an estimate) and never gets stuck on a locally
    flat J; ties go to the longer step, as p_J is where J is high. (When J is flat everywhere,
    p_J says nothing and the caller does not move at all: see :func:`j_is_flat`.) Returns
    (b_J, performance).
    """
    b_max = _max_step(_gram(c, t_j, t_j)[0], epsilon)
    steps = np.linspace(0.0, b_max, n_grid)
    perfs = np.array([np.mean(perf_fn(interpolate(c, t_j, t_j, (b, 0.0)))) for b in steps])
    best = int(np.flatnonzero(perfs >= perfs.max() - 1e-12)[-1])
    return float(steps[best]), float(perfs[best])


# --------------------------------------------------------------------------- plugin


class WBSPRLParams(ParticleParams):
    """WB-SPRL's parameters (paper Table 1; defaults are the point-mass values)."""

    delta: float = Field(4.0, description="performance threshold delta: 1/N sum J(c_n) >= delta")
    delta_h: float = Field(
        6.0, description="delta_H > delta: eta of p_J ∝ exp(eta J) is set so E_{p_J}[J] >= delta_H"
    )
    epsilon: float = Field(
        0.25, gt=0, description="eps_M: bound on the mean squared particle move 1/N sum |dc_n|^2"
    )
    n_particles: int = Field(500, ge=2, description="N, particles representing q, mu and p_J")
    n_candidates: int = Field(
        1000, ge=2, description="uniform candidates over the context space weighted into p_J"
    )
    blur: OTBlur = 0.01
    scaling: OTScaling = 0.9
    ot_backend: OTBackend = "auto"
    estimator: EstimatorParams = Field(default_factory=EstimatorParams)

    @model_validator(mode="after")
    def _delta_h_above_delta(self) -> WBSPRLParams:
        if self.delta_h <= self.delta:
            raise ValueError(f"delta_h ({self.delta_h}) must exceed delta ({self.delta})")
        return self


class WBSPRL(ParticleCurriculum[WBSPRLParams]):
    """Wasserstein-barycenter SPRL over N particles (entry point ``wb_sprl``)."""

    display_name = "WB-SPRL"
    state_fields = ("delta_reached",)

    def __init__(self, params: WBSPRLParams, ctx: CurriculumContext) -> None:
        super().__init__(params, ctx)
        # Latched like G-SPRL's phase switch: once q reached delta the weight problem decides.
        self.delta_reached = False

    def _maps(self, targets: np.ndarray) -> np.ndarray:
        p = self.params
        return ot.monge_map(
            self.particles, targets, backend=p.ot_backend, blur=p.blur, scaling=p.scaling
        )

    def update(self, batch: EpisodeBatch) -> dict[str, Any]:
        t0 = time.perf_counter()
        p = self.params
        c = self.particles
        n = len(c)
        predict = self.estimator.predict
        j_particles = predict(c)
        perf_old = float(np.mean(j_particles))

        candidates = self.ctx.space.uniform(p.n_candidates, self.rng)
        j_candidates = predict(candidates)
        eta, e_pj, pj_ok = choose_eta(j_candidates, p.delta_h)
        w = pj_weights(j_candidates, eta)
        p_j = candidates[self.rng.choice(len(candidates), size=n, p=w)]
        # Targets such as the point-mass mu1 put mass outside the box; particles must not follow.
        mu = self.ctx.space.project(self.ctx.target.sample(n, self.rng))
        t_j, t_mu = self._maps(p_j), self._maps(mu)

        if not self.delta_reached and perf_old >= p.delta:
            self.delta_reached = True
        info: dict[str, Any] = {"eta": eta, "expected_J_pJ": e_pj, "pJ_reaches_delta_h": pj_ok}
        flat = j_is_flat(np.concatenate([j_candidates, j_particles]), p.delta_h)
        info["J_flat"] = flat
        sol = None
        if self.delta_reached:
            sol = solve_beta(c, t_j, t_mu, predict, p.delta, p.epsilon)
            info["optimizer"] = sol.message
            info["weight_problem_feasible"] = sol.feasible
        if sol is not None and sol.feasible:
            beta, phase, reason = sol.beta, "interpolate", "constraints hold"
        elif flat:
            # Equal estimates everywhere (e.g. no success yet on a sparse reward): p_J is
            # uniform, so a step towards it would diffuse the particles without any evidence.
            beta, phase = (0.0, 0.0), "wait"
            reason = "J is flat: no information where performance is, particles stay"
        elif not self.delta_reached:
            b_j, _ = maximise_performance(c, t_j, predict, p.epsilon)
            beta, phase, reason = (b_j, 0.0), "maximise_J", "delta not reached yet: maximise J"
        else:
            b_j, _ = maximise_performance(c, t_j, predict, p.epsilon)
            beta, phase = (b_j, 0.0), "recover"
            reason = "weight problem infeasible: moved towards p_J to regain performance"
            log.info("WB-SPRL: %s (J(q) = %.4g < delta = %.4g)", reason, perf_old, p.delta)

        # Kept continuous (clipped to the box only): snapping to a finite support here would
        # undo every step shorter than half the support spacing; sample() snaps instead.
        new = self.ctx.space.clip(interpolate(c, t_j, t_mu, beta))
        perf_new = float(np.mean(predict(new)))
        move = mean_sq_move(c, new)
        self.particles = new
        info.update(
            phase=phase,
            # The new particles are always taken (a 'wait' takes them unchanged); whether the
            # weight problem was feasible is logged separately.
            accepted=True,
            moved=bool(beta[0] > 0.0 or beta[1] > 0.0),
            reason=reason,
            beta=[float(beta[0]), float(beta[1])],
            performance_old=perf_old,
            performance=perf_new,
            performance_constraint=perf_new - p.delta,
            move=move,
            move_constraint=p.epsilon - move,
            target_residual=float(np.mean(np.sum((t_mu - new) ** 2, axis=1))),
        )
        if self.w2_due():
            info["w2_to_mu"] = float(
                ot.w2(new, mu, backend=p.ot_backend, blur=p.blur, scaling=p.scaling)
            )
        self.n_updates += 1
        info["seconds"] = time.perf_counter() - t0
        return info
