"""Optimal transport between particle sets: Monge maps, W2, barycenters, interpolation.

Two interchangeable backends sit behind one interface (:func:`transport`):

- ``"exact"``: the exact OT plan ``P`` from POT's network simplex (``ot.emd``) in float64,
  with the Monge map read off as the barycentric projection ``T(x_i) = sum_j P_ij y_j / a_i``.
- ``"sinkhorn"``: entropic OT with GeomLoss ``SamplesLoss("sinkhorn", p=2, blur, scaling)``
  (the paper's choice). GeomLoss' ``p=2`` cost is ``|x - y|^2 / 2``, so the gradient of the
  loss with respect to source particle ``x_i`` of mass ``a_i`` is ``a_i (x_i - T(x_i))`` and the
  map is ``T(x_i) = x_i - grad_i / a_i`` (``-N * grad`` for uniform masses). GeomLoss' own
  sub-backend is picked here: the dense ``tensorized`` one for small sets, KeOps'
  ``multiscale`` (d <= 3) / ``online`` one when ``pykeops`` imports, on the GPU when torch
  sees one.

``backend="auto"`` picks exact OT on a CPU up to :data:`EXACT_MAX_PAIRS` particle pairs
(there the network simplex beats Sinkhorn and has no blur) and Sinkhorn beyond that or on a
GPU. Every result says which backend ran (:class:`OTResult`, :func:`resolve_backend`).

Particle masses (the paper's weights of ``q``, ``mu``, ``p_J`` particles) may be non-uniform;
they are normalised to sum to one. All arrays are numpy ``(N, d)``; the exact backend works
in float64, the Sinkhorn one in float32 on centred data (what GeomLoss and KeOps are fast at).
"""

from __future__ import annotations

import contextlib
import importlib.util
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

BACKENDS = ("auto", "exact", "sinkhorn")
# Above this many pairs (N * M) "auto" leaves the network simplex: its dense cost and plan
# matrices take 16 bytes a pair and its run time grows faster than Sinkhorn's.
EXACT_MAX_PAIRS = 3000 * 3000
# GeomLoss' dense backend holds a few N x M float32 matrices; beyond this use KeOps if present.
TENSORIZED_MAX_PAIRS = 5000 * 5000
# In d <= 2 on a CPU KeOps' multiscale backend is already ~5x faster than the dense one at
# 1000 x 1000 (0.21 s against 1.2 s for a barycenter, benchmarks/results/ot.md).
MULTISCALE_MIN_PAIRS = 1000 * 1000
# A source particle with less mass than this has no defined image; it stays where it is.
_MIN_MASS = 1e-300
# KeOps' multiscale Sinkhorn runs coarse iterations on grid cells of side ``cluster_scale`` and
# fine ones on the particles near each cell. It was fastest with about sqrt(N) / 20 particles
# per occupied cell of the sparser set (measured optimum 3 to 9 at N = 10k, ~8 at 40k, on 2-D
# sets from three distributions, benchmarks/results/ot.md), i.e. ~20 sqrt(N) cells; GeomLoss'
# default (about 2000 cells over the bounding box) was about 5x slower at 10k whenever the sets
# do not fill their common bounding box.
CELLS_PER_SQRT_N = 20.0
# pykeops' grid_cluster packs a cell's integer coordinates into one int32 label with weights
# (2^20, 2^10, 1): beyond 1024 cells per axis labels collide in 2-D, and in 3-D it allocates
# 4 bytes for every label up to ~2^20 times the cells along the first axis (32 -> 128 MiB).
MAX_CELLS_PER_AXIS = {1: 100_000, 2: 1000, 3: 32}


@dataclass(frozen=True)
class OTResult:
    """One transport problem solved: the Monge map image of every source particle.

    ``cost`` is the transport cost ``W2^2`` (squared distance, cost ``|x - y|^2``); for
    Sinkhorn it is twice the (debiased, if asked) Sinkhorn loss, clamped at zero.
    ``backend`` names what ran, e.g. ``"exact"`` or ``"sinkhorn/multiscale"``.
    """

    mapped: np.ndarray
    cost: float
    backend: str
    seconds: float


@dataclass(frozen=True)
class BarycenterResult:
    """A free-support barycenter: particles with masses, and how it was computed.

    ``w2[k]`` is W2 from the barycenter to set k read off the transports the barycenter
    solved (no further OT solve; see :func:`barycenter`), or None where they do not give it.
    """

    particles: np.ndarray
    weights: np.ndarray | None
    backend: str
    iterations: int
    converged: bool
    seconds: float
    w2: list[float | None] | None = None


def set_threads(n: int) -> None:
    """Run torch's and KeOps' CPU work on ``n`` threads.

    torch ships its own OpenMP runtime, while KeOps' compiled kernels link the system
    ``libgomp``, so ``torch.set_num_threads`` alone leaves KeOps on every core. With a
    spinning OpenMP runtime and another busy process on the machine, every parallel region
    waits for a descheduled thread: the 10,000-particle barycenter took 10 to 15x longer.
    (``OMP_WAIT_POLICY=PASSIVE`` in the environment before torch and KeOps load makes idle
    threads sleep instead; ``sprl barycenter`` sets it.)
    """
    import ctypes
    import ctypes.util

    import torch

    torch.set_num_threads(n)
    name = ctypes.util.find_library("gomp")
    if name is None:
        return
    try:
        ctypes.CDLL(name).omp_set_num_threads(int(n))
    except (OSError, AttributeError):
        pass  # no system OpenMP runtime: KeOps was built without one


def _pot():
    """POT (``import ot``). Its import tries geomloss and so pykeops, whose notices go to
    stdout: they go to stderr instead, without the expected "no CUDA" one."""
    from sprlcli.quiet import KEOPS_NOTICES, dropping_lines

    with dropping_lines("stdout", KEOPS_NOTICES, to=sys.stderr):
        import ot
    return ot


def keops_available() -> bool:
    """True when pykeops is importable (GeomLoss can then use its online backends)."""
    return importlib.util.find_spec("pykeops") is not None


def _cuda_available() -> bool:
    import torch

    return bool(torch.cuda.is_available())


def resolve_backend(n: int, m: int, d: int, backend: str = "auto") -> str:
    """The backend that :func:`transport` runs for an ``n``-to-``m`` problem in ``d`` dims.

    Returns ``"exact"`` or ``"sinkhorn/<geomloss backend>"`` (``tensorized``, ``online`` or
    ``multiscale``), with ``"@cuda"`` appended when the Sinkhorn solve runs on a GPU.
    """
    if backend not in BACKENDS:
        raise ValueError(f"unknown OT backend {backend!r}; choose one of {', '.join(BACKENDS)}")
    cuda = _cuda_available() if backend != "exact" else False
    if backend == "auto":
        backend = "sinkhorn" if cuda or n * m > EXACT_MAX_PAIRS else "exact"
    if backend == "exact":
        return "exact"
    # Measured on a CPU in 2-D; elsewhere the dense backend keeps its old range.
    dense_max = MULTISCALE_MIN_PAIRS if d <= 2 and not cuda else TENSORIZED_MAX_PAIRS
    if n * m < dense_max or not keops_available():
        sub = "tensorized"
    else:
        sub = "multiscale" if d <= 3 else "online"
    return f"sinkhorn/{sub}" + ("@cuda" if cuda else "")


def _masses(w: np.ndarray | None, n: int, name: str) -> np.ndarray:
    if w is None:
        return np.full(n, 1.0 / n)
    w = np.asarray(w, dtype=np.float64).reshape(-1)
    if w.shape != (n,) or np.any(w < 0) or not np.all(np.isfinite(w)) or w.sum() <= 0:
        raise ValueError(f"{name} must be {n} finite non-negative masses with a positive sum")
    return w / w.sum()


def _as_particles(x: np.ndarray, name: str) -> np.ndarray:
    x = np.asarray(x, dtype=np.float64)
    if x.ndim == 1:
        x = x[:, None]
    if x.ndim != 2 or len(x) == 0:
        raise ValueError(f"{name} must be a non-empty (N, d) array, got shape {x.shape}")
    return x


def _barycentric_projection(plan_y: np.ndarray, row: np.ndarray, x: np.ndarray) -> np.ndarray:
    has_mass = row > _MIN_MASS
    mapped = np.array(x, dtype=np.float64, copy=True)
    mapped[has_mass] = plan_y[has_mass] / row[has_mass, None]
    return mapped


def _exact_1d(
    x: np.ndarray, y: np.ndarray, a: np.ndarray, b: np.ndarray
) -> tuple[np.ndarray, float]:
    ot = _pot()

    # On a line the optimal plan is the monotone (quantile) coupling: O(N log N) with POT's
    # 1-D solver, where the network simplex stalls on the massively degenerate LP.
    plan = ot.emd_1d(x[:, 0], y[:, 0], a, b, metric="sqeuclidean", dense=False).tocsr()
    coo = plan.tocoo()
    cost = float(np.sum(coo.data * (x[coo.row, 0] - y[coo.col, 0]) ** 2))
    return _barycentric_projection(plan @ y, np.asarray(plan.sum(axis=1)).ravel(), x), cost


def merge_duplicates(y: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The distinct rows of ``y`` with their summed masses (``y`` and ``b`` if all differ)."""
    unique, inverse = np.unique(y, axis=0, return_inverse=True)
    if len(unique) == len(y):
        return y, b
    return unique, np.bincount(inverse.reshape(-1), weights=b, minlength=len(unique))


def _snap_whole_rows(plan: np.ndarray, a: np.ndarray, rtol: float = 1e-9) -> np.ndarray:
    """Rows sending all their mass but round-off to one target send exactly ``a_i`` there.

    Merged targets carry summed masses, and the network simplex then leaves splits of
    ~1e-17 that the plan over the unmerged copies (one entry ``a_i`` per row) does not have.
    """
    top = plan.argmax(axis=1)
    rows = np.flatnonzero(plan[np.arange(len(plan)), top] >= a * (1.0 - rtol))
    plan[rows] = 0.0
    plan[rows, top[rows]] = a[rows]
    return plan


def _exact(x: np.ndarray, y: np.ndarray, a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, float]:
    from scipy.spatial.distance import cdist

    if x.shape[1] == 1:
        return _exact_1d(x, y, a, b)
    # Targets such as the point-mass mu2 (500 samples of 2 atoms) or WB-SPRL's p_J
    # (resampled candidates) repeat points; the network simplex on 500 x 2 instead of
    # 500 x 500 takes 1 ms instead of 15. The merged problem's plan, its merged columns split
    # among the copies, is an optimal plan of the given one: same cost up to round-off, and
    # the same barycentric map, as copies are the same point. For distinct sources the optimal
    # assignment is unique up to the copies, so the map is the unmerged solve's bit for bit
    # once whole rows are snapped (tests/test_ot.py). Repeated sources (CURROT's repaired
    # particles, particles clipped onto the same corner) make the optimum degenerate: the
    # merged solve may then hand the copies of a source their targets in another order, an
    # equally optimal map with the same set of (source, image) pairs.
    merged_y, merged_b = merge_duplicates(y, b)
    merged = len(merged_y) < len(y)
    if merged:
        cost = cdist(x, merged_y, "sqeuclidean")
        plan, warning = _emd(a, merged_b, cost)
        if not warning:
            plan = _snap_whole_rows(plan, a)
            return _barycentric_projection(plan @ merged_y, plan.sum(axis=1), x), float(
                np.sum(plan * cost)
            )
        # The merged LP is far more degenerate (e.g. 500 rows, many of them copies, into two
        # columns): the network simplex can cycle at the optimum without certifying it
        # (tests/test_ot.py has such a case from a CURROT run). The unmerged LP is the same
        # problem and does not.
    cost = cdist(x, y, "sqeuclidean")
    plan, warning = _emd(a, b, cost)
    if warning:
        # A last resort for a degenerate unmerged LP: break the ties with a perturbation of
        # the costs at 1e-12 of their range (fixed seed), which leaves the plan optimal for
        # the given costs up to that much.
        rng = np.random.default_rng(0)
        jitter = 1e-12 * max(float(cost.max()), 1e-300) * rng.random(cost.shape)
        plan, warning = _emd(a, b, cost + jitter)
        if warning:
            raise RuntimeError(f"exact OT (ot.emd) did not converge: {warning}")
    return _barycentric_projection(plan @ y, plan.sum(axis=1), x), float(np.sum(plan * cost))


def _emd(a: np.ndarray, b: np.ndarray, cost: np.ndarray) -> tuple[np.ndarray, str | None]:
    """POT's network simplex: the plan and POT's warning (None when it certified optimality)."""
    # POT's default iteration cap (1e5) stops short of optimality beyond ~1000 particles.
    plan, log = _pot().emd(a, b, cost, numItermax=max(100_000, 50 * cost.size), log=True)
    return plan, log.get("warning") or None


def _cell_count(x: np.ndarray, lo: np.ndarray, side: float) -> int:
    cells = np.floor((x - lo) / side).astype(np.int64)
    # One int64 key per cell (row-major over the grid) makes the count a 1-D unique.
    key = np.zeros(len(x), dtype=np.int64)
    for j in range(x.shape[1]):
        key = key * (int(cells[:, j].max()) + 1) + cells[:, j]
    return len(np.unique(key))


def multiscale_cluster_scale(x: np.ndarray, y: np.ndarray) -> float:
    """The grid side for GeomLoss' multiscale backend (its ``cluster_scale``).

    Scans sides ``span * 2**(-k/4)`` down from the common bounding box's longest edge and
    returns the first at which the sparser of ``x`` and ``y`` has at most
    ``max(2, sqrt(N) / CELLS_PER_SQRT_N)`` particles per occupied cell, but never one below
    ``span / MAX_CELLS_PER_AXIS[d]`` (what pykeops' clustering can label). Atoms (many
    particles on few points) end at that floor, one cell per atom.
    """
    both = np.concatenate([x, y])
    lo = both.min(axis=0)
    span = float(np.max(both.max(axis=0) - lo))
    if span == 0.0:
        return 1.0  # one point repeated: any side puts it in one cell
    floor = span / MAX_CELLS_PER_AXIS.get(x.shape[1], 32)
    target = max(2.0, np.sqrt(min(len(x), len(y))) / CELLS_PER_SQRT_N)
    for k in range(128):
        side = span * 2.0 ** (-k / 4)
        if side <= floor:
            break
        if min(len(x) / _cell_count(x, lo, side), len(y) / _cell_count(y, lo, side)) <= target:
            return side
    return floor


def _sinkhorn(
    x: np.ndarray,
    y: np.ndarray,
    a: np.ndarray,
    b: np.ndarray,
    sub: str,
    blur: float,
    scaling: float,
    debias: bool,
) -> tuple[np.ndarray, float]:
    import torch

    from sprlcli.quiet import KEOPS_NOTICES, dropping_lines

    # KeOps prints notices to stdout at import; stdout is reserved for data and --json, and
    # its "no CUDA" notice is expected on a CPU.
    with dropping_lines("stdout", KEOPS_NOTICES, to=sys.stderr):
        from geomloss import SamplesLoss

    device = "cuda" if sub.endswith("@cuda") else "cpu"
    geom_backend = sub.split("/")[1].split("@")[0]
    # Translation leaves the map equivariant; centring keeps float32 precise far from 0.
    shift = 0.5 * (a @ x + b @ y)

    def as_tensor(v: np.ndarray) -> torch.Tensor:
        return torch.tensor(v, dtype=torch.float32, device=device)

    xt = as_tensor(x - shift).contiguous().requires_grad_(True)
    yt = as_tensor(y - shift).contiguous()
    at, bt = as_tensor(a), as_tensor(b)
    extra = {}
    if geom_backend == "multiscale":
        extra["cluster_scale"] = multiscale_cluster_scale(x, y)
    loss_fn = SamplesLoss(
        "sinkhorn", p=2, blur=blur, scaling=scaling, debias=debias, backend=geom_backend, **extra
    )
    with contextlib.redirect_stdout(sys.stderr):  # KeOps' compiler messages, on first use
        loss = loss_fn(at, xt, bt, yt)
    (grad_t,) = torch.autograd.grad(loss, [xt])
    grad = grad_t.detach().cpu().numpy().astype(np.float64)
    has_mass = a > _MIN_MASS
    mapped = x.copy()
    mapped[has_mass] -= grad[has_mass] / a[has_mass, None]
    # GeomLoss' cost is |x-y|^2 / 2: the loss approximates W2^2 / 2.
    return mapped, max(0.0, 2.0 * float(loss.detach().cpu()))


def transport(
    x: np.ndarray,
    y: np.ndarray,
    *,
    x_weights: np.ndarray | None = None,
    y_weights: np.ndarray | None = None,
    backend: str = "auto",
    blur: float = 0.01,
    scaling: float = 0.9,
    debias: bool = False,
) -> OTResult:
    """Solve OT from particles ``x`` (masses ``x_weights``) to ``y``; see :class:`OTResult`.

    ``blur`` (the entropic scale sqrt(eps), in the units of the data) and ``scaling`` (the
    eps-annealing factor) only affect Sinkhorn. ``debias=True`` uses the Sinkhorn divergence
    S_eps, whose map ``T_xy - T_xx + id`` shrinks less than the plain entropic map.
    """
    x = _as_particles(x, "x")
    y = _as_particles(y, "y")
    if x.shape[1] != y.shape[1]:
        raise ValueError(f"x is {x.shape[1]}-D but y is {y.shape[1]}-D")
    a = _masses(x_weights, len(x), "x_weights")
    b = _masses(y_weights, len(y), "y_weights")
    chosen = resolve_backend(len(x), len(y), x.shape[1], backend)
    start = time.perf_counter()
    if chosen == "exact":
        mapped, cost = _exact(x, y, a, b)
    else:
        mapped, cost = _sinkhorn(x, y, a, b, chosen, blur, scaling, debias)
    return OTResult(mapped, cost, chosen, time.perf_counter() - start)


def monge_map(
    x: np.ndarray,
    y: np.ndarray,
    *,
    x_weights: np.ndarray | None = None,
    y_weights: np.ndarray | None = None,
    backend: str = "auto",
    blur: float = 0.01,
    scaling: float = 0.9,
) -> np.ndarray:
    """T(x_i) for every source particle, shape of ``x``: the (entropic or exact) Monge map."""
    res = transport(
        x,
        y,
        x_weights=x_weights,
        y_weights=y_weights,
        backend=backend,
        blur=blur,
        scaling=scaling,
    )
    return res.mapped.reshape(np.shape(x))


def w2(
    x: np.ndarray,
    y: np.ndarray,
    *,
    x_weights: np.ndarray | None = None,
    y_weights: np.ndarray | None = None,
    backend: str = "auto",
    blur: float = 0.01,
    scaling: float = 0.9,
) -> float:
    """The 2-Wasserstein distance W2 (not squared) between two weighted particle sets.

    With Sinkhorn this is sqrt(2 S_eps) from the debiased divergence, which is within
    O(blur^2) of W2^2 for smooth measures (the plain entropic cost is biased by O(eps log)).
    """
    res = transport(
        x,
        y,
        x_weights=x_weights,
        y_weights=y_weights,
        backend=backend,
        blur=blur,
        scaling=scaling,
        debias=True,
    )
    return float(np.sqrt(res.cost))


def interpolate_from_reference(
    x: np.ndarray,
    targets: Sequence[np.ndarray],
    weights: Sequence[float],
    *,
    x_weights: np.ndarray | None = None,
    target_weights: Sequence[np.ndarray | None] | None = None,
    backend: str = "auto",
    blur: float = 0.01,
    scaling: float = 0.9,
) -> tuple[np.ndarray, list[OTResult]]:
    """One-step Monge-map interpolation ``x + sum_k w_k (T_k(x) - x)`` (WB-SPRL's update).

    ``T_k`` maps the reference ``x`` onto ``targets[k]``; ``weights`` are ``w_k >= 0`` with
    ``sum_k w_k <= 1`` (the reference keeps ``1 - sum_k w_k``). Returns the moved particles
    and the per-target :class:`OTResult` (maps, costs, backends) so callers can reuse them.
    """
    x = _as_particles(x, "x")
    w = np.asarray(weights, dtype=np.float64).reshape(-1)
    if len(w) != len(targets):
        raise ValueError(f"{len(w)} weights for {len(targets)} targets")
    if np.any(w < 0) or w.sum() > 1 + 1e-9:
        raise ValueError(f"weights must be >= 0 with sum <= 1, got {w.tolist()}")
    tw = list(target_weights) if target_weights is not None else [None] * len(targets)
    results = [
        transport(
            x,
            t,
            x_weights=x_weights,
            y_weights=tw[k],
            backend=backend,
            blur=blur,
            scaling=scaling,
        )
        for k, t in enumerate(targets)
    ]
    moved = x + sum(wk * (r.mapped - x) for wk, r in zip(w, results, strict=True))
    return moved, results


def mccann_interpolation(
    x: np.ndarray,
    y: np.ndarray,
    t: float,
    *,
    x_weights: np.ndarray | None = None,
    y_weights: np.ndarray | None = None,
    backend: str = "auto",
    blur: float = 0.01,
    scaling: float = 0.9,
) -> np.ndarray:
    """The displacement interpolant ``(1 - t) x + t T(x)`` at ``t`` in [0, 1].

    Particles keep the masses ``x_weights``. It is the W2 geodesic between the two sets,
    hence also their barycenter with weights ``(1 - t, t)``.
    """
    if not 0.0 <= t <= 1.0:
        raise ValueError(f"t must lie in [0, 1], got {t}")
    moved, _ = interpolate_from_reference(
        x,
        [y],
        [t],
        x_weights=x_weights,
        target_weights=[y_weights],
        backend=backend,
        blur=blur,
        scaling=scaling,
    )
    return moved


# How far barycenter weights may sum from one (typed decimals: 0.3 + 0.7); they are then
# normalised exactly.
WEIGHT_SUM_TOL = 1e-6


def barycenter_weights(weights: Sequence[float] | None, k: int) -> np.ndarray:
    """The weights w_1..w_k of a barycenter of k >= 2 sets: finite, >= 0 and summing to one
    (None: 1/k each); returned normalised. ``ValueError`` says what is wrong."""
    if k < 2:
        raise ValueError(f"a barycenter needs at least 2 particle sets, got {k}")
    if weights is None:
        return np.full(k, 1.0 / k)
    w = np.asarray(weights, dtype=np.float64).reshape(-1)
    if len(w) != k:
        raise ValueError(f"{len(w)} weights for {k} particle sets")
    if not np.all(np.isfinite(w)) or np.any(w < 0):
        raise ValueError(f"barycenter weights must be finite and >= 0, got {w.tolist()}")
    if abs(w.sum() - 1.0) > WEIGHT_SUM_TOL:
        raise ValueError(f"barycenter weights must sum to 1, got {w.tolist()} (sum {w.sum():.9g})")
    return w / w.sum()


def barycenter(
    sets: Sequence[np.ndarray],
    weights: Sequence[float],
    *,
    set_weights: Sequence[np.ndarray | None] | None = None,
    n: int | None = None,
    rng: np.random.Generator | None = None,
    backend: str = "auto",
    blur: float = 0.01,
    scaling: float = 0.9,
    max_iter: int = 20,
    tol: float = 1e-4,
) -> BarycenterResult:
    """Free-support W2 barycenter ``argmin_z sum_k w_k W2^2(z, X_k)`` of K >= 2 sets.

    The support starts at the set with the largest weight ``w_k`` (the reference, with its
    masses) and follows the fixed point ``z <- sum_k w_k T_{z -> X_k}(z)`` (Alvarez-Esteban
    et al. 2016) until the RMS move is below ``tol`` times the sets' spread (plus ``blur``
    for Sinkhorn, whose maps are only resolved to that scale). The first step
    skips the identity map to the reference itself. For K = 2 that first step is already
    the McCann interpolant, which is the exact barycenter, so no more steps are taken.

    ``n`` asks for a barycenter of ``n`` equal-mass particles instead: they are drawn from
    the reference with ``rng`` (without replacement where possible, slightly jittered
    duplicates otherwise) and every step uses all K maps.
    """
    start = time.perf_counter()
    w = barycenter_weights(weights, len(sets))
    xs = [_as_particles(s, f"set {k}") for k, s in enumerate(sets)]
    dims = {s.shape[1] for s in xs}
    if len(dims) != 1:
        raise ValueError(f"particle sets have different dimensions {sorted(dims)}")
    sw = list(set_weights) if set_weights is not None else [None] * len(xs)
    if len(sw) != len(xs):
        raise ValueError(f"{len(sw)} set_weights for {len(xs)} particle sets")
    masses = [
        _masses(m, len(s), f"weights of set {k}")
        for k, (s, m) in enumerate(zip(xs, sw, strict=True))
    ]
    ref = int(np.argmax(w))
    if n is None:
        z, z_mass, skip_ref = xs[ref].copy(), masses[ref], True
    else:
        if rng is None:
            raise ValueError("a barycenter with a chosen size n needs an rng (np.random.Generator)")
        src, pm = xs[ref], masses[ref]
        replace = bool(n > np.count_nonzero(pm))
        z = src[rng.choice(len(src), size=n, replace=replace, p=pm)].copy()
        if replace:
            # Identical particles get identical images forever; a tiny jitter lets them split.
            z += 1e-3 * src.std(axis=0) * rng.standard_normal(z.shape)
        z_mass, skip_ref = np.full(n, 1.0 / n), False
    spread = (
        float(np.sqrt(sum(wk * np.sum(s.var(axis=0)) for wk, s in zip(w, xs, strict=True)))) or 1.0
    )
    used = resolve_backend(len(z), max(len(s) for s in xs), xs[0].shape[1], backend)
    converged, it = False, 0
    costs: list[float | None] = [None] * len(xs)
    mccann = False
    while it < max_iter:
        it += 1
        new = np.zeros_like(z)
        costs = [None] * len(xs)
        for k, s in enumerate(xs):
            if w[k] == 0.0:
                continue
            if skip_ref and k == ref:
                new += w[k] * z
                costs[k] = 0.0
                continue
            res = transport(
                z,
                s,
                x_weights=z_mass,
                y_weights=masses[k],
                backend=backend,
                blur=blur,
                scaling=scaling,
            )
            used = res.backend
            costs[k] = res.cost
            new += w[k] * res.mapped
        move = float(np.sqrt(np.sum(z_mass[:, None] * (new - z) ** 2)))
        z = new
        if skip_ref and len(xs) == 2:
            converged = mccann = True
            break
        skip_ref = False
        # Entropic maps carry O(blur) noise, so moves below the blur are not progress.
        if move <= tol * spread + (blur if used.startswith("sinkhorn") else 0.0):
            converged = True
            break
    distances = barycenter_distances(costs, w, ref, mccann, converged)
    weights_out = None if n is not None or sw[ref] is None else z_mass
    seconds = time.perf_counter() - start
    return BarycenterResult(z, weights_out, used, it, converged, seconds, distances)


def barycenter_distances(
    costs: Sequence[float | None],
    weights: np.ndarray,
    ref: int,
    mccann: bool,
    converged: bool,
) -> list[float | None]:
    """W2 from the barycenter to each set, from the squared costs of the last transports.

    ``mccann`` (K = 2, one solve from the reference X_r to the other set X_o, cost W^2): the
    barycenter is the point at t = w_o on the geodesic, so it lies t W from X_r and
    (1 - t) W from X_o (exact for an exact plan). After a converged fixed point, the last
    transports left from a support that moved less than the tolerance since, so
    sqrt(cost_k) is W2 to set k up to that move. Otherwise (not converged, a zero weight:
    no transport to that set) the entry is None.
    """
    out: list[float | None] = [None] * len(costs)
    if mccann:
        other = 1 - ref
        cost_other = costs[other]
        if cost_other is not None:
            dist = float(np.sqrt(max(cost_other, 0.0)))
            out[ref] = float(weights[other]) * dist
            out[other] = float(weights[ref]) * dist
        return out
    if converged:
        out = [None if c is None else float(np.sqrt(max(c, 0.0))) for c in costs]
    return out
