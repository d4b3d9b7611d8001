"""A minimal third-party curriculum: always the same context (clipped into the box)."""

from __future__ import annotations

import numpy as np

from sprlcli.api import API_VERSION, Curriculum, PluginParams, Snapshot


class FixedParams(PluginParams):
    context: list[float] = [0.0, 4.0]


class FixedContext(Curriculum):
    """Samples one fixed context; shows the whole contract a curriculum must meet."""

    api_version = API_VERSION
    Params = FixedParams

    def sample(self, n: int) -> np.ndarray:
        c = self.ctx.space.clip(np.asarray(self.params.context, dtype=float))
        return np.tile(c, (n, 1))

    def update(self, batch) -> dict:
        return {"episodes_seen": len(batch)}

    def snapshot(self) -> Snapshot:
        return Snapshot(particles=self.sample(1))
