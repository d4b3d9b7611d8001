"""Correctness of the OT toolkit (sprlcli.ot) against closed forms and exact assignments."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.optimize import linear_sum_assignment
from scipy.spatial.distance import cdist

from sprlcli import ot as sot

BOTH = ["exact", "sinkhorn"]


@pytest.fixture(autouse=True)
def _one_torch_thread():
    # The CPUs are shared: two intra-op threads on a loaded machine run ~10x slower than one.
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def _quantile_average(sets: list[np.ndarray], w: np.ndarray, n: int) -> np.ndarray:
    q = (np.arange(n) + 0.5) / n
    return sum(
        wk * np.quantile(s[:, 0], q, method="inverted_cdf") for wk, s in zip(w, sets, strict=True)
    )


def _assignment_w2sq(x: np.ndarray, y: np.ndarray) -> float:
    cost = cdist(x, y, "sqeuclidean")
    i, j = linear_sum_assignment(cost)
    return float(cost[i, j].mean())


@pytest.mark.parametrize("backend", BOTH)
def test_1d_barycenter_is_the_quantile_average(backend):
    rng = np.random.default_rng(0)
    n = 2000 if backend == "exact" else 500
    a = rng.normal(0.0, 1.0, size=(n, 1))
    b = rng.normal(4.0, 0.5, size=(n, 1))
    c = rng.uniform(-2.0, 1.0, size=(n, 1))
    w = np.array([0.2, 0.5, 0.3])
    res = sot.barycenter([a, b, c], w, backend=backend)
    truth = _quantile_average([a, b, c], w, n)
    spread = truth.max() - truth.min()
    err = np.abs(np.sort(res.particles[:, 0]) - truth)
    assert res.backend.startswith(backend)
    assert res.converged
    if backend == "exact":
        assert err.max() < 1e-3 * spread
    else:
        assert err.mean() < 0.01 * spread  # the entropic blur smooths the tails a little
        assert err.max() < 0.05 * spread


@pytest.mark.slow
def test_1d_sinkhorn_barycenter_at_2000_particles():
    rng = np.random.default_rng(1)
    a = rng.normal(0.0, 1.0, size=(2000, 1))
    b = rng.normal(3.0, 2.0, size=(2000, 1))
    w = np.array([0.3, 0.7])
    res = sot.barycenter([a, b], w, backend="sinkhorn")
    truth = _quantile_average([a, b], w, 2000)
    spread = truth.max() - truth.min()
    assert np.abs(np.sort(res.particles[:, 0]) - truth).mean() < 0.01 * spread


@pytest.mark.parametrize("backend", BOTH)
def test_gaussians_with_commuting_covariances_match_the_closed_form(backend):
    rng = np.random.default_rng(2)
    n = 600 if backend == "exact" else 300
    means = np.array([[0.0, 0.0], [3.0, -1.0], [-2.0, 2.0]])
    stds = np.array([[1.0, 0.5], [0.5, 2.0], [1.5, 1.0]])
    w = np.array([0.5, 0.3, 0.2])
    sets = [m + s * rng.standard_normal((n, 2)) for m, s in zip(means, stds, strict=True)]
    res = sot.barycenter(sets, w, backend=backend)
    # Compare against each sample's own moments: the closed form applied to what was drawn.
    m_true = sum(wk * s.mean(axis=0) for wk, s in zip(w, sets, strict=True))
    s_true = sum(wk * s.std(axis=0) for wk, s in zip(w, sets, strict=True))
    # GeomLoss anneals eps with one Sinkhorn step per scale, so its plan's target marginal
    # (hence the mean) is only approximately met; the network simplex meets it exactly.
    np.testing.assert_allclose(
        res.particles.mean(axis=0), m_true, atol=1e-6 if backend == "exact" else 0.02
    )
    np.testing.assert_allclose(res.particles.std(axis=0), s_true, rtol=0.03)
    # ... and against the population closed form, within sampling error.
    np.testing.assert_allclose(res.particles.mean(axis=0), w @ means, atol=0.15)
    np.testing.assert_allclose(res.particles.std(axis=0), w @ stds, rtol=0.08)


def test_shared_noise_gaussians_give_the_exact_closed_form():
    # X_k = m_k + s_k z with one z: the affine monotone maps are optimal, so the exact
    # barycenter is m + s z particle for particle.
    rng = np.random.default_rng(3)
    z = rng.standard_normal((400, 2))
    means = np.array([[1.0, 2.0], [-1.0, 0.0]])
    stds = np.array([[0.5, 2.0], [1.5, 1.0]])
    w = np.array([0.25, 0.75])
    res = sot.barycenter([m + s * z for m, s in zip(means, stds, strict=True)], w, backend="exact")
    np.testing.assert_allclose(res.particles, w @ means + (w @ stds) * z, atol=1e-9)


@pytest.mark.parametrize("backend", BOTH)
def test_weights_one_zero_give_back_the_first_set(backend):
    rng = np.random.default_rng(4)
    a, b = rng.normal(size=(200, 2)), rng.normal(size=(150, 2)) + 5
    res = sot.barycenter([a, b], [1.0, 0.0], backend=backend)
    np.testing.assert_array_equal(res.particles, a)
    res = sot.barycenter([a, b], [0.0, 1.0], backend=backend)
    np.testing.assert_array_equal(res.particles, b)


@pytest.mark.parametrize("backend", BOTH)
def test_barycenter_of_identical_sets_is_that_set(backend):
    rng = np.random.default_rng(5)
    a = rng.normal(size=(250, 2)) * [1.0, 0.3]
    res = sot.barycenter([a, a, a], [0.2, 0.3, 0.5], backend=backend)
    if backend == "exact":
        np.testing.assert_allclose(res.particles, a, atol=1e-12)
    else:
        # Entropic maps of a set onto itself shrink by about blur^2 / spread^2 locally.
        assert np.sqrt(np.mean(np.sum((res.particles - a) ** 2, axis=1))) < 0.05
        np.testing.assert_allclose(res.particles.mean(axis=0), a.mean(axis=0), atol=1e-4)


def test_w2_agrees_with_the_exact_assignment():
    rng = np.random.default_rng(6)
    x = rng.normal(size=(400, 2))
    y = rng.normal(size=(400, 2)) * [1.0, 2.0] + 1.0
    exact = _assignment_w2sq(x, y)
    assert sot.w2(x, y, backend="exact") ** 2 == pytest.approx(exact, rel=1e-9)
    for blur in (0.01, 0.05):
        # Debiased Sinkhorn deviates from W2^2 by O(blur^2) per unit mass (smooth measures)
        # plus the discreteness of the samples; 1% of W2^2 is far above both here.
        sink = sot.w2(x, y, backend="sinkhorn", blur=blur) ** 2
        assert abs(sink - exact) < 0.01 * exact + blur**2
    assert sot.w2(x, x, backend="exact") == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize("backend", BOTH)
def test_monge_map_of_a_translation_is_the_translation(backend):
    rng = np.random.default_rng(7)
    x = rng.normal(size=(300, 2))
    shift = np.array([2.0, -1.0])
    t = sot.monge_map(x, x + shift, backend=backend)
    assert t.shape == x.shape
    tol = 1e-12 if backend == "exact" else 2e-2
    np.testing.assert_allclose(t, x + shift, atol=tol)


@pytest.mark.parametrize("backend", BOTH)
def test_weighted_particles_equal_repeated_particles(backend):
    rng = np.random.default_rng(8)
    x = rng.normal(size=(60, 2))
    counts = rng.integers(1, 4, size=60)
    y = rng.normal(size=(200, 2)) + [1.0, 0.0]
    weighted = sot.transport(x, y, x_weights=counts / counts.sum(), backend=backend)
    repeated = sot.transport(np.repeat(x, counts, axis=0), y, backend=backend)
    # Each repeated copy of x_i gets (a share of) x_i's image; their average is T(x_i).
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    avg = np.add.reduceat(repeated.mapped, starts, axis=0) / counts[:, None]
    assert weighted.cost == pytest.approx(repeated.cost, rel=1e-6 if backend == "exact" else 1e-3)
    np.testing.assert_allclose(weighted.mapped, avg, atol=1e-8 if backend == "exact" else 5e-3)


def test_weighted_target_exact_matches_pot_barycentric_projection():
    import ot

    rng = np.random.default_rng(9)
    x, y = rng.normal(size=(80, 2)), rng.normal(size=(120, 2)) * 2
    a, b = rng.uniform(size=80), rng.uniform(size=120)
    a, b = a / a.sum(), b / b.sum()
    plan = ot.emd(a, b, cdist(x, y, "sqeuclidean"))
    res = sot.transport(x, y, x_weights=a, y_weights=b, backend="exact")
    np.testing.assert_allclose(res.mapped, plan @ y / a[:, None], atol=1e-9)
    sink = sot.transport(x, y, x_weights=a, y_weights=b, backend="sinkhorn")
    # The exact map moves the masses onto the target's mean; GeomLoss' annealed plan meets
    # the target marginal only approximately (80 uneven masses, blur << spacing).
    np.testing.assert_allclose(a @ res.mapped, b @ y, atol=1e-12)
    np.testing.assert_allclose(a @ sink.mapped, b @ y, atol=0.06)
    assert sink.cost == pytest.approx(res.cost, rel=0.02)


def test_weighted_barycenter_keeps_reference_masses_and_moves_them():
    rng = np.random.default_rng(10)
    x = rng.normal(size=(150, 1))
    xw = rng.uniform(0.5, 1.5, size=150)
    xw /= xw.sum()
    y = rng.normal(5.0, 1.0, size=(150, 1))
    res = sot.barycenter([x, y], [0.6, 0.4], set_weights=[xw, None], backend="exact")
    np.testing.assert_allclose(res.weights, xw)
    mean_x = xw @ x[:, 0]
    assert res.weights @ res.particles[:, 0] == pytest.approx(0.6 * mean_x + 0.4 * y.mean())


def test_mccann_interpolation_endpoints_and_midpoint():
    rng = np.random.default_rng(11)
    x, y = rng.normal(size=(500, 1)), rng.exponential(size=(500, 1)) + 2
    np.testing.assert_allclose(sot.mccann_interpolation(x, y, 0.0, backend="exact"), x)
    end = sot.mccann_interpolation(x, y, 1.0, backend="exact")
    np.testing.assert_allclose(np.sort(end[:, 0]), np.sort(y[:, 0]))
    mid = sot.mccann_interpolation(x, y, 0.5, backend="exact")
    np.testing.assert_allclose(np.sort(mid[:, 0]), 0.5 * (np.sort(x[:, 0]) + np.sort(y[:, 0])))
    # A point on the geodesic splits the distance: W2(x, mid) = W2(mid, y) = W2(x, y) / 2.
    d = sot.w2(x, y, backend="exact")
    assert sot.w2(x, mid, backend="exact") == pytest.approx(d / 2, rel=1e-9)
    with pytest.raises(ValueError):
        sot.mccann_interpolation(x, y, 1.5)


def test_interpolate_from_reference_is_wb_sprl_step():
    rng = np.random.default_rng(12)
    q = rng.normal(size=(200, 2))
    mu, pj = rng.normal(size=(200, 2)) + [4, 0], rng.normal(size=(200, 2)) + [0, 3]
    moved, maps = sot.interpolate_from_reference(q, [pj, mu], [0.2, 0.5], backend="exact")
    expected = 0.3 * q + 0.2 * maps[0].mapped + 0.5 * maps[1].mapped
    np.testing.assert_allclose(moved, expected)
    assert [m.backend for m in maps] == ["exact", "exact"]
    # An exact map pushes q onto its target, so the means mix with the same weights.
    mix = 0.3 * q.mean(0) + 0.2 * pj.mean(0) + 0.5 * mu.mean(0)
    np.testing.assert_allclose(moved.mean(axis=0), mix, atol=1e-9)
    with pytest.raises(ValueError):
        sot.interpolate_from_reference(q, [pj, mu], [0.7, 0.5])


def test_barycenter_with_chosen_size_is_deterministic_and_accurate():
    rng = np.random.default_rng(13)
    a, b = rng.normal(size=(300, 1)), rng.normal(6.0, 2.0, size=(400, 1))
    r1 = sot.barycenter([a, b], [0.5, 0.5], n=100, rng=np.random.default_rng(0), backend="exact")
    r2 = sot.barycenter([a, b], [0.5, 0.5], n=100, rng=np.random.default_rng(0), backend="exact")
    np.testing.assert_array_equal(r1.particles, r2.particles)
    assert r1.particles.shape == (100, 1) and r1.weights is None
    assert r1.particles.mean() == pytest.approx(0.5 * a.mean() + 0.5 * b.mean(), abs=1e-6)
    assert r1.particles.std() == pytest.approx(0.5 * a.std() + 0.5 * b.std(), rel=0.05)


def test_resolve_backend_auto_and_errors():
    assert sot.resolve_backend(500, 500, 2, "auto") == "exact"
    big = sot.resolve_backend(10_000, 10_000, 2, "auto")
    assert big.startswith("sinkhorn/")
    if sot.keops_available():
        assert big.split("@")[0] == "sinkhorn/multiscale"
        assert sot.resolve_backend(10_000, 10_000, 5, "sinkhorn").startswith("sinkhorn/online")
    assert sot.resolve_backend(100, 100, 2, "sinkhorn").startswith("sinkhorn/tensorized")
    with pytest.raises(ValueError):
        sot.resolve_backend(10, 10, 2, "greedy")
    with pytest.raises(ValueError):
        sot.barycenter([np.zeros((3, 1)), np.zeros((3, 2))], [0.5, 0.5])
    with pytest.raises(ValueError):
        sot.barycenter([np.zeros((3, 1)), np.ones((3, 1))], [0.5, 0.6])


def test_multiscale_cluster_scale_targets_particles_per_cell():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(10_000, 2))
    y = rng.uniform(-6.0, 6.0, size=(10_000, 2))  # the sparser set decides
    side = sot.multiscale_cluster_scale(x, y)
    target = np.sqrt(10_000) / sot.CELLS_PER_SQRT_N
    both = np.concatenate([x, y])
    lo = both.min(axis=0)

    def per_cell(s: float) -> float:
        cells = {len(np.unique(np.floor((p - lo) / s), axis=0)) for p in (x, y)}
        return 10_000 / max(cells)

    assert per_cell(side) <= target < per_cell(side * 2**0.25)
    # Denser data gets finer cells; translating it changes nothing.
    assert sot.multiscale_cluster_scale(0.5 * x, 0.5 * y) == pytest.approx(0.5 * side)
    assert sot.multiscale_cluster_scale(x + 100.0, y + 100.0) == pytest.approx(side)


@pytest.mark.skipif(not sot.keops_available(), reason="pykeops (the keops extra) not installed")
def test_multiscale_barycenter_matches_the_1d_answer(monkeypatch):
    """KeOps multiscale (what large sets use) at the cluster scale chosen here is accurate."""
    monkeypatch.setattr(sot, "MULTISCALE_MIN_PAIRS", 0)
    rng = np.random.default_rng(2)
    n = 4000
    a = np.column_stack([rng.normal(0.0, 1.0, n), rng.uniform(-1.0, 1.0, n)])
    b = np.column_stack([rng.exponential(1.0, n) + 3.0, rng.normal(2.0, 0.5, n)])
    w = np.array([0.3, 0.7])
    res = sot.barycenter([a, b], w, backend="sinkhorn")
    assert res.backend.split("@")[0] == "sinkhorn/multiscale"
    q = (np.arange(n) + 0.5) / n
    for j in range(2):
        truth = w[0] * np.quantile(a[:, j], q, method="inverted_cdf") + w[1] * np.quantile(
            b[:, j], q, method="inverted_cdf"
        )
        err = np.abs(np.sort(res.particles[:, j]) - truth).mean()
        assert err < 0.01 * (truth.max() - truth.min())


def test_multiscale_cluster_scale_stays_within_what_pykeops_can_label():
    atoms_x = np.repeat([[-3.0, 0.5], [3.0, 0.5]], 300, axis=0)
    atoms_y = np.repeat([[0.0, 4.0], [-2.0, 1.0], [2.0, 6.0]], 200, axis=0)
    # Atoms never thin out to the target: the side stops at span / 1000 (< 1024 cells per axis).
    assert sot.multiscale_cluster_scale(atoms_x, atoms_y) == pytest.approx(6.0 / 1000)
    same = np.ones((50, 2))
    assert sot.multiscale_cluster_scale(same, same) > 0.0
    rng = np.random.default_rng(0)
    narrow = rng.normal(size=(2000, 3)) * [1.0, 0.01, 0.01]
    narrow[0] = [0.0, 50.0, 50.0]  # one outlier makes the box huge
    side = sot.multiscale_cluster_scale(narrow, rng.normal(size=(2000, 3)))
    span = np.ptp(narrow, axis=0).max() + 1e-9
    assert side >= span / 32 * 0.99  # pykeops' 3-D label table stays small


@pytest.mark.skipif(not sot.keops_available(), reason="pykeops (the keops extra) not installed")
def test_multiscale_on_atoms_gives_the_exact_cost(monkeypatch):
    monkeypatch.setattr(sot, "MULTISCALE_MIN_PAIRS", 0)
    x = np.repeat([[-3.0, 0.5], [3.0, 0.5]], 300, axis=0)
    y = np.repeat([[0.0, 4.0], [-2.0, 1.0], [2.0, 6.0]], 200, axis=0)
    res = sot.transport(x, y, backend="sinkhorn")
    assert res.backend.split("@")[0] == "sinkhorn/multiscale"
    exact = sot.transport(x, y, backend="exact")
    assert res.cost == pytest.approx(exact.cost, rel=0.01)


def test_exact_transport_merges_repeated_targets_without_changing_the_map():
    """mu2-like targets (samples of 2 atoms) and resampled p_J give the map of the unmerged
    network simplex bit for bit, and its cost to round-off."""
    import ot

    rng = np.random.default_rng(3)
    x = rng.uniform([-4, 0.5], [4, 8], size=(300, 2))
    cands = rng.uniform([-4, 0.5], [4, 8], size=(60, 2))
    for y in (
        np.array([[-3.0, 0.5], [3.0, 0.5]])[rng.integers(0, 2, 300)],
        cands[rng.integers(0, 60, 300)],
    ):
        a = np.full(300, 1 / 300)
        cost = cdist(x, y, "sqeuclidean")
        plan = ot.emd(a, a, cost, numItermax=10**7)
        want = plan @ y / plan.sum(axis=1, keepdims=True)
        res = sot.transport(x, y, backend="exact")
        np.testing.assert_array_equal(res.mapped, want)
        assert res.cost == pytest.approx(float(np.sum(plan * cost)), rel=1e-12)
    u, m = sot.merge_duplicates(np.array([[1.0, 2.0], [0.0, 0.0], [1.0, 2.0]]), np.full(3, 1 / 3))
    assert u.tolist() == [[0.0, 0.0], [1.0, 2.0]] and m == pytest.approx([1 / 3, 2 / 3])


def test_exact_transport_with_repeated_sources_merges_to_an_equally_optimal_map():
    """Repeated sources (CURROT's repaired particles) onto mu2-like targets: the merged solve
    is an optimal plan too (same cost), every source goes whole to one target, and the
    (source, image) pairs are the unmerged solve's, up to the order among a source's copies."""
    import ot

    rng = np.random.default_rng(4)
    distinct = rng.uniform([-4, 0.5], [4, 8], size=(120, 2))
    x = distinct[rng.integers(0, 120, 300)]  # ~110 distinct sources, most repeated
    y = np.array([[-3.0, 0.5], [3.0, 0.5]])[rng.integers(0, 2, 300)]
    a = np.full(300, 1 / 300)
    cost = cdist(x, y, "sqeuclidean")
    plan = ot.emd(a, a, cost, numItermax=10**7)
    want = plan @ y / plan.sum(axis=1, keepdims=True)
    res = sot.transport(x, y, backend="exact")
    assert res.cost == pytest.approx(float(np.sum(plan * cost)), rel=1e-12)
    atoms = {(-3.0, 0.5), (3.0, 0.5)}
    assert {tuple(r) for r in res.mapped.tolist()} <= atoms

    def pairs(mapped):
        return sorted(map(tuple, np.hstack([x, mapped]).round(12).tolist()))

    assert pairs(res.mapped) == pairs(want)


@pytest.mark.parametrize("k", [2, 3])
def test_barycenter_w2_from_its_own_transports(k):
    """K = 2: the geodesic split of W2 between the inputs; K = 3, converged: the last maps'
    costs. Both match a fresh exact solve from the barycenter."""
    rng = np.random.default_rng(k)
    sets = [rng.normal(2.0 * j, 1.0 + 0.3 * j, size=(200, 2)) for j in range(k)]
    w = np.array([0.3, 0.7]) if k == 2 else np.array([0.2, 0.3, 0.5])
    res = sot.barycenter(sets, w, backend="exact", tol=1e-6, max_iter=100)
    assert res.converged and res.w2 is not None
    for s, dist in zip(sets, res.w2, strict=True):
        fresh = np.sqrt(sot.transport(res.particles, s, backend="exact").cost)
        assert dist == pytest.approx(fresh, rel=1e-3, abs=1e-6)


def _currot_after_first_success(seed: int) -> tuple[np.ndarray, np.ndarray]:
    """CURROT's update on mu2 just after its first success: most of the 500 particles are
    repaired onto the one successful context (exact copies) and mapped to 500 samples of mu2's
    two atoms. A paper-profile run (mu2, seed 2) failed on such an update."""
    rng = np.random.default_rng(seed)
    x = rng.uniform([-4.0, 0.5], [4.0, 8.0], size=(500, 2))
    x[rng.random(500) < rng.uniform(0.5, 1.0)] = rng.uniform([-4.0, 0.5], [4.0, 8.0])
    y = np.array([[-3.0, 0.5], [3.0, 0.5]])[rng.integers(2, size=500)]
    return x, y


@pytest.mark.parametrize("seed", [246, 297, 341])
def test_exact_ot_survives_the_network_simplex_cycling_on_merged_targets(seed):
    """On these inputs POT's network simplex cycles on the merged 500 x 2 problem without
    certifying optimality (it used to stop the run); the map is then the unmerged solve's."""
    x, y = _currot_after_first_success(seed)
    a = np.full(500, 1 / 500)
    merged_y, merged_b = sot.merge_duplicates(y, a)
    _, log = sot._pot().emd(a, merged_b, cdist(x, merged_y, "sqeuclidean"), log=True)
    assert log["warning"], "the instance no longer makes POT cycle: find another seed"
    mapped = sot.monge_map(x, y, backend="exact")
    plan, unmerged_log = sot._pot().emd(a, a, cdist(x, y, "sqeuclidean"), log=True)
    assert not unmerged_log["warning"]
    expected = sot._barycentric_projection(plan @ y, plan.sum(axis=1), x)
    np.testing.assert_array_equal(mapped, expected)
    # every particle goes to one of the two atoms (a Monge map, no midpoints)
    assert np.all(np.isin(mapped[:, 0], [-3.0, 3.0])) and np.all(mapped[:, 1] == 0.5)
