"""G-SPRL: self-paced RL with a Gaussian context distribution (Klink et al., JMLR 2021).

The context distribution p_x = N(mean, Sigma) is updated by solving eq. (3) of the paper over its
parameters x = [mean, log of the Cholesky diagonal, Cholesky off-diagonal]:

* once the performance threshold delta has been reached,
  min_x KL(p_x || mu)  s.t.  KL(p_old || p_x) <= epsilon,  J(x) >= delta;
* before that, max_x J(x)  s.t.  KL(p_old || p_x) <= epsilon,

where J(x) = sum_i w_i v_i / sum_i w_i, w_i = p_x(c_i) / p_old(c_i), is the self-normalised
importance-weighted performance over the update's episodes (v_i from the performance
estimator). scipy's trust-constr solves it with closed-form gradients in numpy (the torch
functions below compute the same quantities with autograd: tests check the gradients against
them, and a torch call costs ~20x a numpy one at this size). While KL(p || mu) >
kl_threshold the Cholesky diagonal is bounded below by std_lower_bound, which keeps the
distribution from collapsing onto a very narrow mu too early.
"""

from __future__ import annotations

import functools
import warnings
from typing import Any

import numpy as np
import torch
from pydantic import Field
from scipy.linalg.lapack import dtrtri
from scipy.optimize import BFGS, Bounds, NonlinearConstraint, minimize
from scipy.special import gammaln

from sprlcli.api import Curriculum, CurriculumContext, EpisodeBatch, PluginParams, Snapshot
from sprlcli.contexts import Atoms, Distribution, Gaussian, GaussianMixture, sample_gaussian_in_box
from sprlcli.errors import ConfigError
from sprlcli.estimators import EstimatorParams, build_estimator
from sprlcli.threads import single_threaded

LOG_2PI = float(np.log(2 * np.pi))


class GSPRLParams(PluginParams):
    """G-SPRL hyperparameters (paper, Table 1; defaults are the point-mass values)."""

    delta: float = Field(4.0, description="performance threshold delta of J(pi, p) >= delta")
    epsilon: float = Field(0.25, gt=0, description="KL trust region eps: KL(p_old || p) <= eps")
    std_lower_bound: list[float] | float | None = Field(
        None, description="sigma_LB per axis (or one for all); None: no bound"
    )
    kl_threshold: float = Field(
        8000.0, description="D_KL-LB: sigma_LB is enforced while KL(p || mu) > kl_threshold"
    )
    estimator: EstimatorParams = Field(default_factory=EstimatorParams)
    kl_samples: int = Field(
        1000, ge=10, description="samples from p_old and from mu for a non-Gaussian KL(p || mu)"
    )
    atom_std: float = Field(
        0.01,
        gt=0,
        description="std of the narrow Gaussians standing in for a density-free mu that is not "
        "an Atoms target (e.g. Empirical)",
    )
    atom_radius: float = Field(
        0.01,
        gt=0,
        description="radius r of the balls that carry an Atoms target's mass (mu2): log mu = "
        "log(w_k / vol_r) inside ball k, its floor_log (-1000) elsewhere",
    )
    gtol: float = Field(1e-4, gt=0, description="trust-constr gradient tolerance")
    xtol: float = Field(1e-6, gt=0, description="trust-constr step tolerance")
    maxiter: int = Field(200, ge=1, description="trust-constr iteration limit per update")
    snapshot_samples: int = Field(500, ge=1, description="samples drawn for a snapshot")


# --------------------------------------------------------------------------- pure functions


def pack(mean: np.ndarray, chol: np.ndarray) -> np.ndarray:
    """x = [mean, log diag(L), L below the diagonal (row-major)] of N(mean, L L^T)."""
    d = mean.size
    rows, cols = np.tril_indices(d, -1)
    return np.concatenate([mean, np.log(np.diag(chol)), chol[rows, cols]])


def unpack(x: torch.Tensor, d: int) -> tuple[torch.Tensor, torch.Tensor]:
    """(mean, L) from x; the inverse of :func:`pack`, differentiable."""
    mean = x[:d]
    chol = torch.diag(torch.exp(x[d : 2 * d]))
    if d > 1:
        rows, cols = torch.tril_indices(d, d, -1)
        chol = chol.index_put((rows, cols), x[2 * d :])
    return mean, chol


def gaussian_log_prob(c: torch.Tensor, mean: torch.Tensor, chol: torch.Tensor) -> torch.Tensor:
    """log N(c | mean, L L^T) for rows of c."""
    z = torch.linalg.solve_triangular(chol, (c - mean).T, upper=False)
    logdet = 2.0 * torch.log(torch.diagonal(chol)).sum()
    return -0.5 * ((z**2).sum(0) + logdet + mean.numel() * LOG_2PI)


def gaussian_kl(
    m0: torch.Tensor, l0: torch.Tensor, m1: torch.Tensor, l1: torch.Tensor
) -> torch.Tensor:
    """KL(N(m0, L0 L0^T) || N(m1, L1 L1^T)) in closed form."""
    m = torch.linalg.solve_triangular(l1, l0, upper=False)
    z = torch.linalg.solve_triangular(l1, (m1 - m0)[:, None], upper=False)
    logdet = 2.0 * (torch.log(torch.diagonal(l1)).sum() - torch.log(torch.diagonal(l0)).sum())
    return 0.5 * ((m**2).sum() + (z**2).sum() - m0.numel() + logdet)


# --------------------------------------------------------------------------- the same in numpy
#
# Values and gradients with respect to x = [mean, log diag(L), L below the diagonal] in closed
# form. Every gradient is a weighted sum over points c_i of d log N(c_i | m, L L^T), so one
# helper (log_prob_grad) carries them all; the formulas mirror the torch functions above
# operation by operation, so the values agree to round-off.


@functools.cache
def _below_diagonal(d: int) -> tuple[np.ndarray, np.ndarray]:
    return np.tril_indices(d, -1)


def unpack_np(x: np.ndarray, d: int) -> tuple[np.ndarray, np.ndarray]:
    """(mean, L) from x, as :func:`unpack` does in torch."""
    x = np.asarray(x, dtype=np.float64)
    chol = np.diag(np.exp(x[d : 2 * d]))
    if d > 1:
        chol[_below_diagonal(d)] = x[2 * d :]
    return x[:d].copy(), chol


def tri_inv(chol: np.ndarray) -> np.ndarray:
    """L^-1 of a lower-triangular L (LAPACK's dtrtri: scipy's solve_triangular checks its
    inputs on every call, which at d = 2 costs more than the solve)."""
    inv, info = dtrtri(chol, lower=1)
    if info != 0:
        raise np.linalg.LinAlgError(f"singular Cholesky factor (dtrtri info {info})")
    return inv


def log_prob_np(
    c: np.ndarray, mean: np.ndarray, chol: np.ndarray, linv: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """log N(c_i | mean, L L^T) and z_i = L^-1 (c_i - mean) (columns of the second array)."""
    z = linv @ (c - mean).T
    logdet = 2.0 * np.log(np.diagonal(chol)).sum()
    return -0.5 * ((z**2).sum(0) + logdet + mean.size * LOG_2PI), z


def log_prob_grad(
    z: np.ndarray, g: np.ndarray, chol: np.ndarray, linv: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Gradient of sum_i g_i log N(c_i | m, L L^T) in m and in L.

    d/dm = L^-T z_i; d/dL = L^-T z_i z_i^T - diag(1 / L_kk). Only the lower triangle of the
    L gradient means anything (L's upper entries are not parameters); :func:`x_gradient`
    reads only that.
    """
    g_mean = linv.T @ (z @ g)
    g_chol = linv.T @ ((z * g) @ z.T) - np.diag(g.sum() / np.diagonal(chol))
    return g_mean, g_chol


def kl_np(
    m0: np.ndarray, l0: np.ndarray, m1: np.ndarray, l1: np.ndarray, l1inv: np.ndarray
) -> tuple[float, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """KL(N(m0, L0 L0^T) || N(m1, L1 L1^T)) and its gradients in m0, L0, m1, L1.

    With M = L1^-1 L0 and z = L1^-1 (m1 - m0): KL = (|M|^2 + |z|^2 - d) / 2 + log det L1 -
    log det L0, so d/dm1 = L1^-T z = -d/dm0, d/dL0 = L1^-T M - diag(1 / L0_kk) and
    d/dL1 = -L1^-T (M M^T + z z^T) + diag(1 / L1_kk).
    """
    m = l1inv @ l0
    z = l1inv @ (m1 - m0)[:, None]
    logdet = 2.0 * (np.log(np.diagonal(l1)).sum() - np.log(np.diagonal(l0)).sum())
    value = 0.5 * ((m**2).sum() + (z**2).sum() - m0.size + logdet)
    g_m1 = (l1inv.T @ z)[:, 0]
    # (lower triangles meaningful only, as in log_prob_grad)
    g_l0 = l1inv.T @ m - np.diag(1.0 / np.diagonal(l0))
    g_l1 = -l1inv.T @ (m @ m.T + z @ z.T) + np.diag(1.0 / np.diagonal(l1))
    return float(value), -g_m1, g_l0, g_m1, g_l1


def x_gradient(g_mean: np.ndarray, g_chol: np.ndarray, chol: np.ndarray) -> np.ndarray:
    """The gradient in x = [mean, log diag(L), L below the diagonal] (chain rule of unpack)."""
    below = g_chol[_below_diagonal(g_mean.size)]
    return np.concatenate([g_mean, np.diagonal(g_chol) * np.diagonal(chol), below])


def _softmax(u: np.ndarray) -> np.ndarray:
    e = np.exp(u - u.max())
    return e / e.sum()


def _logsumexp(u: np.ndarray) -> float:
    top = u.max()
    return float(top + np.log(np.exp(u - top).sum()))


def ball_log_volume(d: int, radius: float) -> float:
    """log vol of a d-dimensional Euclidean ball of radius r: pi^(d/2) r^d / Gamma(d/2 + 1)."""
    return 0.5 * d * float(np.log(np.pi)) + d * float(np.log(radius)) - float(gammaln(0.5 * d + 1))


class AtomBalls(Distribution):
    """An Atoms target (mu2) as a piecewise-constant density G-SPRL's KL can use.

    Atom k's weight w_k is spread uniformly over the ball of radius r around it, so
    log mu(c) = log(sum_k w_k 1[|c - c_k| <= r] / vol_r) there, and log mu(c) = floor_log (the
    paper's exp(-1000)) everywhere else. Far from the atoms the log-density is then *constant*,
    unlike mu1's quadratic decay: a Gaussian p far from the atoms lowers KL(p || mu) by growing
    its entropy, which is the variance increase the paper reports for mu2 (Fig. 5). Samples are
    the atoms plus a uniform jitter inside their ball, so log mu is finite at mu's samples.
    """

    def __init__(self, atoms: Atoms, radius: float) -> None:
        self.points = atoms.points
        self.weights = atoms.weights
        self.floor_log = float(atoms.floor_log)
        self.radius = float(radius)
        self.dim = atoms.dim
        self.log_volume = ball_log_volume(self.dim, self.radius)

    def sample(self, n: int, rng: np.random.Generator) -> np.ndarray:
        k = rng.choice(len(self.points), size=n, p=self.weights)
        u = rng.standard_normal((n, self.dim))
        u /= np.linalg.norm(u, axis=1, keepdims=True)
        r = self.radius * rng.uniform(size=(n, 1)) ** (1.0 / self.dim)
        return self.points[k] + r * u

    def log_prob(self, c: np.ndarray) -> np.ndarray:
        c = np.atleast_2d(c)
        d2 = ((c[:, None, :] - self.points[None]) ** 2).sum(-1)
        mass = (d2 <= self.radius**2) @ self.weights
        with np.errstate(divide="ignore"):
            inside = np.log(mass) - self.log_volume
        return np.where(mass > 0, inside, self.floor_log)


def density_target(
    target: Distribution,
    atom_std: float,
    atom_radius: float,
    n: int,
    rng: np.random.Generator,
) -> Distribution:
    """mu itself where it has a density; an Atoms target as :class:`AtomBalls` of radius
    ``atom_radius``; any other density-free target (e.g. Empirical) as narrow Gaussians of std
    ``atom_std`` on ``n`` of its samples."""
    if target.has_density:
        return target
    if isinstance(target, Atoms):
        return AtomBalls(target, atom_radius)
    points, weights = target.sample(n, rng), np.full(n, 1.0 / n)
    cov = atom_std**2 * np.eye(target.dim)
    return GaussianMixture(weights, [Gaussian(p, cov) for p in points])


class SampledKL:
    """KL(p_x || mu) for a non-Gaussian mu by importance sampling, for p_x truncated to the box.

    Samples come half from p_old and half from mu and are weighted against their mixture
    (0.5 p_old + 0.5 mu), which covers both where p_x is now and where it is going. The
    curriculum plays the box-truncated p_x (rejection sampling), whose density is p_x / Z_x with
    Z_x = P_{p_x}(box); so the estimate is the self-normalised mean of log p_x - log mu over
    the samples inside the box, minus log Z_x (itself an importance-sampling estimate over all
    samples). Without the truncation a Gaussian's KL to a box-bounded mu (the maze's uniform)
    would be infinite; with it, mass pushed out of the box is paid for through -log Z_x.
    """

    def __init__(
        self,
        mu: Distribution,
        mean_old: np.ndarray,
        chol_old: np.ndarray,
        n: int,
        rng: np.random.Generator,
        low: np.ndarray,
        high: np.ndarray,
    ) -> None:
        s_old = mean_old + rng.standard_normal((n, mean_old.size)) @ chol_old.T
        s = np.concatenate([s_old, mu.sample(n, rng)])
        lp_old = Gaussian(mean_old, chol_old @ chol_old.T).log_prob(s)
        with np.errstate(divide="ignore"):
            lp_mu = mu.log_prob(s)
        inside = np.all((s >= low) & (s <= high), axis=1) & np.isfinite(lp_mu)
        self.n_total = len(s)
        log_mu = np.where(inside, lp_mu, 0.0)
        log_proposal = np.logaddexp(lp_old, np.where(inside, lp_mu, -np.inf)) - np.log(2)
        self.samples = torch.as_tensor(s)
        self.inside = torch.as_tensor(inside)
        self.log_mu = torch.as_tensor(log_mu)
        self.log_proposal = torch.as_tensor(log_proposal)
        # The samples inside the box (only they carry weight), for the numpy path.
        self._s_in = s[inside]
        self._log_mu_in = log_mu[inside]
        self._log_proposal_in = log_proposal[inside]

    def __call__(self, mean: torch.Tensor, chol: torch.Tensor) -> torch.Tensor:
        lp = gaussian_log_prob(self.samples, mean, chol)
        log_w = (lp - self.log_proposal)[self.inside]
        log_z = torch.logsumexp(log_w, 0) - float(np.log(self.n_total))
        w = torch.softmax(log_w, dim=0)
        return (w * (lp[self.inside] - self.log_mu[self.inside])).sum() - log_z

    def value_and_grad(
        self, mean: np.ndarray, chol: np.ndarray
    ) -> tuple[float, np.ndarray, np.ndarray]:
        """The KL and its gradients in mean and L, in numpy.

        With q_i = log p_x(s_i) - log mu(s_i) and w the self-normalised weights, the estimate
        is sum_i w_i q_i - log Z_x and d/d log p_x(s_i) = w_i (q_i - sum_j w_j q_j).
        """
        linv = tri_inv(chol)
        lp, z = log_prob_np(self._s_in, mean, chol, linv)
        log_w = lp - self._log_proposal_in
        log_z = _logsumexp(log_w) - float(np.log(self.n_total))
        w = _softmax(log_w)
        q = lp - self._log_mu_in
        value = float((w * q).sum()) - log_z
        g_mean, g_chol = log_prob_grad(z, w * (q - (w * q).sum()), chol, linv)
        return value, g_mean, g_chol


class GaussianKL:
    """KL(N(mean, L L^T) || mu) in closed form for a Gaussian mu (torch and numpy)."""

    def __init__(self, target: Gaussian) -> None:
        self.m_mu = np.asarray(target.mean, dtype=np.float64)
        self.l_mu = np.asarray(target.chol, dtype=np.float64)
        self.l_mu_inv = tri_inv(self.l_mu)
        self._m_mu_t, self._l_mu_t = torch.as_tensor(self.m_mu), torch.as_tensor(self.l_mu)

    def __call__(self, mean: torch.Tensor, chol: torch.Tensor) -> torch.Tensor:
        return gaussian_kl(mean, chol, self._m_mu_t, self._l_mu_t)

    def value_and_grad(
        self, mean: np.ndarray, chol: np.ndarray
    ) -> tuple[float, np.ndarray, np.ndarray]:
        value, g_mean, g_chol, _, _ = kl_np(mean, chol, self.m_mu, self.l_mu, self.l_mu_inv)
        return value, g_mean, g_chol


def kl_to_target_fn(target: Distribution, sampled: SampledKL | None) -> GaussianKL | SampledKL:
    """(mean, L) -> KL(N(mean, L L^T) || mu), callable on torch tensors and with a numpy
    ``value_and_grad``: closed form for a Gaussian mu, else the sampled estimate."""
    if isinstance(target, Gaussian):
        return GaussianKL(target)
    assert sampled is not None
    return sampled


class UpdateProblem:
    """Objective and constraints of one G-SPRL update as numpy functions with gradients.

    Every quantity at a point x is computed once, with its gradient (closed form, cheap next
    to trust-constr's own work), and cached, since trust-constr asks for the objective and each
    constraint (and their Jacobians) separately at the same x.
    """

    def __init__(
        self,
        contexts: np.ndarray,
        values: np.ndarray,
        mean_old: np.ndarray,
        chol_old: np.ndarray,
        kl_to_target,
        maximise_j: bool,
    ) -> None:
        self.d = mean_old.size
        self.c = np.asarray(contexts, dtype=np.float64)
        self.v = np.asarray(values, dtype=np.float64)
        self.m_old = np.asarray(mean_old, dtype=np.float64)
        self.l_old = np.asarray(chol_old, dtype=np.float64)
        self.lp_old, _ = log_prob_np(self.c, self.m_old, self.l_old, tri_inv(self.l_old))
        self.kl_to_target = kl_to_target
        self.maximise_j = maximise_j
        self._key: bytes | None = None
        self._values: dict[str, float] = {}
        self._grads: dict[str, np.ndarray] = {}

    def _forward(self, x: np.ndarray) -> None:
        key = np.asarray(x, dtype=float).tobytes()
        if key == self._key:
            return
        mean, chol = unpack_np(x, self.d)
        linv = tri_inv(chol)
        lp, z = log_prob_np(self.c, mean, chol, linv)
        # Self-normalised: the episodes come from the box-truncated p_old and the candidate
        # is played truncated too, so the plain ratio p_x / p_old is off by Z_x / Z_old.
        w = _softmax(lp - self.lp_old)
        perf = float((w * self.v).sum())
        g_perf = x_gradient(*log_prob_grad(z, w * (self.v - perf), chol, linv), chol)
        kl_old, _, _, g_m, g_l = kl_np(self.m_old, self.l_old, mean, chol, linv)
        values = {"perf": perf, "kl_old": kl_old}
        grads = {"perf": g_perf, "kl_old": x_gradient(g_m, g_l, chol)}
        if not self.maximise_j:
            kl_t, g_m, g_l = self.kl_to_target.value_and_grad(mean, chol)
            values["kl_target"] = kl_t
            grads["kl_target"] = x_gradient(g_m, g_l, chol)
        self._key, self._values, self._grads = key, values, grads

    def value(self, name: str, x: np.ndarray) -> float:
        self._forward(x)
        return self._values[name]

    def gradient(self, name: str, x: np.ndarray) -> np.ndarray:
        self._forward(x)
        return self._grads[name].copy()

    def grad(self, name: str, x: np.ndarray) -> np.ndarray:
        """The gradient as a (1, n) Jacobian row, as NonlinearConstraint wants it."""
        return self.gradient(name, x)[None, :]

    def objective(self, x: np.ndarray) -> float:
        if self.maximise_j:
            return -self.value("perf", x)
        return self.value("kl_target", x)

    def objective_grad(self, x: np.ndarray) -> np.ndarray:
        if self.maximise_j:
            return -self.gradient("perf", x)
        return self.gradient("kl_target", x)


def solve_update(
    problem: UpdateProblem,
    x_old: np.ndarray,
    epsilon: float,
    delta: float,
    bounds: Bounds | None,
    gtol: float,
    xtol: float,
    maxiter: int,
    tol: float = 1e-6,
) -> tuple[np.ndarray, dict[str, Any]]:
    """Solve one update from x_old; returns the accepted x (x_old if rejected) and a log.

    The result is accepted if every constraint (and bound) holds at it and either trust-constr
    reports success or the objective is no worse than at x_old.
    """
    constraints = [
        NonlinearConstraint(
            lambda x: problem.value("kl_old", x),
            -np.inf,
            epsilon,
            jac=lambda x: problem.grad("kl_old", x),
            hess=BFGS(),
        )
    ]
    if not problem.maximise_j:
        constraints.append(
            NonlinearConstraint(
                lambda x: problem.value("perf", x),
                delta,
                np.inf,
                jac=lambda x: problem.grad("perf", x),
                hess=BFGS(),
            )
        )
    x0 = x_old if bounds is None else np.clip(x_old, bounds.lb, bounds.ub)
    f_old = problem.objective(x_old)
    with warnings.catch_warnings():
        # trust-constr warns about singular Jacobians / delta_grad == 0 with BFGS on flat steps.
        warnings.simplefilter("ignore")
        res = minimize(
            problem.objective,
            x0,
            method="trust-constr",
            jac=problem.objective_grad,
            hess=BFGS(),
            constraints=constraints,
            bounds=bounds,
            options={"gtol": gtol, "xtol": xtol, "maxiter": maxiter},
        )
    x = np.asarray(res.x, dtype=float)
    kl_old = problem.value("kl_old", x)
    perf = problem.value("perf", x)
    kl_ok = kl_old <= epsilon + tol
    perf_ok = problem.maximise_j or perf >= delta - tol
    bounds_ok = bounds is None or bool(
        np.all(x >= bounds.lb - tol) and np.all(x <= bounds.ub + tol)
    )
    improved = float(res.fun) <= f_old + tol
    # trust-constr's "success" includes its xtol stop, which can end at an infeasible point:
    # the constraints are checked in every case.
    feasible = kl_ok and perf_ok and bounds_ok
    if res.success and feasible:
        accepted, reason = True, "optimiser converged"
    elif feasible and improved:
        accepted, reason = True, f"constraints hold and objective improved ({res.message})"
    else:
        failed = [
            n
            for n, ok in [
                ("kl_trust_region", kl_ok),
                ("performance", perf_ok),
                ("std_bound", bounds_ok),
                ("objective_not_worse", improved),
            ]
            if not ok
        ]
        accepted, reason = False, f"kept old distribution: {res.message}; violated {failed}"
    log = {
        "accepted": bool(accepted),
        "reason": reason,
        "optimizer_success": bool(res.success),
        "optimizer_iterations": int(res.nit),
        "objective_old": float(f_old),
        "objective_new": float(res.fun),
        "candidate_kl_old_new": float(kl_old),
        "candidate_performance": float(perf),
    }
    return (x if accepted else x_old.copy()), log


# --------------------------------------------------------------------------- the curriculum


class GSPRL(Curriculum[GSPRLParams]):
    """Gaussian self-paced curriculum, updated by eq. (3) with trust-constr."""

    display_name = "G-SPRL"
    state_fields = ("mean", "chol", "delta_reached", "n_updates", "estimator")

    def __init__(self, params: GSPRLParams, ctx: CurriculumContext) -> None:
        super().__init__(params, ctx)
        init = ctx.initial("gaussian")
        if not isinstance(init, Gaussian):
            raise ConfigError(
                f"g_sprl needs a Gaussian initial distribution, the env gave {type(init).__name__}"
            )
        d = ctx.space.dim
        self.mean = np.asarray(init.mean, dtype=float).copy()
        self.chol = np.asarray(init.chol, dtype=float).copy()
        if params.std_lower_bound is None:
            self.std_lb = None
        else:
            lb = np.atleast_1d(np.asarray(params.std_lower_bound, dtype=float))
            lb = np.full(d, lb[0]) if lb.size == 1 else lb
            if lb.shape != (d,) or np.any(lb <= 0):
                raise ConfigError(f"std_lower_bound must be {d} positive values, got {lb}")
            self.std_lb = lb
        # A density stand-in for mu (built once, from the fixed snapshot seed, so it never
        # moves and draws nothing from self.rng).
        self.target = density_target(
            ctx.target,
            params.atom_std,
            params.atom_radius,
            params.kl_samples,
            self.snapshot_rng(),
        )
        self.estimator = build_estimator(params.estimator, ctx)
        self.delta_reached = False
        self.n_updates = 0

    # -- distribution

    def distribution(self) -> Gaussian:
        sp = self.ctx.space
        return Gaussian(self.mean, self.chol @ self.chol.T, sp.low, sp.high)

    def sample(self, n: int) -> np.ndarray:
        sp = self.ctx.space
        c = sample_gaussian_in_box(self.mean, self.chol, n, self.rng, sp.low, sp.high)
        return sp.project(c)

    def _kl_fn(self, rng: np.random.Generator):
        sampled = None
        if not isinstance(self.target, Gaussian):
            sp = self.ctx.space
            sampled = SampledKL(
                self.target, self.mean, self.chol, self.params.kl_samples, rng, sp.low, sp.high
            )
        return kl_to_target_fn(self.target, sampled)

    def kl_to_target(self) -> float:
        """KL(p || mu) of the current distribution (sample-based ones from a fixed seed)."""
        fn = self._kl_fn(self.snapshot_rng())
        return fn.value_and_grad(self.mean, self.chol)[0]

    # -- loop hooks

    def observe(self, batch: EpisodeBatch) -> None:
        self.estimator.observe(batch)

    @single_threaded()
    def update(self, batch: EpisodeBatch) -> dict[str, Any]:
        p = self.params
        kl_before = self.kl_to_target()
        if len(batch) == 0:
            return {
                "phase": "none",
                "accepted": False,
                "reason": "no episodes",
                "kl_to_target": kl_before,
            }
        values = self.estimator.predict(batch.contexts)
        perf_old = float(np.mean(values))
        if perf_old >= p.delta:
            self.delta_reached = True
        maximise_j = not self.delta_reached
        std_lb = self.std_lb
        bound_active = std_lb is not None and kl_before > p.kl_threshold
        bounds = None
        x_old = pack(self.mean, self.chol)
        if std_lb is not None and bound_active:
            d = self.mean.size
            lb = np.full(x_old.size, -np.inf)
            lb[d : 2 * d] = np.log(std_lb)
            bounds = Bounds(lb, np.full(x_old.size, np.inf))
        problem = UpdateProblem(
            batch.contexts, values, self.mean, self.chol, self._kl_fn(self.rng), maximise_j
        )
        x, log = solve_update(problem, x_old, p.epsilon, p.delta, bounds, p.gtol, p.xtol, p.maxiter)
        kl_step = problem.value("kl_old", x)
        perf_new = problem.value("perf", x)
        self.mean, self.chol = unpack_np(x, self.mean.size)
        self.n_updates += 1
        return {
            "phase": "maximise_performance" if maximise_j else "interpolate",
            "delta_reached": bool(self.delta_reached),
            "performance_old": perf_old,
            "performance_new": float(perf_new),
            "kl_old_new": float(kl_step),
            "std_bound_active": bool(bound_active),
            "kl_to_target_before": kl_before,
            "kl_to_target": self.kl_to_target(),
            "mean": self.mean.tolist(),
            "std": np.sqrt(np.diag(self.chol @ self.chol.T)).tolist(),
            **log,
        }

    def snapshot(self) -> Snapshot:
        sp = self.ctx.space
        rng = self.snapshot_rng()
        c = sample_gaussian_in_box(
            self.mean, self.chol, self.params.snapshot_samples, rng, sp.low, sp.high
        )
        return Snapshot(
            particles=sp.project(c),
            extra={"mean": self.mean.copy(), "cov": self.chol @ self.chol.T},
        )
