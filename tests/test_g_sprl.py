"""G-SPRL: parametrisation and KL maths, the constrained update (trust region, performance
constraint, std bound, accept / keep-old), the bimodal-target behaviour, snapshot and state."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from pydantic import ValidationError
from sprl_curricula.g_sprl import (
    GSPRL,
    GSPRLParams,
    SampledKL,
    UpdateProblem,
    gaussian_kl,
    pack,
    solve_update,
    unpack,
)

from sprlcli.api import CurriculumContext, EpisodeBatch
from sprlcli.contexts import Atoms, ContextSpace, Gaussian, GaussianMixture, Uniform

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
    ctx = CurriculumContext(
        space=SPACE,
        target=target,
        initial=lambda family: INIT,
        rng=np.random.default_rng(seed),
        gamma=0.95,
    )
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


# --------------------------------------------------------------------------- bimodal target


@pytest.mark.parametrize("target", [MU1, MU2], ids=["mu1", "mu2"])
def test_bimodal_target_ends_on_one_mode_or_broad(target):
    """Paper, sec. 5: G-SPRL cannot represent both modes; it commits to one (or stays broad)."""
    cur = make(target, kl_samples=500, **POINT_MASS)
    run(cur, learning_agent, 22)
    std = np.sqrt(np.diag(cur.chol @ cur.chol.T))
    on_one_mode = abs(abs(cur.mean[0]) - 3.0) < 0.5 and std[0] < 1.0
    broad = std[0] > 2.5
    assert on_one_mode or broad
    assert not (abs(cur.mean[0]) < 1.0 and std[0] < 1.0)  # never a narrow Gaussian in between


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


def test_state_round_trip_gives_the_same_next_samples_and_update():
    a = make(MU2, seed=3, **POINT_MASS)
    run(a, learning_agent, 4)
    b = make(MU2, seed=99, **POINT_MASS)
    b.load_state_dict(a.state_dict())
    assert np.array_equal(a.sample(25), b.sample(25))
    c = SPACE.uniform(40, np.random.default_rng(7))
    batch = episodes(c, learning_agent(c, 4))
    infos = []
    for cur in (a, b):
        cur.observe(batch)
        infos.append(cur.update(batch))
    assert infos[0] == infos[1]
    assert np.array_equal(a.mean, b.mean) and np.array_equal(a.chol, b.chol)
    assert np.array_equal(a.sample(10), b.sample(10))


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
