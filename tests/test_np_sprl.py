"""NP-SPRL: the closed form (4) at the dual optimum solves the discrete problem (3); constraints,
entropy bound, the degenerate interpolation under a Dirac-like target, sampling and state."""

from __future__ import annotations

import numpy as np
import pytest
from pydantic import ValidationError
from scipy.optimize import minimize
from scipy.special import logsumexp
from sprl_curricula.np_sprl import NPSPRL, NPSPRLParams, entropy, kl, np_sprl_step

from sprlcli.api import EpisodeBatch
from sprlcli.contexts import Atoms, ContextSpace, Empirical, Gaussian, GaussianMixture, Uniform
from sprlcli.testing import make_curriculum_context

SPACE = ContextSpace(low=np.array([-4.0, 0.5]), high=np.array([4.0, 8.0]), names=("pos", "width"))
MODES = np.array([[-3.0, 0.5], [3.0, 0.5]])
MU1 = GaussianMixture([0.5, 0.5], [Gaussian(m, 1e-4 * np.eye(2)) for m in MODES])
MU2 = Atoms(MODES)


def wide_gates(c: np.ndarray) -> np.ndarray:
    """A J(pi, c) that rewards wide gates (the point-mass agent early in training)."""
    return 8.0 / (1.0 + np.exp(-(c[:, 1] - 3.0) / 0.5))


def make(target, seed=0, init=None, space=SPACE, **params) -> NPSPRL:
    init = Uniform(space.low, space.high) if init is None else init
    ctx = make_curriculum_context(space, target, init, seed, gamma=0.95)
    return NPSPRL(NPSPRLParams(**params), ctx)


def episodes(c: np.ndarray, v: np.ndarray) -> EpisodeBatch:
    return EpisodeBatch(c, v, v, v > 4, np.full(len(v), 100))


def run(cur: NPSPRL, j, iterations: int, rng: np.random.Generator, n: int = 40):
    infos = []
    for _ in range(iterations):
        c = cur.sample(n)
        batch = episodes(c, j(c) + 0.1 * rng.standard_normal(n))
        cur.observe(batch)
        old = cur.log_p.copy()
        info = cur.update(batch)
        infos.append((old, cur.log_p.copy(), info))
    return infos


# --------------------------------------------------------------------------- the math


def primal_slsqp(log_mu, log_q, j, eps, delta, h_lb, maximise_j):
    """Problem (3) over the simplex with a generic constrained solver."""
    m = len(log_mu)

    def safe_log(p):
        return np.log(np.maximum(p, 1e-300))

    def kl_np(p, lq):
        return float(np.sum(p * (safe_log(p) - lq)))

    if maximise_j:
        obj = lambda p: -float(p @ j)  # noqa: E731
    else:
        obj = lambda p: kl_np(p, log_mu)  # noqa: E731
    cons = [
        {"type": "eq", "fun": lambda p: np.sum(p) - 1.0},
        {"type": "ineq", "fun": lambda p: eps - kl_np(p, log_q)},
    ]
    if not maximise_j:
        cons.append({"type": "ineq", "fun": lambda p: float(p @ j) - delta})
    if h_lb is not None:
        cons.append({"type": "ineq", "fun": lambda p: -np.sum(p * safe_log(p)) - h_lb})
    res = minimize(
        obj,
        np.exp(log_q),
        method="SLSQP",
        bounds=[(0.0, 1.0)] * m,
        constraints=cons,
        options={"maxiter": 2000, "ftol": 1e-12},
    )
    assert res.success, res.message
    return res.x, res.fun


@pytest.mark.parametrize(
    "maximise_j, h_lb",
    [(False, None), (True, None), (False, 2.2), (True, 2.2)],
)
def test_closed_form_at_dual_optimum_solves_the_discrete_problem(maximise_j, h_lb):
    rng = np.random.default_rng(5)
    m = 12
    log_mu = rng.normal(size=m) * 2.0
    log_mu -= logsumexp(log_mu)
    log_q = rng.normal(size=m)
    log_q -= logsumexp(log_q)
    j = rng.uniform(0.0, 10.0, size=m)
    q = np.exp(log_q)
    eps, delta = 0.3, float(q @ j) + 0.5
    log_p, info = np_sprl_step(log_mu, log_q, j, eps, delta, h_lb, maximise_j)
    assert info["accepted"], info["reason"]
    p = np.exp(log_p)
    p_ref, f_ref = primal_slsqp(log_mu, log_q, j, eps, delta, h_lb, maximise_j)
    f = -float(p @ j) if maximise_j else kl(log_p, log_mu)
    assert f == pytest.approx(f_ref, abs=1e-4, rel=1e-4)
    assert np.abs(p - p_ref).max() < 1e-3
    assert kl(log_p, log_q) <= eps + 1e-6
    if not maximise_j:
        assert p @ j >= delta - 1e-4
    if h_lb is not None:
        assert entropy(log_p) >= h_lb - 1e-4
        assert info["omega"] > 0.1  # the bound binds (H(q) = 2.03 < 2.2)
    if not maximise_j:
        assert info["alpha"] > 0.1 and info["eta"] > 0.1  # both constraints bind


def test_infeasible_interpolation_maximises_performance_under_the_remaining_constraints():
    rng = np.random.default_rng(5)
    log_mu = rng.normal(size=12) * 2.0
    log_mu -= logsumexp(log_mu)
    log_q = rng.normal(size=12)
    log_q -= logsumexp(log_q)
    j = rng.uniform(0.0, 10.0, size=12)
    delta = float(np.exp(log_q) @ j) + 0.5  # out of reach with H >= 2.4 and KL <= 0.3
    log_p, info = np_sprl_step(log_mu, log_q, j, 0.3, delta, 2.4, False)
    assert info["accepted"] and info["phase"].startswith("maximise_performance (interpolation")
    assert kl(log_p, log_q) <= 0.3 + 1e-6 and entropy(log_p) >= 2.4 - 1e-4
    assert np.exp(log_p) @ j < delta


def test_unreachable_delta_falls_back_to_maximising_performance():
    rng = np.random.default_rng(2)
    log_q = np.full(10, -np.log(10))
    log_mu = rng.normal(size=10)
    log_mu -= logsumexp(log_mu)
    j = np.linspace(0.0, 1.0, 10)
    log_p, info = np_sprl_step(log_mu, log_q, j, 0.1, 5.0, None, False)
    assert info["phase"].startswith("maximise_performance")
    ref, _ = np_sprl_step(log_mu, log_q, j, 0.1, 5.0, None, True)
    assert np.allclose(log_p, ref)
    assert kl(log_p, log_q) <= 0.1 + 1e-6


# --------------------------------------------------------------------------- the curriculum


def test_trust_region_and_performance_constraint_hold_in_every_update():
    cur = make(MU1, delta=4.0, epsilon=0.25, entropy_lower_bound=4.0, kl_threshold=1000.0)
    infos = run(cur, wide_gates, 12, np.random.default_rng(1))
    j_est = cur.estimator
    assert any(info["phase"] == "interpolate" for *_, info in infos)
    for old, new, info in infos:
        assert info["accepted"], info["reason"]
        assert kl(new, old) <= 0.25 * (1 + 1e-4) + 1e-8
        if info["phase"] == "interpolate":
            assert info["performance_new"] >= 4.0 - 1e-3
    # The last update's constraint, rechecked from the estimator itself.
    assert np.exp(cur.log_p) @ j_est.predict(cur.centers) >= 4.0 - 0.05


def test_entropy_bound_holds_while_kl_to_target_is_above_threshold():
    cur = make(MU1, delta=4.0, epsilon=0.25, entropy_lower_bound=4.0, kl_threshold=1000.0)
    infos = run(cur, wide_gates, 25, np.random.default_rng(1))
    active = [info for *_, info in infos if info["entropy_bound_active"]]
    assert active and all(info["kl_to_target_before"] > 1000.0 for info in active)
    for _old, new, info in infos:
        if info["entropy_bound_active"]:
            assert entropy(new) >= 4.0 - 1e-3
    # The bound did bind: without it the entropy falls below H_LB on the same data.
    assert any(info["omega"] > 0 for info in active)


def test_dirac_like_target_gives_a_degenerate_interpolation():
    """Paper, sec. 4: under mu2 the mass jumps onto the atoms and stays on the easy contexts;
    almost nothing is put on intermediate gate widths."""
    cur = make(MU2, delta=4.0, epsilon=0.25, entropy_lower_bound=4.0, kl_threshold=1000.0)
    run(cur, wide_gates, 8, np.random.default_rng(1))
    p, c = cur.probs, cur.centers
    at_modes = (np.abs(np.abs(c[:, 0]) - 3.0) < 0.2) & (c[:, 1] < 0.7)
    intermediate = (c[:, 1] > 0.8) & (c[:, 1] < 2.5)
    assert p[at_modes].sum() > 0.4
    assert p[c[:, 1] > 3.0].sum() > 0.4
    assert p[intermediate].sum() < 1e-3
    # both atoms get mass, not just one
    assert p[at_modes & (c[:, 0] < 0)].sum() > 0.05 and p[at_modes & (c[:, 0] > 0)].sum() > 0.05


def test_target_masses_and_initial_histogram():
    cur = make(MU2, grid=10)
    assert len(cur.centers) == 100
    assert np.sort(np.exp(cur.log_mu))[-2:] == pytest.approx([0.5, 0.5])
    # A density-free initial distribution is histogrammed.
    pts = np.array([[-3.9, 0.6], [3.9, 7.9]])
    cur = make(MU2, grid=10, init=Empirical(pts, np.array([0.25, 0.75])))
    top = np.argsort(cur.probs)[-2:]
    assert cur.probs[top].sum() == pytest.approx(1.0, abs=1e-6)
    assert sorted(cur.probs[top]) == pytest.approx([0.25, 0.75], abs=0.01)


def test_sampling_draws_a_cell_then_uniformly_inside_it():
    cur = make(MU1, grid=[4, 3])
    rng = np.random.default_rng(0)
    logits = rng.normal(size=12)
    cur.log_p = logits - logsumexp(logits)
    c = cur.sample(40000)
    assert SPACE.contains(c).all()
    idx = cur._cell_index(c)
    freq = np.bincount(idx, minlength=12) / len(c)
    assert np.abs(freq - cur.probs).max() < 0.01
    # uniform inside a cell: offsets from the centre fill the cell
    off = (c - cur.centers[idx]) / cur.half_widths
    assert np.abs(off).max() <= 1.0 + 1e-9 and np.abs(off).mean() == pytest.approx(0.5, abs=0.02)


def test_finite_support_cells_are_the_support_points():
    space = ContextSpace(
        low=np.array([0.0]),
        high=np.array([1.0]),
        names=("t",),
        support=np.linspace(0, 1, 7)[:, None],
    )
    cur = make(Atoms(np.array([[0.0]])), space=space, delta=0.5)
    c = cur.sample(200)
    assert np.isin(c[:, 0], space.support[:, 0]).all()
    batch = episodes(c, (c[:, 0] > 0.5).astype(float))
    cur.observe(batch)
    info = cur.update(batch)
    assert info["accepted"] and cur.estimator.__class__.__name__ == "WindowEstimator"


def test_snapshot_is_cells_with_probabilities():
    cur = make(MU1, grid=5)
    snap = cur.snapshot()
    assert snap.particles.shape == (25, 2)
    assert snap.weights.sum() == pytest.approx(1.0)
    assert np.array_equal(snap.extra["probs"], snap.weights)


def test_params_reject_unknown_keys():
    with pytest.raises(ValidationError):
        NPSPRLParams(eps=0.1)


def test_target_with_zero_density_cells_moves_the_curriculum_and_keeps_the_kl_finite():
    """The maze's ``feasible`` target has log mu = -inf outside the free region: those cells are
    floored (never NaN) and the curriculum moves its mass onto the target's support."""
    left = Uniform([-4.0, 0.5], [0.0, 8.0])  # log_prob = -inf for pos > 0
    cur = make(left, delta=4.0)
    assert np.all(np.isfinite(cur.log_mu))
    right = cur.centers[:, 0] > 0
    assert np.all(cur.log_mu[right] <= -1000.0)
    infos = run(cur, lambda c: np.full(len(c), 8.0), 8, np.random.default_rng(0))
    for _, _, info in infos:
        assert np.isfinite(info["kl_to_target"]) and np.isfinite(info["kl_old_new"])
        assert info["accepted"] and info["kl_old_new"] <= 0.25 * (1 + 1e-4) + 1e-8
    assert infos[-1][2]["kl_to_target"] < infos[0][2]["kl_to_target_before"]
    assert cur.probs[~right].sum() > 0.9


def test_kl_and_entropy_treat_empty_cells_as_zero():
    with np.errstate(divide="ignore"):
        log_p = np.log(np.array([0.5, 0.5, 0.0]))
    log_q = np.array([np.log(0.25), np.log(0.25), -np.inf])
    with np.errstate(invalid="raise"):
        assert kl(log_p, log_q) == pytest.approx(np.log(2.0))
        assert entropy(log_p) == pytest.approx(np.log(2.0))
