"""Context spaces and target distributions over them.

A context ``c`` parametrises a task (e.g. the point-mass gate position and width). The
curriculum's distribution over contexts is ``p``; the target the user cares about is ``mu``.
Every distribution here takes its randomness from an explicit ``numpy.random.Generator``.
"""

from __future__ import annotations

import abc
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike


def as_context(value: object, dim: int) -> np.ndarray | None:
    """``value`` as one context, ``dim`` finite floats in a 1-D array; None if it is not one
    (not numbers at all, another size, NaN or inf). The callers say what was wrong, where."""
    try:
        c = np.asarray(value, dtype=float).reshape(-1)
    except (TypeError, ValueError):  # text, a mapping
        return None
    return c if c.size == dim and bool(np.all(np.isfinite(c))) else None


def logsumexp(a: np.ndarray, axis: int | None = None) -> np.ndarray:
    """scipy.special.logsumexp, imported on first use: scipy.special takes 0.2 s to import,
    half of what ``sprl --help`` costs, and only density evaluations need it."""
    from scipy.special import logsumexp as lse

    return lse(a, axis=axis)


@dataclass(frozen=True)
class ContextSpace:
    """A box of contexts, optionally with a grid or a finite support.

    ``grid`` is the number of cells per axis that grid methods (NP-SPRL, ACL) use by
    default; ``support`` (m, d) lists the only contexts an env accepts (pick-and-place's
    recorded demonstration states), in which case grid methods use those points as cells.
    """

    low: np.ndarray
    high: np.ndarray
    names: tuple[str, ...]
    grid: tuple[int, ...] | None = None
    support: np.ndarray | None = None

    def __post_init__(self) -> None:
        low = np.asarray(self.low, dtype=float).reshape(-1)
        high = np.asarray(self.high, dtype=float).reshape(-1)
        object.__setattr__(self, "low", low)
        object.__setattr__(self, "high", high)
        finite = bool(np.all(np.isfinite(low)) and np.all(np.isfinite(high)))
        if low.size == 0 or low.shape != high.shape or not finite or np.any(high <= low):
            # NaN slips through high <= low; inf makes a box nothing can be sampled from.
            raise ValueError(
                f"invalid context bounds low={low}, high={high}: they must be finite, of one "
                "shape (at least one context dimension), with low < high"
            )
        if len(self.names) != low.size:
            raise ValueError(f"{len(self.names)} names for a {low.size}-D context space")
        if self.support is not None:
            object.__setattr__(
                self, "support", np.asarray(self.support, dtype=float).reshape(-1, low.size)
            )

    @property
    def dim(self) -> int:
        return int(self.low.size)

    @property
    def volume(self) -> float:
        return float(np.prod(self.high - self.low))

    def clip(self, c: np.ndarray) -> np.ndarray:
        return np.clip(c, self.low, self.high)

    def bounds_text(self) -> str:
        """``name in [low, high]`` per dimension, for error messages."""
        return ", ".join(
            f"{n} in [{lo:g}, {hi:g}]"
            for n, lo, hi in zip(self.names, self.low, self.high, strict=True)
        )

    def contains(self, c: np.ndarray, atol: float = 1e-9) -> np.ndarray:
        c = np.atleast_2d(c)
        return np.all((c >= self.low - atol) & (c <= self.high + atol), axis=-1)

    def project(self, c: np.ndarray) -> np.ndarray:
        """Clip into the box, then snap to the nearest support point if there is one."""
        c = self.clip(np.atleast_2d(np.asarray(c, dtype=float)))
        if self.support is None:
            return c
        d2 = ((c[:, None, :] - self.support[None]) ** 2).sum(-1)
        return self.support[np.argmin(d2, axis=1)]

    def uniform(self, n: int, rng: np.random.Generator) -> np.ndarray:
        if self.support is not None:
            return self.support[rng.integers(len(self.support), size=n)]
        return rng.uniform(self.low, self.high, size=(n, self.dim))


class Distribution(abc.ABC):
    """A distribution over contexts: ``sample`` always, ``log_prob`` where it has a density."""

    dim: int

    @abc.abstractmethod
    def sample(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """Draw ``n`` contexts, shape (n, dim)."""

    def log_prob(self, c: np.ndarray) -> np.ndarray:
        raise NotImplementedError(f"{type(self).__name__} has no density")

    @property
    def has_density(self) -> bool:
        return type(self).log_prob is not Distribution.log_prob

    def cell_log_masses(self, centers: np.ndarray, cell_volume: float) -> np.ndarray:
        """Log-probabilities of grid cells (centres (m, d)), normalised over the grid.

        The default evaluates the density at the centres; atomic distributions override it
        to put their atoms' mass into the cells that contain them.
        """
        lp = self.log_prob(centers) + np.log(cell_volume)
        return lp - logsumexp(lp)


class Uniform(Distribution):
    """Uniform over a box [low, high]."""

    def __init__(self, low: ArrayLike, high: ArrayLike) -> None:
        self.low = np.asarray(low, dtype=float)
        self.high = np.asarray(high, dtype=float)
        finite = bool(np.all(np.isfinite(self.low)) and np.all(np.isfinite(self.high)))
        if self.low.shape != self.high.shape or not finite or np.any(self.high <= self.low):
            # Else a warning here, and numpy's "high - low < 0" at the first sample.
            raise ValueError(
                f"Uniform(low={self.low}, high={self.high}): the bounds must be finite, of one "
                "shape, with low < high"
            )
        self.dim = self.low.size
        self._log_density = -float(np.sum(np.log(self.high - self.low)))

    def sample(self, n: int, rng: np.random.Generator) -> np.ndarray:
        return rng.uniform(self.low, self.high, size=(n, self.dim))

    def log_prob(self, c: np.ndarray) -> np.ndarray:
        c = np.atleast_2d(c)
        inside = np.all((c >= self.low) & (c <= self.high), axis=-1)
        return np.where(inside, self._log_density, -np.inf)


class Gaussian(Distribution):
    """N(mean, cov), optionally truncated (by rejection) to a box for sampling.

    ``log_prob`` is the untruncated density, as the SPRL objectives use it.
    """

    def __init__(
        self,
        mean: ArrayLike,
        cov: ArrayLike,
        low: ArrayLike | None = None,
        high: ArrayLike | None = None,
    ) -> None:
        self.mean = np.asarray(mean, dtype=float)
        self.cov = np.atleast_2d(np.asarray(cov, dtype=float))
        self.dim = self.mean.size
        if self.cov.shape != (self.dim, self.dim):
            raise ValueError(
                f"Gaussian: a {self.dim}-D mean needs a {self.dim} x {self.dim} covariance, "
                f"not one of shape {self.cov.shape}"
            )
        self.chol = np.linalg.cholesky(self.cov)  # LinAlgError (a ValueError): not pos. definite
        self.low = None if low is None else np.asarray(low, dtype=float)
        self.high = None if high is None else np.asarray(high, dtype=float)

    def sample(self, n: int, rng: np.random.Generator) -> np.ndarray:
        return sample_gaussian_in_box(self.mean, self.chol, n, rng, self.low, self.high)

    def log_prob(self, c: np.ndarray) -> np.ndarray:
        c = np.atleast_2d(c)
        z = np.linalg.solve(self.chol, (c - self.mean).T)
        logdet = 2.0 * np.sum(np.log(np.diag(self.chol)))
        return -0.5 * (np.sum(z**2, axis=0) + logdet + self.dim * np.log(2 * np.pi))


def sample_gaussian_in_box(
    mean: np.ndarray,
    chol: np.ndarray,
    n: int,
    rng: np.random.Generator,
    low: np.ndarray | None,
    high: np.ndarray | None,
    max_rounds: int = 50,
) -> np.ndarray:
    """Rejection-sample N(mean, chol chol^T) into [low, high]; clip what is left after
    ``max_rounds`` (a Gaussian far outside the box would otherwise never finish)."""
    d = mean.size
    if low is None or high is None:
        return mean + rng.standard_normal((n, d)) @ chol.T
    out = np.empty((0, d))
    for _ in range(max_rounds):
        need = n - len(out)
        if need <= 0:
            break
        x = mean + rng.standard_normal((2 * need + 8, d)) @ chol.T
        ok = np.all((x >= low) & (x <= high), axis=1)
        out = np.concatenate([out, x[ok][:need]])
    if len(out) < n:
        x = mean + rng.standard_normal((n - len(out), d)) @ chol.T
        out = np.concatenate([out, np.clip(x, low, high)])
    return out


class GaussianMixture(Distribution):
    """sum_k w_k N(mean_k, cov_k)."""

    def __init__(self, weights: ArrayLike, components: Sequence[Gaussian]) -> None:
        self.weights = np.asarray(weights, dtype=float) / np.sum(weights)
        self.components = list(components)
        self.dim = self.components[0].dim

    def sample(self, n: int, rng: np.random.Generator) -> np.ndarray:
        k = rng.choice(len(self.components), size=n, p=self.weights)
        out = np.empty((n, self.dim))
        for j, comp in enumerate(self.components):
            m = k == j
            if m.any():
                out[m] = comp.sample(int(m.sum()), rng)
        return out

    def log_prob(self, c: np.ndarray) -> np.ndarray:
        lps = np.stack([comp.log_prob(c) for comp in self.components])
        return logsumexp(lps + np.log(self.weights)[:, None], axis=0)


class Atoms(Distribution):
    """Point masses ``weights`` at ``points`` (e.g. the point-mass target mu2).

    Such a target has no density; on a grid its atoms' cells carry their mass and every
    other cell the floor ``exp(floor_log)`` (the paper's exp(-1000)) so every KL is finite.
    """

    def __init__(
        self, points: ArrayLike, weights: ArrayLike | None = None, floor_log: float = -1000.0
    ) -> None:
        self.points = np.atleast_2d(np.asarray(points, dtype=float))
        m = len(self.points)
        w = np.full(m, 1.0 / m) if weights is None else np.asarray(weights, dtype=float)
        self.weights = w / w.sum()
        self.floor_log = floor_log
        self.dim = self.points.shape[1]

    def sample(self, n: int, rng: np.random.Generator) -> np.ndarray:
        return self.points[rng.choice(len(self.points), size=n, p=self.weights)].copy()

    def cell_log_masses(self, centers: np.ndarray, cell_volume: float) -> np.ndarray:
        d2 = ((self.points[:, None, :] - centers[None]) ** 2).sum(-1)
        cells = np.argmin(d2, axis=1)
        lm = np.full(len(centers), self.floor_log)
        for cell, w in zip(cells, self.weights, strict=True):
            lm[cell] = np.logaddexp(lm[cell], np.log(w))
        return lm - logsumexp(lm)


class Empirical(Distribution):
    """Equally weighted (or weighted) particles; sampling resamples them."""

    def __init__(self, particles: ArrayLike, weights: ArrayLike | None = None) -> None:
        self.particles = np.atleast_2d(np.asarray(particles, dtype=float))
        self.dim = self.particles.shape[1]
        self.weights = None if weights is None else np.asarray(weights, float) / np.sum(weights)

    def sample(self, n: int, rng: np.random.Generator) -> np.ndarray:
        idx = rng.choice(len(self.particles), size=n, p=self.weights)
        return self.particles[idx].copy()


def grid_cells(
    space: ContextSpace, per_axis: int | Sequence[int] | None = None
) -> tuple[np.ndarray, np.ndarray, float]:
    """Cell centres (m, d), cell half-widths (d,) and cell volume of a grid over the box.

    A finite support is its own grid (zero-width cells). ``per_axis`` defaults to
    ``space.grid`` and then to 50, the paper's NP-SPRL resolution.
    """
    if space.support is not None:
        return space.support.copy(), np.zeros(space.dim), 1.0
    if per_axis is None:
        per_axis = space.grid if space.grid is not None else 50
    counts = np.broadcast_to(np.asarray(per_axis, dtype=int), (space.dim,))
    widths = (space.high - space.low) / counts
    axes = [space.low[i] + widths[i] * (np.arange(counts[i]) + 0.5) for i in range(space.dim)]
    mesh = np.meshgrid(*axes, indexing="ij")
    centers = np.stack([m.reshape(-1) for m in mesh], axis=1)
    return centers, widths / 2.0, float(np.prod(widths))
