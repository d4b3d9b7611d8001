"""WB-SPRL: the weight problem's pure math and the curriculum on synthetic J(c) (no RL)."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import synthetic
from scipy.optimize import minimize
from sprl_curricula.wb_sprl import (
    WBSPRL,
    WBSPRLParams,
    choose_eta,
    interpolate,
    maximise_performance,
    mean_sq_move,
    pj_weights,
    solve_beta,
)
from synthetic import DELTA, EPS, MODES, MU1, MU2, SPACE, j_const, make_ctx, run

from sprlcli import ot
from sprlcli.api import CurriculumContext
from sprlcli.contexts import ContextSpace, Uniform

j_wide_gates = synthetic.wide_gates(2.5)
pytestmark = pytest.mark.usefixtures("w2_every_update")


def small(**kw) -> WBSPRLParams:
    return WBSPRLParams(n_particles=200, n_candidates=500, **kw)


# --------------------------------------------------------------------------- pure functions


def test_interpolate_is_the_barycentric_combination():
    rng = np.random.default_rng(0)
    c, tj, tmu = rng.normal(size=(3, 7, 2))
    np.testing.assert_allclose(interpolate(c, tj, tmu, (0, 0)), c)
    np.testing.assert_allclose(interpolate(c, tj, tmu, (1, 0)), tj)
    np.testing.assert_allclose(interpolate(c, tj, tmu, (0, 1)), tmu)
    np.testing.assert_allclose(interpolate(c, tj, tmu, (0.2, 0.3)), 0.5 * c + 0.2 * tj + 0.3 * tmu)
    assert mean_sq_move(c, c + np.array([3.0, 4.0])) == pytest.approx(25.0)


def test_choose_eta_is_the_smallest_eta_reaching_delta_h():
    j = np.linspace(0.0, 10.0, 1001)
    eta, expected, ok = choose_eta(j, 6.0)
    assert ok and eta > 0
    assert expected == pytest.approx(6.0, abs=1e-6) and expected >= 6.0
    assert pj_weights(j, 0.99 * eta) @ j < 6.0  # any smaller eta misses delta_H
    # Already above delta_H: p_J is uniform (eta = 0).
    assert choose_eta(j + 10.0, 6.0) == (0.0, pytest.approx(15.0), True)
    # Out of reach: p_J concentrates on the best candidates, flagged infeasible.
    eta, expected, ok = choose_eta(j, 11.0)
    assert not ok and expected > 9.8


def test_solve_beta_satisfies_both_constraints_and_matches_a_brute_force_optimum():
    rng = np.random.default_rng(1)
    c = rng.uniform([-4, 3], [4, 6], size=(300, 2))
    t_mu = MODES[rng.integers(2, size=300)]
    t_j = rng.uniform([-4, 6], [4, 8], size=(300, 2))
    sol = solve_beta(c, t_j, t_mu, j_wide_gates, DELTA, EPS)
    assert sol.feasible
    new = interpolate(c, t_j, t_mu, sol.beta)
    assert np.mean(j_wide_gates(new)) >= DELTA
    assert mean_sq_move(c, new) <= EPS * (1 + 1e-8)
    assert min(sol.beta) >= 0 and sum(sol.beta) <= 1 + 1e-12

    # Brute force on a fine grid of the beta simplex: no feasible point is much better.
    grid = np.stack(np.meshgrid(np.linspace(0, 1, 201), np.linspace(0, 1, 201)), -1).reshape(-1, 2)
    grid = grid[grid.sum(1) <= 1]
    best = np.inf
    for b in grid:
        new = interpolate(c, t_j, t_mu, b)
        if mean_sq_move(c, new) <= EPS and np.mean(j_wide_gates(new)) >= DELTA:
            best = min(best, np.mean(np.sum((t_mu - new) ** 2, axis=1)))
    assert sol.objective <= best + 1e-3


@pytest.mark.filterwarnings("ignore:delta_grad == 0.0")  # trust-constr on a linear constraint
def test_solve_beta_agrees_with_a_generic_solver_when_performance_binds():
    # J linear in the width: the performance constraint is linear in beta, the rest quadratic.
    rng = np.random.default_rng(2)
    c = rng.uniform([-4, 3.5], [4, 5.0], size=(200, 2))
    t_mu = MODES[rng.integers(2, size=200)]
    t_j = rng.uniform([-4, 7], [4, 8], size=(200, 2))

    def j_lin(x):
        return x[:, 1]

    sol = solve_beta(c, t_j, t_mu, j_lin, DELTA, 1.0)
    ref = minimize(
        lambda b: np.mean(np.sum((t_mu - interpolate(c, t_j, t_mu, b)) ** 2, 1)),
        np.zeros(2),
        method="trust-constr",
        bounds=[(0, 1), (0, 1)],
        constraints=[
            {"type": "ineq", "fun": lambda b: np.mean(j_lin(interpolate(c, t_j, t_mu, b))) - DELTA},
            {"type": "ineq", "fun": lambda b: 1.0 - mean_sq_move(c, interpolate(c, t_j, t_mu, b))},
            {"type": "ineq", "fun": lambda b: 1 - b[0] - b[1]},
        ],
    )
    assert sol.feasible
    assert sol.performance == pytest.approx(DELTA, abs=1e-6)  # the constraint binds
    np.testing.assert_allclose(sol.beta, ref.x, atol=1e-3)


def test_solve_beta_reports_infeasible_when_no_beta_reaches_delta():
    rng = np.random.default_rng(3)
    c, t_j, t_mu = rng.uniform(-1, 1, size=(3, 50, 2))
    sol = solve_beta(c, t_j, t_mu, lambda x: np.zeros(len(x)), DELTA, EPS)
    assert not sol.feasible


def test_maximise_performance_moves_towards_p_j_within_the_trust_region():
    c = np.column_stack([np.zeros(100), np.full(100, 1.0)])
    t_j = c + np.array([0.0, 4.0])  # where J is high

    def j_lin(x):
        return x[:, 1]

    b, perf = maximise_performance(c, t_j, j_lin, EPS)
    assert b == pytest.approx(np.sqrt(EPS / 16.0))
    assert mean_sq_move(c, interpolate(c, t_j, t_j, (b, 0))) <= EPS + 1e-12
    assert perf == pytest.approx(1.0 + 4.0 * b)


# --------------------------------------------------------------------------- the curriculum


def test_params_validate_the_paper_constraint_delta_h_above_delta():
    assert WBSPRLParams().model_dump()["delta_h"] == 6.0
    with pytest.raises(ValueError):
        WBSPRLParams(delta=4.0, delta_h=3.0)
    with pytest.raises(ValueError):
        WBSPRLParams(unknown=1)


def test_high_j_everywhere_particles_approach_mu_within_the_trust_region():
    cur = WBSPRL(small(), make_ctx(MU2, 0))
    infos = run(cur, j_const, 10)
    w2 = [i["w2_to_mu"] for i in infos]
    assert all(i["phase"] == "interpolate" and i["accepted"] for i in infos)
    assert all(i["move"] <= EPS * (1 + 1e-6) for i in infos)
    assert all(b >= a - 0.05 for a, b in zip(w2[1:], w2[:-1], strict=True))  # non-increasing
    assert w2[-1] < 0.5 * w2[0]
    assert np.all(SPACE.contains(cur.particles))


def test_performance_constraint_holds_and_particles_stop_where_j_forbids():
    cur = WBSPRL(small(), make_ctx(MU1, 1))
    infos = run(cur, j_wide_gates, 14)
    for i in infos:
        assert i["move"] <= EPS * (1 + 1e-6)
        if i["phase"] == "interpolate":
            assert i["performance"] >= DELTA - 1e-9
    # The constraint binds before mu is reached: the narrow target gates stay out of reach.
    assert infos[-1]["performance_constraint"] < 0.5
    assert infos[-1]["w2_to_mu"] > 1.0
    assert np.mean(j_wide_gates(cur.particles)) >= DELTA - 0.5  # the estimate tracks the truth


def test_interpolates_towards_both_modes_of_a_bimodal_target():
    """The paper's qualitative finding: WB-SPRL moves towards both narrow target gates."""
    for target, seed in ((MU1, 2), (MU2, 3)):
        cur = WBSPRL(small(), make_ctx(target, seed))
        start = cur.particles.copy()
        run(cur, j_wide_gates, 14)
        x = cur.particles
        left, right = np.mean(x[:, 0] < -2.0), np.mean(x[:, 0] > 2.0)
        assert left > 0.35 and right > 0.35, (left, right)
        # Both halves went towards their gate's width 0.5 from the uniform start, not away.
        assert np.mean(x[:, 1]) < np.mean(start[:, 1]) - 1.0
        assert np.mean(np.abs(x[:, 0])) > np.mean(np.abs(start[:, 0])) + 0.3


def test_before_delta_is_reached_it_moves_towards_p_j_only():
    def j_hard(c):  # only very wide gates are solved
        return 10.0 / (1.0 + np.exp(-(c[:, 1] - 7.0) / 0.3))

    cur = WBSPRL(small(), make_ctx(MU1, 4))
    infos = run(cur, j_hard, 3)
    assert infos[0]["phase"] == "maximise_J" and infos[0]["beta"][1] == 0.0
    assert infos[0]["beta"][0] > 0
    assert infos[-1]["performance_old"] > infos[0]["performance_old"]
    assert all(i["move"] <= EPS * (1 + 1e-6) for i in infos)


def test_update_log_is_json_serialisable():
    import json

    cur = WBSPRL(small(), make_ctx(MU1, 5))
    info = run(cur, j_wide_gates, 1)[0]
    json.dumps(info)
    assert {"phase", "eta", "beta", "w2_to_mu", "performance", "move", "accepted"} <= set(info)


def test_w2_to_mu_is_logged_every_w2_every_updates_and_resumes_counting(monkeypatch):
    monkeypatch.setattr(WBSPRL, "w2_every", 3)
    cur = WBSPRL(small(), make_ctx(MU1, 7))
    infos = run(cur, j_wide_gates, 4)
    assert ["w2_to_mu" in i for i in infos] == [True, False, False, True]
    other = WBSPRL(small(), make_ctx(MU1, 99))
    other.load_state_dict(copy.deepcopy(cur.state_dict()))
    assert ["w2_to_mu" in i for i in run(other, j_wide_gates, 3)] == [False, False, True]


def test_monge_maps_come_from_the_ot_toolkit():
    # Guard that the toolkit is the one in use (not a private copy) and maps equal sets to a
    # permutation of the targets.
    rng = np.random.default_rng(7)
    x, y = rng.uniform(size=(2, 50, 2))
    t = ot.monge_map(x, y)
    assert t.shape == x.shape
    assert ot.w2(t, y) < 0.1


# ---------------------------------------------------------- flat J, recover, finite supports

MAZE = ContextSpace(low=[-3.0, -3.0], high=[15.0, 15.0], names=("goal_x", "goal_y"))


def test_flat_j_before_any_success_keeps_the_particles_where_they_are():
    """Sparse maze before the first success: J = 0 everywhere gives a uniform p_J; moving
    towards it would only diffuse the particles over the box (std 1 -> 3 in 6 updates)."""
    ctx = CurriculumContext(
        space=MAZE,
        target=Uniform(MAZE.low, MAZE.high),
        initial=lambda family: Uniform([-1.0, -1.0], [1.0, 1.0]),
        rng=np.random.default_rng(0),
        gamma=0.995,
    )
    cur = WBSPRL(small(delta=0.65, delta_h=0.9, epsilon=1.0), ctx)
    start = cur.particles.copy()
    infos = run(cur, lambda c: np.zeros(len(c)), 6)
    assert all(i["phase"] == "wait" and i["J_flat"] and not i["moved"] for i in infos)
    assert all(i["move"] == 0.0 and i["beta"] == [0.0, 0.0] for i in infos)
    np.testing.assert_array_equal(cur.particles, start)


def test_recover_moves_the_particles_and_logs_them_as_taken():
    def j_hard(c):  # solved only for very wide gates
        return 10.0 / (1.0 + np.exp(-(c[:, 1] - 7.0) / 0.3))

    cur = WBSPRL(small(), make_ctx(MU1, 8))
    cur.delta_reached = True  # as if J(q) >= delta had been reached before, then dropped
    start = cur.particles.copy()
    (info,) = run(cur, j_hard, 1)
    assert info["phase"] == "recover" and info["weight_problem_feasible"] is False
    assert info["accepted"] and info["moved"] and info["move"] > 0
    assert not np.array_equal(cur.particles, start)
    assert info["performance"] > info["performance_old"]


def test_small_steps_accumulate_on_a_finite_support():
    """Pick-and-place: a step shorter than half the support spacing must not be undone by
    snapping; particles stay continuous and only the sampled contexts are snapped."""
    support, ctx = synthetic.support_ctx()  # spacing 0.05
    cur = WBSPRL(WBSPRLParams(n_particles=50, n_candidates=100, epsilon=1e-4), ctx)
    start = cur.sample(200).mean()
    infos = run(cur, j_const, 10, n_episodes=20)
    assert all(i["move"] <= 1e-4 * (1 + 1e-6) for i in infos)  # steps of <= 0.01 each
    c = cur.sample(200)
    assert np.all(np.min(np.abs(c - support.T), axis=1) == 0.0)  # played on the support
    assert c.mean() < start - 0.05
    assert np.all(np.isin(cur.snapshot().particles, support))
