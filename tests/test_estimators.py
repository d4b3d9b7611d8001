"""J(pi, c) estimators: kernel regression, sliding window, critic, auto selection, state."""

from __future__ import annotations

import numpy as np
import pytest

from sprlcli.api import CurriculumContext, EpisodeBatch
from sprlcli.contexts import ContextSpace, Uniform
from sprlcli.errors import ConfigError
from sprlcli.estimators import (
    CriticEstimator,
    EstimatorParams,
    KernelEstimator,
    WindowEstimator,
    build_estimator,
    nadaraya_watson,
)

BOX = ContextSpace(low=np.array([-4.0, 0.5]), high=np.array([4.0, 8.0]), names=("pos", "width"))
SUPPORT = ContextSpace(
    low=np.array([0.0]),
    high=np.array([1.0]),
    names=("t",),
    support=np.linspace(0, 1, 5)[:, None],
)


def make_batch(contexts: np.ndarray, values: np.ndarray) -> EpisodeBatch:
    n = len(values)
    return EpisodeBatch(
        contexts=np.asarray(contexts, dtype=float),
        discounted_returns=np.asarray(values, dtype=float),
        returns=2.0 * np.asarray(values, dtype=float),
        successes=np.asarray(values) > 0.5,
        lengths=np.full(n, 10),
    )


def make_ctx(space: ContextSpace, **kw) -> CurriculumContext:
    return CurriculumContext(
        space=space,
        target=Uniform(space.low, space.high),
        initial=lambda family: Uniform(space.low, space.high),
        rng=np.random.default_rng(0),
        gamma=0.95,
        **kw,
    )


def test_kernel_regression_recovers_a_smooth_function():
    rng = np.random.default_rng(1)
    c = BOX.uniform(500, rng)
    j = lambda x: np.sin(x[:, 0]) + 0.2 * x[:, 1]  # noqa: E731
    est = KernelEstimator(EstimatorParams(bandwidth=0.5), BOX)
    est.observe(make_batch(c, j(c) + 0.05 * rng.standard_normal(500)))
    q = rng.uniform([-3, 1.5], [3, 7], size=(200, 2))
    err = np.abs(est.predict(q) - j(q))
    assert np.mean(err) < 0.15


def test_kernel_falls_back_to_lowest_value_far_from_data_and_zero_without_data():
    est = KernelEstimator(EstimatorParams(bandwidth=0.3), BOX)
    assert np.allclose(est.predict(np.array([[0.0, 1.0], [3.0, 7.0]])), 0.0)
    est.observe(make_batch(np.array([[-3.0, 1.0], [-3.0, 1.2], [-2.9, 1.0]]), np.array([5, 6, 7])))
    far = est.predict(np.array([[3.5, 7.5]]))
    assert far == pytest.approx(5.0)
    near = est.predict(np.array([[-3.0, 1.1]]))
    assert 5.5 < near[0] < 6.5


def test_kernel_keeps_only_recent_history_and_uses_the_chosen_value():
    est = KernelEstimator(EstimatorParams(history=3, value="return", bandwidth=1.0), BOX)
    est.observe(make_batch(np.zeros((2, 2)), np.array([1.0, 1.0])))
    est.observe(make_batch(np.zeros((3, 2)), np.array([3.0, 3.0, 3.0])))
    assert len(est.values) == 3
    assert est.predict(np.zeros((1, 2)))[0] == pytest.approx(6.0)  # returns = 2 * value


def test_default_bandwidth_is_a_tenth_of_the_box():
    est = KernelEstimator(EstimatorParams(), BOX)
    assert np.allclose(est.bandwidth, [0.8, 0.75])


def test_nadaraya_watson_is_stable_at_huge_distances():
    out = nadaraya_watson(np.array([[1e6, 1e6]]), np.zeros((2, 2)), np.array([1.0, 3.0]), 0.1, -1.0)
    assert np.isfinite(out).all() and out[0] == pytest.approx(-1.0)


def _nadaraya_watson_logsumexp(query, contexts, values, h, fallback, prior):
    """The original formulation (prior as an appended column, scipy's logsumexp)."""
    from scipy.spatial.distance import cdist
    from scipy.special import logsumexp

    logk = -0.5 * cdist(query / h, contexts / h, "sqeuclidean")
    logk = np.concatenate([logk, np.full((len(query), 1), prior)], axis=1)
    w = np.exp(logk - logsumexp(logk, axis=1, keepdims=True))
    return w @ np.append(values, fallback)


@pytest.mark.parametrize("scale", [0.05, 1.0, 30.0])
def test_nadaraya_watson_equals_the_logsumexp_formulation(scale):
    """The fast form changes round-off only: near data, far from it, and in between."""
    rng = np.random.default_rng(0)
    contexts = rng.uniform(-4, 4, size=(300, 2))
    values = rng.normal(5.0, 2.0, size=300)
    query = scale * rng.normal(size=(200, 2))
    h = np.array([0.8, 0.75])
    got = nadaraya_watson(query, contexts, values, h, -1.0)
    want = _nadaraya_watson_logsumexp(query, contexts, values, h, -1.0, -4.5)
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)


def test_window_snaps_to_support_keeps_last_values_and_defaults_unseen():
    est = WindowEstimator(EstimatorParams(window=3, value="success"), SUPPORT)
    assert np.allclose(est.predict(SUPPORT.support), 0.0)
    # 0.02 snaps to 0.0, 0.74 to 0.75; four successes then one failure at t=0 -> last three 1,1,0
    est.observe(make_batch(np.array([[0.02]] * 4 + [[0.0]]), np.array([1, 1, 1, 1, 0])))
    est.observe(make_batch(np.array([[0.74], [0.76]]), np.array([1.0, 1.0])))
    pred = est.predict(np.array([[0.0], [0.75], [0.5], [1.0]]))
    assert pred == pytest.approx([2 / 3, 1.0, 2 / 3, 2 / 3])


def test_window_requires_a_finite_support():
    with pytest.raises(ConfigError, match="finite support"):
        WindowEstimator(EstimatorParams(kind="window"), BOX)


def test_auto_selects_window_on_finite_support_and_kernel_otherwise():
    assert isinstance(build_estimator(EstimatorParams(), make_ctx(SUPPORT)), WindowEstimator)
    assert isinstance(build_estimator(EstimatorParams(), make_ctx(BOX)), KernelEstimator)


def test_critic_evaluates_value_of_initial_observations():
    ctx = make_ctx(
        BOX,
        initial_obs_fn=lambda c, rng: np.concatenate([np.zeros((len(c), 1)), c], axis=1),
        value_fn=lambda obs: obs[:, 1] * obs[:, 2],
    )
    est = build_estimator(EstimatorParams(kind="critic"), ctx)
    assert isinstance(est, CriticEstimator)
    assert est.predict(np.array([[2.0, 3.0], [-1.0, 1.0]])) == pytest.approx([6.0, -1.0])


def test_critic_without_a_critic_is_a_clear_error():
    with pytest.raises(ConfigError, match="critic"):
        build_estimator(EstimatorParams(kind="critic"), make_ctx(BOX))

    def no_critic(obs):
        raise NotImplementedError("PPO has no critic V(s)")

    ctx = make_ctx(BOX, initial_obs_fn=lambda c, rng: c, value_fn=no_critic)
    with pytest.raises(ConfigError, match="critic"):
        build_estimator(EstimatorParams(kind="critic"), ctx).predict(np.zeros((1, 2)))


@pytest.mark.parametrize("space", [BOX, SUPPORT])
def test_state_round_trip(space):
    rng = np.random.default_rng(3)
    a = build_estimator(EstimatorParams(window=4), make_ctx(space))
    a.observe(make_batch(space.uniform(30, rng), rng.random(30)))
    b = build_estimator(EstimatorParams(window=4), make_ctx(space))
    b.load_state_dict(a.state_dict())
    q = space.uniform(20, rng)
    assert np.array_equal(a.predict(q), b.predict(q))
    batch = make_batch(space.uniform(7, rng), rng.random(7))
    a.observe(batch)
    b.observe(batch)
    assert np.array_equal(a.predict(q), b.predict(q))
