"""CURROT: per-particle constrained OT steps and the success buffer, on synthetic J(c) (no RL)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import synthetic
from scipy.optimize import minimize
from sprl_curricula.currot import (
    CURROT,
    CURROTParams,
    budget_steps,
    feasible_extent,
    update_success_buffer,
)
from synthetic import DELTA, EPS, MU1, MU2, SPACE, episodes, j_const, make_ctx, run

j_wide_gates = synthetic.wide_gates(3.0)
pytestmark = pytest.mark.usefixtures("w2_every_update")


def small(**kw) -> CURROTParams:
    return CURROTParams(n_particles=200, **kw)


# --------------------------------------------------------------------------- pure functions


def test_feasible_extent_stops_where_j_drops_below_delta():
    def j_left(x):  # solved left of x = 1
        return np.where(x[:, 0] < 1.0, 10.0, 0.0)

    c = np.array([[0.0, 0.0], [0.0, 0.0], [2.0, 0.0], [-3.0, 0.0]])
    d = np.array([[2.0, 0.0], [-1.0, 0.0], [-1.0, 0.0], [6.0, 0.0]])
    t = feasible_extent(c, d, j_left, DELTA, n_grid=10, n_bisect=8)
    assert t[0] == pytest.approx(0.5, abs=0.1 / 2**8)  # crosses x = 1 half-way
    assert t[1] == 1.0  # never leaves the solved region
    assert t[2] == 0.0  # starts unsolved
    assert t[3] == pytest.approx(4.0 / 6.0, abs=0.1 / 2**8)
    assert np.all(j_left(c + t[:, None] * d)[:2] >= DELTA)


def test_feasible_extent_never_jumps_over_an_unsolved_gap():
    def j_gap(x):  # unsolved band 1 < x < 2, solved beyond
        return np.where((x[:, 0] > 1.0) & (x[:, 0] < 2.0), 0.0, 10.0)

    t = feasible_extent(np.zeros((1, 2)), np.array([[3.0, 0.0]]), j_gap, DELTA)
    assert t[0] <= 1.0 / 3.0 + 1e-9


def test_budget_steps_solve_the_separable_problem_exactly():
    rng = np.random.default_rng(0)
    t_max = rng.uniform(0.2, 1.0, 6)
    sq = rng.uniform(0.5, 4.0, 6)
    eps = 0.3
    t, s = budget_steps(t_max, sq, eps)
    assert np.mean(t**2 * sq) == pytest.approx(eps, rel=1e-6)
    assert np.all(t <= t_max + 1e-12)
    ref = minimize(
        lambda x: np.sum((1 - x) ** 2 * sq),
        np.zeros(6),
        method="SLSQP",
        bounds=list(zip(np.zeros(6), t_max, strict=True)),
        constraints=[{"type": "ineq", "fun": lambda x: eps - np.mean(x**2 * sq)}],
        options={"ftol": 1e-12},
    )
    np.testing.assert_allclose(t, ref.x, atol=1e-4)
    # A loose trust region: every particle goes as far as J allows.
    t, s = budget_steps(t_max, sq, 100.0)
    np.testing.assert_array_equal(t, t_max)
    assert s == 1.0


def test_success_buffer_keeps_the_most_recent_successes():
    buf = np.zeros((0, 2))
    c = np.arange(20.0).reshape(10, 2)
    v = np.array([5, 0, 5, 5, 0, 5, 5, 5, 0, 5], dtype=float)
    buf = update_success_buffer(buf, c, v, DELTA, size=4)
    np.testing.assert_array_equal(buf, c[[5, 6, 7, 9]])


# --------------------------------------------------------------------------- the curriculum


def test_high_j_everywhere_particles_approach_mu_within_the_trust_region():
    cur = CURROT(small(), make_ctx(MU2, 0))
    infos = run(cur, j_const, 10)
    w2 = [i["w2_to_mu"] for i in infos]
    assert all(i["target_move"] <= EPS * (1 + 1e-9) for i in infos)
    assert all(i["w2_to_mu"] < i["w2_to_mu_before"] for i in infos)
    assert w2[-1] < 0.5 * w2[0]
    assert np.all(SPACE.contains(cur.particles))


def test_moves_towards_the_target_while_keeping_j_above_delta_per_particle():
    cur = CURROT(small(), make_ctx(MU1, 1))
    start = cur.particles.copy()
    infos = run(cur, j_wide_gates, 12)
    for i in infos:
        assert i["target_move"] <= EPS * (1 + 1e-9)
        if i["n_active"]:
            assert i["min_performance_active"] >= DELTA
    # Towards the narrow gates, but only as far as J allows: widths stay at the J edge.
    # The particles end on the estimated J = delta edge; the kernel estimate smooths J, so
    # the true J there is delta up to the estimator's bias.
    assert np.mean(cur.particles[:, 1]) < np.mean(start[:, 1]) - 1.0
    assert np.mean(j_wide_gates(cur.particles) >= DELTA - 1.0) > 0.9
    assert infos[-1]["w2_to_mu"] < infos[0]["w2_to_mu_before"]
    assert infos[-1]["w2_to_mu"] > 2.0  # the target gates (width 0.5) stay out of reach
    # Both target gates are approached.
    x = cur.particles[:, 0]
    assert np.mean(x < -2.0) > 0.3 and np.mean(x > 2.0) > 0.3


def test_particles_below_delta_are_repaired_towards_successful_contexts():
    cur = CURROT(small(), make_ctx(MU1, 2))
    run(cur, j_wide_gates, 2)  # fills estimator and success buffer
    assert len(cur.buffer) and np.all(j_wide_gates(cur.buffer) >= DELTA)
    cur.particles[:50, 1] = 0.6  # unsolvable contexts
    info = cur.update(episodes(np.zeros((0, 2)), j_wide_gates))
    assert info["n_repaired"] >= 50
    assert np.mean(j_wide_gates(cur.particles[:50]) >= DELTA) > 0.9


def test_without_successes_the_particles_stay_put():
    cur = CURROT(small(), make_ctx(MU1, 3))
    start = cur.particles.copy()
    infos = run(cur, lambda c: np.zeros(len(c)), 2)
    assert all(i["phase"] == "wait" and i["n_repaired"] == 0 for i in infos)
    np.testing.assert_array_equal(cur.particles, start)


def test_update_log_is_json_serialisable():
    cur = CURROT(small(), make_ctx(MU1, 4))
    info = run(cur, j_wide_gates, 1)[0]
    json.dumps(info)
    assert {"phase", "w2_to_mu", "performance", "target_move", "n_repaired"} <= set(info)


def test_small_steps_accumulate_on_a_finite_support():
    """Pick-and-place: per-update steps shorter than half the support spacing must not be
    undone by snapping; particles stay continuous and only the sampled contexts are snapped."""
    support, ctx = synthetic.support_ctx()  # spacing 0.05
    cur = CURROT(CURROTParams(n_particles=50, epsilon=1e-4), ctx)
    start = cur.sample(200).mean()
    infos = run(cur, j_const, 10, n_episodes=20)
    assert all(i["target_move"] <= 1e-4 * (1 + 1e-9) for i in infos)  # steps of <= 0.01 each
    c = cur.sample(200)
    assert np.all(np.min(np.abs(c - support.T), axis=1) == 0.0)  # played on the support
    assert c.mean() < start - 0.05
    assert np.all(np.isin(cur.snapshot().particles, support))


def test_particle_params_base_keeps_each_tables_field_order():
    # ParticleParams declares n_particles / estimator for the type checker only: as pydantic
    # fields they would lead every dumped config.yaml instead of sitting where each table has them.
    from sprl_curricula.particles import ParticleParams
    from sprl_curricula.wb_sprl import WBSPRLParams

    assert issubclass(CURROTParams, ParticleParams) and issubclass(WBSPRLParams, ParticleParams)
    assert ParticleParams.model_fields == {}
    assert list(CURROTParams.model_fields) == [
        "delta", "epsilon", "n_particles", "buffer_size", "n_line_search",
        "blur", "scaling", "ot_backend", "estimator",
    ]  # fmt: skip
    assert list(WBSPRLParams.model_fields) == [
        "delta", "delta_h", "epsilon", "n_particles", "n_candidates",
        "blur", "scaling", "ot_backend", "estimator",
    ]  # fmt: skip
