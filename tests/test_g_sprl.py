"""G-SPRL: parametrisation and KL maths, the constrained update (trust region, performance
constraint, std bound, accept / keep-old), the bimodal-target behaviour, snapshot and state."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from pydantic import ValidationError
from sprl_curricula.g_sprl import (
    GSPRL,
    AtomBalls,
    GSPRLParams,
    SampledKL,
    UpdateProblem,
    gaussian_kl,
    pack,
    solve_update,
    unpack,
)

from sprlcli.api import EpisodeBatch
from sprlcli.contexts import (
    Atoms,
    ContextSpace,
    Gaussian,
    GaussianMixture,
    Uniform,
    sample_gaussian_in_box,
)
from sprlcli.testing import make_curriculum_context

SPACE = ContextSpace(low=np.array([-4.0, 0.5]), high=np.array([4.0, 8.0]), names=("pos", "width"))
MODES = np.array([[-3.0, 0.5], [3.0, 0.5]])
MU1 = GaussianMixture([0.5, 0.5], [Gaussian(m, 1e-4 * np.eye(2)) for m in MODES])
MU2 = Atoms(MODES)
INIT = Gaussian([0.0, 4.25], np.diag([2.0**2, 1.875**2]), SPACE.low, SPACE.high)
POINT_MASS = dict(delta=4.0, epsilon=0.25, std_lower_bound=[0.2, 0.1875], kl_threshold=8000.0)


def learning_agent(c: np.ndarray, k: int) -> np.ndarray:
    """J(pi_k, c): wide gates are easy; the width the agent masters shrinks with iteration k."""
    threshold = max(0.5, 6.0 - 0.25 * k)
    return 8.0 / (1.0 + np.exp(-(c[:, 1] - threshold) / 0.3))


def make(target, seed=0, **params) -> GSPRL:
    ctx = make_curriculum_context(SPACE, target, INIT, seed, gamma=0.95)
    return GSPRL(GSPRLParams(**params), ctx)


def episodes(c: np.ndarray, v: np.ndarray) -> EpisodeBatch:
    return EpisodeBatch(c, v, v, v > 4, np.full(len(v), 100))


def dist(cur: GSPRL) -> tuple[torch.Tensor, torch.Tensor]:
    return torch.as_tensor(cur.mean), torch.as_tensor(cur.chol)


def run(cur: GSPRL, j, iterations: int, seed: int = 1, n: int = 40):
    """Drive the curriculum; record (old (mean, L), new (mean, L), update log) per update."""
    rng = np.random.default_rng(seed)
    out = []
    for k in range(iterations):
        c = cur.sample(n)
        batch = episodes(c, j(c, k) + 0.1 * rng.standard_normal(n))
        cur.observe(batch)
        old = dist(cur)
        info = cur.update(batch)
        out.append((old, dist(cur), info))
    return out


# --------------------------------------------------------------------------- maths


def test_pack_unpack_round_trip():
    mean = np.array([0.3, -1.0])
    chol = np.array([[1.5, 0.0], [0.4, 0.2]])
    m, ell = unpack(torch.as_tensor(pack(mean, chol)), 2)
    assert np.allclose(m.numpy(), mean) and np.allclose(ell.numpy(), chol)


def test_gaussian_kl_matches_the_formula_on_covariances():
    m0, m1 = np.array([0.0, 1.0]), np.array([1.0, -0.5])
    s0 = np.array([[2.0, 0.3], [0.3, 0.5]])
    s1 = np.array([[1.0, -0.2], [-0.2, 0.8]])
    s1i = np.linalg.inv(s1)
    ref = 0.5 * (
        np.trace(s1i @ s0)
        + (m1 - m0) @ s1i @ (m1 - m0)
        - 2
        + np.log(np.linalg.det(s1) / np.linalg.det(s0))
    )
    l0, l1 = np.linalg.cholesky(s0), np.linalg.cholesky(s1)
    got = gaussian_kl(*(torch.as_tensor(a) for a in (m0, l0, m1, l1)))
    assert float(got) == pytest.approx(ref, rel=1e-10)
    assert float(gaussian_kl(*(torch.as_tensor(a) for a in (m0, l0, m0, l0)))) == pytest.approx(0)


def test_sampled_kl_agrees_with_the_closed_form():
    """The importance-sampled KL (for non-Gaussian mu) on a Gaussian mu, far from the box edges."""
    big = ContextSpace(low=np.array([-50.0, -50.0]), high=np.array([50.0, 50.0]), names=("a", "b"))
    mu = Gaussian([1.0, 2.0], np.diag([0.5, 0.3]))
    m_old, l_old = np.array([0.0, 0.0]), np.diag([1.5, 1.0])
    skl = SampledKL(mu, m_old, l_old, 4000, np.random.default_rng(0), big.low, big.high)
    m_new = torch.tensor([0.5, 1.0], dtype=torch.float64)
    l_new = torch.diag(torch.tensor([1.0, 0.7], dtype=torch.float64))
    exact = gaussian_kl(m_new, l_new, torch.as_tensor(mu.mean), torch.as_tensor(mu.chol))
    assert float(skl(m_new, l_new)) == pytest.approx(float(exact), rel=0.05)


# --------------------------------------------------------------------------- the update


def test_trust_region_and_performance_constraint_hold_and_mean_moves_to_target():
    target = Gaussian([2.5, 1.0], np.diag([0.1, 0.1]))
    cur = make(target, **POINT_MASS)
    log = run(cur, learning_agent, 26)
    reached = False
    for (m0, l0), (m1, l1), info in log:
        assert float(gaussian_kl(m0, l0, m1, l1)) <= 0.25 + 1e-3
        assert info["kl_old_new"] <= 0.25 + 1e-3
        reached = reached or info["phase"] == "interpolate"
        if reached and info["accepted"]:
            assert info["phase"] == "interpolate"  # once delta is reached, it stays reached
            assert info["performance_new"] >= 4.0 - 1e-3
    assert log[0][2]["phase"] == "maximise_performance"
    assert reached
    start = np.linalg.norm(INIT.mean - target.mean)
    assert np.linalg.norm(cur.mean - target.mean) < 0.1 * start
    assert log[-1][2]["kl_to_target"] < 0.1


def test_no_move_towards_target_when_performance_forbids_it():
    """J is high only for wide gates and never improves: the mean stays on the wide side."""
    target = Gaussian([2.5, 1.0], np.diag([0.1, 0.1]))
    cur = make(target, **POINT_MASS)
    run(cur, lambda c, k: learning_agent(c, 0), 10)
    assert cur.mean[1] > 4.0


def test_std_lower_bound_holds_while_kl_to_target_is_above_threshold():
    """Easy everywhere, narrow target: the distribution shrinks onto mu but not below sigma_LB."""
    target = Gaussian([1.0, 3.0], 0.01 * np.eye(2))  # KL(p || mu) ~ 4.6 when std = sigma_LB
    cur = make(target, delta=4.0, epsilon=0.5, std_lower_bound=[0.3, 0.25], kl_threshold=6.0)
    log = run(cur, lambda c, k: np.full(len(c), 8.0), 30)
    lb = np.array([0.3, 0.25])
    active = [info for *_, info in log if info["std_bound_active"]]
    assert active and all(info["kl_to_target_before"] > 6.0 for info in active)
    for *_, info in log:
        if info["std_bound_active"]:
            assert np.all(np.array(info["std"]) >= lb - 1e-6)
    # the bound binds for a while, and is released once KL(p || mu) <= kl_threshold
    assert any(np.any(np.array(info["std"]) < lb * 1.01) for info in active)
    assert not log[-1][2]["std_bound_active"]
    assert np.all(np.sqrt(np.diag(cur.chol @ cur.chol.T)) < lb)


def test_rejected_result_keeps_the_old_distribution():
    c = SPACE.uniform(40, np.random.default_rng(0))
    v = np.random.default_rng(1).uniform(0, 1, 40)
    x_old = pack(INIT.mean, INIT.chol)
    target = Gaussian([2.5, 1.0], np.diag([0.1, 0.1]))
    from sprl_curricula.g_sprl import kl_to_target_fn

    problem = UpdateProblem(c, v, INIT.mean, INIT.chol, kl_to_target_fn(target, None), False)
    # delta = 100 is unreachable with values in [0, 1]
    x, log = solve_update(problem, x_old, 0.25, 100.0, None, 1e-4, 1e-6, maxiter=20)
    assert not log["accepted"] and "kept old" in log["reason"] and "performance" in log["reason"]
    assert np.array_equal(x, x_old)


def test_performance_estimate_is_that_of_the_box_truncated_candidate():
    """Episodes come from the truncated p_old and the candidate is played truncated: the
    self-normalised estimate matches E_{p_x, truncated}[J]; the plain ratio mean would be off by
    Z_x / Z_old (here the candidate has much more mass outside the box)."""
    from sprl_curricula.g_sprl import kl_to_target_fn

    rng = np.random.default_rng(0)
    c = sample_gaussian_in_box(INIT.mean, INIT.chol, 4000, rng, SPACE.low, SPACE.high)
    target = Gaussian([2.5, 1.0], np.diag([0.1, 0.1]))
    fn = kl_to_target_fn(target, None)
    mean_x, chol_x = np.array([3.0, 2.0]), np.diag([1.5, 1.5])  # Z_x / Z_old ~ 0.7
    x = pack(mean_x, chol_x)
    flat = UpdateProblem(c, np.full(len(c), 5.0), INIT.mean, INIT.chol, fn, False)
    assert flat.value("perf", x) == pytest.approx(5.0, rel=1e-12)
    j = c[:, 1]  # J = gate width
    problem = UpdateProblem(c, j, INIT.mean, INIT.chol, fn, False)
    truth = sample_gaussian_in_box(mean_x, chol_x, 200_000, rng, SPACE.low, SPACE.high)[:, 1]
    assert problem.value("perf", x) == pytest.approx(truth.mean(), rel=0.05)


def test_optimiser_success_at_an_infeasible_point_is_rejected(monkeypatch):
    """trust-constr can stop on xtol ("success") outside the trust region: not accepted."""
    import sprl_curricula.g_sprl as g
    from scipy.optimize import OptimizeResult

    c = SPACE.uniform(40, np.random.default_rng(0))
    v = np.full(40, 8.0)
    target = Gaussian([2.5, 1.0], np.diag([0.1, 0.1]))
    problem = UpdateProblem(c, v, INIT.mean, INIT.chol, g.kl_to_target_fn(target, None), False)
    x_old = pack(INIT.mean, INIT.chol)
    x_far = pack(target.mean, target.chol)  # KL(p_old || p_x) >> epsilon
    fake = OptimizeResult(
        x=x_far, success=True, fun=problem.objective(x_far), nit=3, message="xtol reached"
    )
    monkeypatch.setattr(g, "minimize", lambda *a, **k: fake)
    x, log = solve_update(problem, x_old, 0.25, 4.0, None, 1e-4, 1e-6, maxiter=20)
    assert not log["accepted"] and "kl_trust_region" in log["reason"]
    assert np.array_equal(x, x_old)


# --------------------------------------------------------------------------- bimodal target


def test_bimodal_mu1_ends_on_one_mode():
    """Paper, sec. 5.2 / Fig. 4: under mu1 G-SPRL cannot cover both modes and commits to one."""
    cur = make(MU1, kl_samples=500, **POINT_MASS)
    run(cur, learning_agent, 22)
    std = np.sqrt(np.diag(cur.chol @ cur.chol.T))
    assert abs(abs(cur.mean[0]) - 3.0) < 0.5 and std[0] < 1.0
    assert cur.mean[1] < 2.0  # and moved down to the narrow gates


def test_bimodal_mu2_increases_the_variance():
    """Paper, sec. 5.2 / Fig. 5: under mu2 (log mu = -1000 almost everywhere) the constant
    log-likelihood away from the atoms makes G-SPRL grow its variance instead of moving to a
    mode, while mu1 (same samples, quadratic log-likelihood) narrows it."""
    cur = make(MU2, kl_samples=500, **POINT_MASS)
    log = run(cur, learning_agent, 12)
    std = np.sqrt(np.diag(cur.chol @ cur.chol.T))
    assert np.all(std > 2.0 * np.sqrt(np.diag(INIT.cov)))
    assert log[-1][2]["phase"] == "interpolate"
    # KL(p || mu2) ~ 1000 - H(p): finite, and it fell while the entropy grew
    assert 900 < log[-1][2]["kl_to_target"] < log[0][2]["kl_to_target"]


def test_atoms_target_becomes_balls_with_a_floor_elsewhere():
    """mu2 for G-SPRL: w_k / vol_r inside the ball of radius r around atom k, exp(-1000) else."""
    cur = make(MU2, atom_radius=0.02)
    mu = cur.target
    assert isinstance(mu, AtomBalls)
    lp = mu.log_prob(np.array([[-3.0, 0.5], [3.01, 0.5], [0.0, 4.0], [-3.0, 0.53]]))
    inside = np.log(0.5 / (np.pi * 0.02**2))
    np.testing.assert_allclose(lp, [inside, inside, -1000.0, -1000.0])
    c = mu.sample(2000, np.random.default_rng(0))
    d = np.min(np.linalg.norm(c[:, None] - MODES[None], axis=-1), axis=1)
    assert np.all(d <= 0.02) and np.mean(d) > 0.01  # jittered inside the balls, not on the atoms
    assert abs(np.mean(c[:, 0] < 0) - 0.5) < 0.05
    assert np.all(mu.log_prob(c) == inside)
    assert not MU2.has_density  # the Atoms target itself is unchanged (NP-SPRL's cells)


# --------------------------------------------------------------------------- plumbing


def test_samples_are_inside_the_box():
    cur = make(MU1, **POINT_MASS)
    cur.mean = np.array([3.9, 0.6])  # most mass outside the box
    c = cur.sample(500)
    assert SPACE.contains(c).all()


def test_snapshot_does_not_consume_the_rng():
    a, b = make(MU1, seed=4), make(MU1, seed=4)
    snap = a.snapshot()
    assert snap.particles.shape == (500, 2)
    assert np.array_equal(snap.extra["mean"], INIT.mean)
    assert np.allclose(snap.extra["cov"], INIT.cov)
    assert np.array_equal(a.sample(10), b.sample(10))
    assert np.array_equal(a.snapshot().particles, b.snapshot().particles)


def test_update_log_is_json_serialisable():
    import json

    cur = make(MU1, **POINT_MASS)
    (*_, info), *_ = run(cur, learning_agent, 1)
    json.dumps(info)
    assert {"phase", "accepted", "reason", "kl_old_new", "kl_to_target"} <= set(info)


def test_params_reject_unknown_keys_and_bad_bounds():
    with pytest.raises(ValidationError):
        GSPRLParams(eps=0.1)
    from sprlcli.errors import ConfigError

    with pytest.raises(ConfigError):
        make(MU1, std_lower_bound=[0.1, 0.2, 0.3])


def test_sampled_kl_to_a_box_uniform_is_finite_and_penalises_mass_outside_the_box():
    """The maze's case: mu uniform over the box; the KL is that of the box-truncated p."""
    box = ContextSpace(low=np.array([-3.0, -3.0]), high=np.array([15.0, 15.0]), names=("x", "y"))
    mu = Uniform(box.low, box.high)
    chol = torch.diag(torch.tensor([3.0, 3.0], dtype=torch.float64))

    def kl_at(center):
        m = np.array(center, dtype=float)
        skl = SampledKL(mu, m, chol.numpy(), 4000, np.random.default_rng(0), box.low, box.high)
        return float(skl(torch.as_tensor(m), chol))

    centre, corner = kl_at([6.0, 6.0]), kl_at([-3.0, -3.0])
    # exact for the centred one (box mass ~ 0.997): log(18^2) - H(N(0, 9 I))
    exact = np.log(18.0**2) - (1 + np.log(2 * np.pi * 9.0))
    assert centre == pytest.approx(exact, abs=0.05)
    assert np.isfinite(corner) and corner > centre + 1.0


@pytest.mark.parametrize("target", ["gaussian", "atoms", "mixture"])
def test_numpy_values_and_gradients_equal_torch_autograd(target):
    """UpdateProblem's closed-form gradients against autograd of the torch formulas."""
    from sprl_curricula.g_sprl import gaussian_log_prob, kl_to_target_fn

    rng = np.random.default_rng(0)
    mean, chol = np.array([0.3, 4.25]), np.array([[2.0, 0.0], [0.4, 1.875]])
    c = rng.normal(mean, [2.0, 1.8], size=(40, 2))
    v = rng.uniform(0.0, 8.0, 40)
    if target == "gaussian":
        fn = kl_to_target_fn(Gaussian([1.0, 2.0], [[0.3, 0.1], [0.1, 0.2]]), None)
    else:
        mu = AtomBalls(MU2, 0.01) if target == "atoms" else MU1
        fn = SampledKL(mu, mean, chol, 1000, rng, SPACE.low, SPACE.high)
    problem = UpdateProblem(c, v, mean, chol, fn, False)
    ct, m_old, l_old = (torch.as_tensor(a) for a in (c, mean, chol))
    for _ in range(4):
        x = pack(mean, chol) + 0.3 * rng.standard_normal(5)
        xt = torch.tensor(x, requires_grad=True)
        m, ell = unpack(xt, 2)
        lp_ratio = gaussian_log_prob(ct, m, ell) - gaussian_log_prob(ct, m_old, l_old)
        outs = {
            "perf": (torch.softmax(lp_ratio, 0) * torch.as_tensor(v)).sum(),
            "kl_old": gaussian_kl(m_old, l_old, m, ell),
            "kl_target": fn(m, ell),
        }
        for name, out in outs.items():
            (g,) = torch.autograd.grad(out, xt, retain_graph=True)
            assert problem.value(name, x) == pytest.approx(float(out.detach()), rel=1e-11)
            np.testing.assert_allclose(problem.gradient(name, x), g.numpy(), rtol=1e-9, atol=1e-11)
