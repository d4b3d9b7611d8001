"""The point-mass gate dynamics, pinned (REFERENCE section 3)."""

from __future__ import annotations

import numpy as np
from gymnasium.utils.env_checker import check_env
from sprl_envs.point_mass import (
    HORIZON,
    N_SUBSTEPS,
    START,
    PointMassBatch,
    PointMassEnv,
    PointMassPlugin,
    reward_and_success,
    substeps,
)

ZERO_NOISE = np.zeros((N_SUBSTEPS, 1, 2))


def test_env_checker_passes():
    check_env(PointMassEnv(), skip_render_check=True)


def test_crash_at_closed_gate():
    env = PointMassEnv()
    env.reset(seed=0, options={"context": np.array([3.0, 0.5])})  # gate far right, narrow
    for _ in range(HORIZON):
        obs, _, terminated, truncated, _ = env.step_with_noise(np.array([0.0, -10.0]), ZERO_NOISE)
        if terminated:
            break
    assert terminated and not truncated
    x, xdot, y, ydot = obs[:4]
    assert y == 0.0 and xdot == 0.0 and ydot == 0.0
    assert abs(x) < 1e-6  # it fell straight down at x = 0 and stopped on the wall


def test_passage_through_open_gate():
    env = PointMassEnv()
    env.reset(seed=0, options={"context": np.array([0.0, 2.0])})  # gate centred below the start
    crashed = False
    ys = []
    for _ in range(40):
        obs, _, terminated, _, _ = env.step_with_noise(np.array([0.0, -10.0]), ZERO_NOISE)
        crashed |= terminated
        ys.append(obs[2])
    assert not crashed
    assert min(ys) < -1.0  # went through the wall


def test_euler_substeps_and_noise_scale():
    state = START[None].copy()
    new, crashed = substeps(
        state, np.array([[10.0, 0.0]]), np.array([[0.0, 8.0]]), np.zeros((10, 1, 2))
    )
    # velocity after 10 substeps: 10 * 0.01 * 1.5 * 10; position lags one substep (explicit Euler)
    assert np.isclose(new[0, 1], 1.5)
    assert np.isclose(new[0, 0], 0.01 * sum(0.15 * k for k in range(10)))
    assert not crashed[0]
    # noise enters the acceleration with std 0.05
    noisy, _ = substeps(state, np.zeros((1, 2)), np.array([[0.0, 8.0]]), np.ones((10, 1, 2)))
    assert np.isclose(noisy[0, 1], 10 * 0.01 * 0.05)


def test_actions_clipped_and_positions_clipped():
    state = np.array([[3.99, 0.0, 3.99, 0.0]])
    new, _ = substeps(state, np.array([[1e6, 1e6]]), np.array([[0.0, 8.0]]), np.zeros((10, 1, 2)))
    assert np.isclose(new[0, 1], 1.5)  # 1e6 clipped to 10
    assert new[0, 0] <= 4.0 and new[0, 2] <= 4.0


def test_reward_at_known_states():
    goal = np.array([[0.0, 0.0, -3.0, 0.0]])
    r, s = reward_and_success(goal)
    assert np.isclose(r[0], 1.0) and s[0]
    far = np.array([[0.0, 0.0, 3.0, 0.0]])  # the start: distance 6
    r, s = reward_and_success(far)
    assert np.isclose(r[0], np.exp(-0.6 * 6.0)) and not s[0]


def test_horizon_truncates():
    env = PointMassEnv()
    env.reset(seed=1, options={"context": np.array([0.0, 8.0])})
    for t in range(HORIZON):
        _, _, term, trunc, _ = env.step(np.zeros(2))
        assert not term
        assert trunc == (t == HORIZON - 1)


def test_batch_equals_single_env_for_same_actions_and_noise():
    rng = np.random.default_rng(0)
    n = 5
    contexts = np.column_stack([rng.uniform(-4, 4, n), rng.uniform(0.5, 8, n)])
    batch = PointMassBatch(n, seed=0)
    batch.reset(np.arange(n), contexts)
    singles = [PointMassEnv() for _ in range(n)]
    for env, c in zip(singles, contexts, strict=True):
        env.reset(seed=0, options={"context": c})
    for _ in range(60):
        actions = rng.uniform(-10, 10, (n, 2))
        noise = rng.standard_normal((N_SUBSTEPS, n, 2))
        obs_b, rew_b, term_b, trunc_b, succ_b = batch.step_with_noise(actions, noise)
        for i, env in enumerate(singles):
            if env._t > 0 and (env._state[2] == 0 and env._state[1] == 0 and env._state[3] == 0):
                continue  # crashed earlier; the batch keeps stepping it, the loop would reset
            o, r, te, tr, info = env.step_with_noise(actions[i], noise[:, i : i + 1])
            np.testing.assert_allclose(obs_b[i], o, rtol=1e-6)
            assert np.isclose(rew_b[i], r) and term_b[i] == te and succ_b[i] == info["is_success"]


def test_targets_and_initial_distributions():
    plugin = PointMassPlugin(PointMassPlugin.Params())
    rng = np.random.default_rng(0)
    mu1 = plugin.targets()["mu1"].sample(1000, rng)
    assert np.all(np.abs(np.abs(mu1[:, 0]) - 3.0) < 0.1) and np.all(np.abs(mu1[:, 1] - 0.5) < 0.1)
    assert 400 < np.sum(mu1[:, 0] > 0) < 600
    mu2 = plugin.targets()["mu2"].sample(100, rng)
    assert set(map(tuple, mu2)) == {(-3.0, 0.5), (3.0, 0.5)}
    g = plugin.initial_distribution("gaussian").sample(2000, rng)
    assert plugin.context_space.contains(g).all()
    assert np.allclose(g.mean(0), [0.0, 4.25], atol=0.2)
    obs0 = plugin.initial_observations(np.array([[1.0, 2.0]]), rng)
    np.testing.assert_allclose(obs0, [[0, 0, 3, 0, 1, 2]])
