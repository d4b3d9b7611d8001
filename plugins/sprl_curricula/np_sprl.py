"""NP-SPRL: the self-paced objective (3) solved exactly on a grid of context cells.

The context box is cut into N cells (50 per axis in the paper; a finite support is used as is);
p, q (the previous distribution) and mu become probability vectors over the cells and J(pi, c)
is evaluated at the cell centres. Eq. (4) gives the optimum for the Lagrange multipliers
(alpha, eta) of the KL trust region and the performance constraint,

    p ∝ exp((log mu + alpha log q + eta J) / (1 + alpha)),

and (alpha, eta) >= 0 maximise the concave dual
g = -(1 + alpha) log Z - alpha eps + eta delta. While KL(p || mu) > kl_threshold an entropy lower
bound H(p) >= H_LB with multiplier omega is added (divisor 1 + alpha + omega, dual + omega H_LB).
Before delta is first reached, J(pi, p) is maximised under the trust region instead.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np
from pydantic import Field, PositiveInt
from scipy.optimize import minimize
from scipy.special import logsumexp

from sprlcli.api import Curriculum, CurriculumContext, EpisodeBatch, PluginParams, Snapshot
from sprlcli.contexts import grid_cells
from sprlcli.estimators import EstimatorParams, build_estimator
from sprlcli.threads import single_threaded

LOG_FLOOR = -1000.0  # log-mass floor of empty cells (the paper's exp(-1000)), keeps every KL finite
HISTOGRAM_SAMPLES = 200_000
MULTIPLIER_MAX = 1e8
MIN_ALPHA_MAXIMISE = 1e-8  # the maximise-J phase divides by alpha + omega


class NPSPRLParams(PluginParams):
    """NP-SPRL hyperparameters (paper, Table 1; defaults are the point-mass values)."""

    delta: float = Field(4.0, description="performance threshold delta of J(pi, p) >= delta")
    epsilon: float = Field(0.25, gt=0, description="KL trust region eps: KL(p || q) <= eps")
    entropy_lower_bound: float | None = Field(
        None, description="H_LB on the cells' (discrete) entropy in nats; None: no bound"
    )
    kl_threshold: float = Field(
        1000.0, description="D_KL-LB: H_LB is enforced while KL(p || mu) > kl_threshold"
    )
    grid: PositiveInt | list[PositiveInt] | None = Field(
        None, description="cells per axis; None: the env's grid, else 50 (finite supports: as is)"
    )
    estimator: EstimatorParams = Field(default_factory=EstimatorParams)
    tol: float = Field(1e-4, gt=0, description="relative slack when checking the constraints")


# --------------------------------------------------------------------------- pure functions


def normalise_log(lp: np.ndarray) -> np.ndarray:
    return lp - logsumexp(lp)


def kl(log_p: np.ndarray, log_q: np.ndarray) -> float:
    """KL(p || q) of two log-probability vectors; cells with p = 0 contribute 0 (0 log 0 = 0),
    also where log q = -inf, which would otherwise give 0 * inf = NaN."""
    p = np.exp(log_p)
    pos = p > 0
    return float(np.sum(p[pos] * (log_p[pos] - log_q[pos])))


def entropy(log_p: np.ndarray) -> float:
    p = np.exp(log_p)
    pos = p > 0
    return float(-np.sum(p[pos] * log_p[pos]))


def floor_target_log_masses(log_mu: np.ndarray, floor: float = LOG_FLOOR) -> np.ndarray:
    """mu's log cell masses with the zero-mass cells (log mu = -inf) lifted to a floor.

    A target with zero-density cells (the maze's ``feasible`` goals) otherwise makes every
    KL(p || mu) infinite and p of eq. (4) exactly 0 there, so the dual has no finite optimum and
    the curriculum never moves. The floor is ``floor`` (the paper's exp(-1000)) or, if lower,
    mu's smallest positive mass, so an impossible cell is never likelier than a possible one;
    finite masses (mu1's tiny Gaussian tails) are kept as they are.
    """
    log_mu = np.asarray(log_mu, dtype=float)
    finite = np.isfinite(log_mu)
    if not finite.any():
        raise ValueError("the target has no mass in any cell of the grid")
    lowest = min(floor, float(np.min(log_mu[finite])))
    return normalise_log(np.where(finite, log_mu, lowest))


@dataclass(frozen=True)
class DualProblem:
    """The data of one NP-SPRL update over N cells: log mu, log q (the previous p), J(pi, c)
    at the cells, the trust region eps, the threshold delta, the entropy bound H_LB (None: not
    enforced) and the phase (``maximise_j``: J is maximised, mu ignored)."""

    log_mu: np.ndarray
    log_q: np.ndarray
    j: np.ndarray
    epsilon: float
    delta: float
    h_lb: float | None
    maximise_j: bool

    def multipliers(self, y: np.ndarray) -> tuple[float, float, float]:
        """(alpha, eta, omega) from y = [alpha, eta?, omega?] (eta only when interpolating,
        omega only under the entropy bound)."""
        alpha = float(y[0])
        eta = 0.0 if self.maximise_j else float(y[1])
        omega = float(y[-1]) if self.h_lb is not None else 0.0
        return alpha, eta, omega

    def interpolation(
        self, alpha: float, eta: float, omega: float
    ) -> tuple[np.ndarray, float, float]:
        """log p of eq. (4) with the entropy multiplier, its log-normaliser log Z and divisor b.

        Interpolate phase: p ∝ exp((log mu + alpha log q + eta J) / (1 + alpha + omega)).
        Maximise-J phase (no mu term, J's weight fixed to one): p ∝ exp((alpha log q + J) /
        (alpha + omega)).
        """
        if self.maximise_j:
            b = alpha + omega
            s = (alpha * self.log_q + self.j) / b
        else:
            b = 1.0 + alpha + omega
            s = (self.log_mu + alpha * self.log_q + eta * self.j) / b
        log_z = float(logsumexp(s))
        return s - log_z, log_z, b

    def dual(self, y: np.ndarray) -> tuple[float, np.ndarray]:
        """Negative dual -g and its gradient in the multipliers y = [alpha, eta?, omega?].

        g = -b log Z - alpha eps + eta delta + omega H_LB; dg/dalpha = KL(p || q) - eps,
        dg/deta = delta - p^T J, dg/domega = H_LB - H(p).
        """
        alpha, eta, omega = self.multipliers(y)
        log_p, log_z, b = self.interpolation(alpha, eta, omega)
        p = np.exp(log_p)
        g = -b * log_z - alpha * self.epsilon
        grad = [kl(log_p, self.log_q) - self.epsilon]
        if not self.maximise_j:
            g += eta * self.delta
            grad.append(self.delta - float(p @ self.j))
        if self.h_lb is not None:
            g += omega * self.h_lb
            grad.append(self.h_lb - entropy(log_p))
        return -g, -np.asarray(grad)

    def solve(self) -> tuple[np.ndarray, dict[str, Any]]:
        """Maximise the dual over the multipliers >= 0 (L-BFGS-B, analytic gradient).

        Everything is evaluated through log-sum-exp, so multipliers of any size are safe; the
        maximise-J phase keeps alpha >= 1e-8 because it divides by alpha + omega.
        """
        n = 1 + (0 if self.maximise_j else 1) + (1 if self.h_lb is not None else 0)
        lo = MIN_ALPHA_MAXIMISE if self.maximise_j else 0.0
        bounds = [(lo, MULTIPLIER_MAX)] + [(0.0, MULTIPLIER_MAX)] * (n - 1)
        res = minimize(
            self.dual,
            np.ones(n),
            jac=True,
            method="L-BFGS-B",
            bounds=bounds,
            options={"maxiter": 1000, "ftol": 1e-12, "gtol": 1e-9},
        )
        alpha, eta, omega = self.multipliers(res.x)
        log_p, _, _ = self.interpolation(alpha, eta, omega)
        info = {
            "alpha": alpha,
            "eta": eta,
            "omega": omega,
            "dual_success": bool(res.success),
            "dual_message": str(res.message),
            "dual_iterations": int(res.nit),
        }
        return log_p, info

    def check(self, log_p: np.ndarray, tol: float) -> dict[str, bool]:
        """Which constraints of (3) hold at log p (relative slack ``tol``)."""
        checks = {"kl_trust_region": kl(log_p, self.log_q) <= self.epsilon * (1 + tol) + 1e-8}
        if not self.maximise_j:
            slack = tol * max(1.0, abs(self.delta))
            checks["performance"] = float(np.exp(log_p) @ self.j) >= self.delta - slack
        if self.h_lb is not None:
            slack = tol * max(1.0, abs(self.h_lb))
            checks["entropy_bound"] = entropy(log_p) >= self.h_lb - slack
        return checks


def np_sprl_step(
    log_mu: np.ndarray,
    log_q: np.ndarray,
    j: np.ndarray,
    epsilon: float,
    delta: float,
    h_lb: float | None,
    maximise_j: bool,
    tol: float = 1e-4,
) -> tuple[np.ndarray, dict[str, Any]]:
    """One NP-SPRL update: the new log p and a log of what decided it.

    If the interpolation problem is infeasible (delta out of reach within the trust region and
    the entropy bound; its dual is then unbounded and the multipliers run to their cap), J is
    maximised under the remaining constraints instead, the closest feasible choice. A solution
    that still violates a constraint beyond ``tol`` is rejected and q kept.
    """
    problem = DualProblem(log_mu, log_q, j, epsilon, delta, h_lb, maximise_j)
    phase = "maximise_performance" if maximise_j else "interpolate"
    log_p, info = problem.solve()
    checks = problem.check(log_p, tol)
    if not maximise_j and not all(checks.values()):
        failed = [n for n, ok in checks.items() if not ok]
        problem = dataclasses.replace(problem, maximise_j=True)
        log_p, info = problem.solve()
        phase = f"maximise_performance (interpolation infeasible: {', '.join(failed)})"
        checks = problem.check(log_p, tol)
    accepted = all(checks.values())
    if accepted:
        reason = "closed form at the dual optimum"
    else:
        failed = [n for n, ok in checks.items() if not ok]
        reason = f"kept old distribution: dual solution violates {failed} ({info['dual_message']})"
    out = {
        "phase": phase,
        "accepted": bool(accepted),
        "reason": reason,
        "kl_old_new": kl(log_p, log_q),
        "performance_new": float(np.exp(log_p) @ j),
        "entropy": entropy(log_p),
        **info,
    }
    return (log_p if accepted else log_q.copy()), out


# --------------------------------------------------------------------------- the curriculum


class NPSPRL(Curriculum[NPSPRLParams]):
    """Non-parametric (grid) self-paced curriculum, eq. (4) with dual-optimal multipliers."""

    display_name = "NP-SPRL"
    state_fields = ("log_p", "delta_reached", "n_updates", "estimator")

    def __init__(self, params: NPSPRLParams, ctx: CurriculumContext) -> None:
        super().__init__(params, ctx)
        self.centers, self.half_widths, self.cell_volume = grid_cells(ctx.space, params.grid)
        # mu as is where it has mass: Atoms targets floor their empty cells at exp(-1000)
        # themselves, while a density (mu1's narrow Gaussians) keeps its true, much smaller,
        # far-away masses. Only zero-mass cells are floored (see floor_target_log_masses).
        with np.errstate(divide="ignore"):
            lm = ctx.target.cell_log_masses(self.centers, self.cell_volume)
        self.log_mu = floor_target_log_masses(lm)
        self.log_p = self._initial_log_masses(ctx.initial("particles"))
        self.estimator = build_estimator(params.estimator, ctx)
        self.delta_reached = False
        self.n_updates = 0

    def _initial_log_masses(self, init) -> np.ndarray:
        if init.has_density:
            lm = init.cell_log_masses(self.centers, self.cell_volume)
        else:
            # A histogram of many samples, drawn from a fixed seed so self.rng is untouched.
            c = init.sample(HISTOGRAM_SAMPLES, np.random.default_rng(0))
            counts = np.bincount(self._cell_index(c), minlength=len(self.centers)).astype(float)
            with np.errstate(divide="ignore"):
                lm = np.log(counts / counts.sum())
        return normalise_log(np.maximum(lm, LOG_FLOOR))

    def _cell_index(self, c: np.ndarray) -> np.ndarray:
        """The cell containing each context (nearest centre; finite supports: nearest point)."""
        sp = self.ctx.space
        if sp.support is not None:
            d2 = ((c[:, None, :] - self.centers[None]) ** 2).sum(-1)
            return np.argmin(d2, axis=1)
        counts = np.round((sp.high - sp.low) / (2 * self.half_widths)).astype(int)
        k = np.floor((c - sp.low) / (2 * self.half_widths)).astype(int)
        k = np.clip(k, 0, counts - 1)
        return np.ravel_multi_index(tuple(k.T), tuple(counts))

    @property
    def probs(self) -> np.ndarray:
        p = np.exp(self.log_p)
        return p / p.sum()

    def sample(self, n: int) -> np.ndarray:
        cells = self.rng.choice(len(self.centers), size=n, p=self.probs)
        offsets = self.rng.uniform(-1.0, 1.0, size=(n, self.centers.shape[1]))
        return self.ctx.space.clip(self.centers[cells] + offsets * self.half_widths)

    def observe(self, batch: EpisodeBatch) -> None:
        self.estimator.observe(batch)

    @single_threaded()
    def update(self, batch: EpisodeBatch) -> dict[str, Any]:
        p = self.params
        j = self.estimator.predict(self.centers)
        perf_old = float(self.probs @ j)
        if perf_old >= p.delta:
            self.delta_reached = True
        kl_before = kl(self.log_p, self.log_mu)
        bound_active = p.entropy_lower_bound is not None and kl_before > p.kl_threshold
        h_lb = p.entropy_lower_bound if bound_active else None
        log_p, info = np_sprl_step(
            self.log_mu, self.log_p, j, p.epsilon, p.delta, h_lb, not self.delta_reached, p.tol
        )
        self.log_p = normalise_log(log_p)
        self.n_updates += 1
        return {
            **info,
            "delta_reached": bool(self.delta_reached),
            "performance_old": perf_old,
            "entropy_bound_active": bool(bound_active),
            "kl_to_target_before": kl_before,
            "kl_to_target": kl(self.log_p, self.log_mu),
            "episodes": len(batch),
        }

    def snapshot(self) -> Snapshot:
        probs = self.probs
        return Snapshot(particles=self.centers.copy(), weights=probs, extra={"probs": probs})
