"""The two baselines without an update rule: Default (train on mu) and Random (uniform)."""

from __future__ import annotations

import numpy as np

from sprlcli.api import API_VERSION, Curriculum, PluginParams, Snapshot

_SNAPSHOT_SIZE = 500
_SNAPSHOT_SEED = 12345


class NoParams(PluginParams):
    """No parameters."""


class DefaultCurriculum(Curriculum):
    """Train directly on the target distribution mu (no curriculum)."""

    display_name = "Default"

    api_version = API_VERSION
    Params = NoParams

    def sample(self, n: int) -> np.ndarray:
        return self.ctx.space.project(self.ctx.target.sample(n, self.rng))

    def snapshot(self) -> Snapshot:
        rng = np.random.default_rng(_SNAPSHOT_SEED)
        return Snapshot(
            particles=self.ctx.space.project(self.ctx.target.sample(_SNAPSHOT_SIZE, rng))
        )


class RandomCurriculum(Curriculum):
    """Uniform over the context box (or the finite support)."""

    display_name = "Random"

    api_version = API_VERSION
    Params = NoParams

    def sample(self, n: int) -> np.ndarray:
        return self.ctx.space.uniform(n, self.rng)

    def snapshot(self) -> Snapshot:
        rng = np.random.default_rng(_SNAPSHOT_SEED)
        return Snapshot(particles=self.ctx.space.uniform(_SNAPSHOT_SIZE, rng))
