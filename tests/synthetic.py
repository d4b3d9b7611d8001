"""Synthetic curriculum drivers shared by the particle-curriculum tests (no RL).

A point-mass-like context box, its bimodal targets mu1 / mu2, and episodes whose value is a
known J(c), so a test can check where a curriculum moves without training an agent.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from sprlcli.api import CurriculumContext, EpisodeBatch
from sprlcli.contexts import Atoms, ContextSpace, Empirical, Gaussian, GaussianMixture, Uniform
from sprlcli.testing import make_curriculum_context

SPACE = ContextSpace(low=[-4.0, 0.5], high=[4.0, 8.0], names=("gate_position", "gate_width"))
MODES = np.array([[-3.0, 0.5], [3.0, 0.5]])
MU1 = GaussianMixture([0.5, 0.5], [Gaussian(m, 1e-4 * np.eye(2)) for m in MODES])
MU2 = Atoms(MODES)
DELTA, EPS = 4.0, 0.25

JFunction = Callable[[np.ndarray], np.ndarray]


def j_const(c: np.ndarray) -> np.ndarray:
    return np.full(len(c), 10.0)


def wide_gates(threshold: float) -> JFunction:
    """J -> 10 for gates wider than ``threshold``, J -> 0 below, whatever the position: a
    learnable region."""

    def j(c: np.ndarray) -> np.ndarray:
        return 10.0 / (1.0 + np.exp(-(c[:, 1] - threshold) / 0.4))

    return j


def support_ctx(seed: int = 0) -> tuple[np.ndarray, CurriculumContext]:
    """Pick-and-place's shape: a 1-D finite support of spacing 0.05, mu a Dirac at 0, p_0 on
    the last four support points."""
    support = np.linspace(0.0, 1.0, 21)[:, None]
    space = ContextSpace(low=[0.0], high=[1.0], names=("t",), support=support)
    target, initial = Atoms(np.array([[0.0]])), Empirical(support[-4:])
    return support, make_curriculum_context(space, target, initial, seed, gamma=0.95)


def make_ctx(target, seed: int) -> CurriculumContext:
    return CurriculumContext(
        space=SPACE,
        target=target,
        initial=lambda family: Uniform(SPACE.low, SPACE.high),
        rng=np.random.default_rng(seed),
        gamma=0.95,
    )


def episodes(contexts: np.ndarray, j: JFunction) -> EpisodeBatch:
    v = j(contexts)
    return EpisodeBatch(
        contexts=contexts,
        discounted_returns=v,
        returns=v,
        successes=v >= DELTA,
        lengths=np.full(len(contexts), 100),
    )


def run(cur, j: JFunction, iterations: int, n_episodes: int = 40) -> list[dict]:
    """``iterations`` rounds of sample -> observe -> update; the update logs."""
    infos = []
    for _ in range(iterations):
        batch = episodes(cur.sample(n_episodes), j)
        cur.observe(batch)
        infos.append(cur.update(batch))
    return infos
