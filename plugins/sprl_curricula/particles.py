"""Shared state of the particle curricula (WB-SPRL, CURROT).

Both represent the context distribution by N equally weighted particles,
q(c) = 1/N sum_n delta_{c_n}(c) (paper appendix C), sample it by drawing particles uniformly
with replacement (snapped to the context space's finite support, if it has one, while the
particles themselves stay continuous so that small steps accumulate), estimate J(pi, c) with a
:mod:`sprlcli.estimators` estimator and differ only in how the particles move at an update.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING, Annotated, Any, ClassVar, Literal, TypeVar

import numpy as np
from pydantic import Field

from sprlcli.api import Curriculum, CurriculumContext, EpisodeBatch, PluginParams, Snapshot
from sprlcli.estimators import EstimatorParams, build_estimator


class ParticleParams(PluginParams):
    """Base of the particle curricula's ``Params``: the fields :class:`ParticleCurriculum` reads.

    They are declared for the type checker only. Pydantic puts a base's fields before the
    subclass's, so real fields here would move ``n_particles`` and ``estimator`` to the front of
    every dumped config.yaml and ``sprl plugins`` listing; each subclass declares them itself,
    with its own defaults and descriptions, in the order its table has them.
    """

    if TYPE_CHECKING:
        n_particles: int
        estimator: EstimatorParams


P = TypeVar("P", bound=ParticleParams)

# The optimal-transport settings both particle curricula's Params share (sprlcli.ot).
OTBlur = Annotated[float, Field(gt=0, description="entropic OT blur of the Monge maps (GeomLoss)")]
OTScaling = Annotated[
    float, Field(gt=0, lt=1, description="epsilon-scaling of the Sinkhorn solver")
]
OTBackend = Annotated[
    Literal["auto", "exact", "sinkhorn"],
    Field(description="sprlcli.ot backend of the Monge maps and W2 (auto: exact on CPU)"),
]


def sample_particles(particles: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """``n`` draws, uniformly with replacement, from the particle set q."""
    return particles[rng.integers(len(particles), size=n)].copy()


class ParticleCurriculum(Curriculum[P]):
    """N particles initialised from the env's 'particles' initial distribution p_0.

    Subclasses set ``self.particles`` in :meth:`update`; their ``Params`` derive from
    :class:`ParticleParams` and declare its fields ``n_particles`` and ``estimator``.
    """

    state_fields: ClassVar[tuple[str, ...]] = ("particles", "estimator", "n_updates")
    # W2 to mu is only logged, and an exact solve costs what a Monge map does (15 ms at 500
    # distinct particles, 5 % of a point-mass PPO iteration): it is computed at every
    # ``w2_every``-th update, the first included (a test sets 1 to see it every time).
    w2_every: ClassVar[int] = 5

    def __init__(self, params: P, ctx: CurriculumContext) -> None:
        super().__init__(params, ctx)
        self.estimator = build_estimator(params.estimator, ctx)
        p0 = ctx.initial("particles").sample(params.n_particles, self.rng)
        self.particles = ctx.space.clip(np.asarray(p0, dtype=float))
        self.n_updates = 0  # updates made so far; the subclasses count them

    def w2_due(self) -> bool:
        """Whether this update (the ``n_updates``-th, from 0) logs the exact W2 to mu."""
        return self.n_updates % max(1, self.w2_every) == 0

    def sample(self, n: int) -> np.ndarray:
        # Particles stay continuous between updates (small steps accumulate); the contexts
        # played are snapped to the finite support, if the space has one.
        return self.ctx.space.project(sample_particles(self.particles, n, self.rng))

    def played_particles(self) -> np.ndarray:
        """The particles as the env sees them: snapped to the finite support, if any."""
        return self.ctx.space.project(self.particles)

    def observe(self, batch: EpisodeBatch) -> None:
        self.estimator.observe(batch)

    def snapshot(self) -> Snapshot:
        # The distribution actually played (on a finite support, the snapped particles).
        return Snapshot(particles=self.played_particles())

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        # Checkpoints written before n_updates was kept lack it: they resume counting from 0.
        super().load_state_dict({"n_updates": 0, **state})
