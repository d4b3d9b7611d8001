"""The two baselines without an update rule: Default (train on mu) and Random (uniform).

Neither has state beyond its RNG, and both snapshot with the base class's default: samples
drawn from the fixed snapshot generator.
"""

from __future__ import annotations

import numpy as np

from sprlcli.api import Curriculum, PluginParams


class NoParams(PluginParams):
    """No parameters."""


class DefaultCurriculum(Curriculum[NoParams]):
    """Train directly on the target distribution mu (no curriculum)."""

    display_name = "Default"

    def sample(self, n: int) -> np.ndarray:
        return self.ctx.space.project(self.ctx.target.sample(n, self.rng))


class RandomCurriculum(Curriculum[NoParams]):
    """Uniform over the context box (or the finite support)."""

    display_name = "Random"
    uses_target = False  # never reads ctx.target

    def sample(self, n: int) -> np.ndarray:
        return self.ctx.space.uniform(n, self.rng)
