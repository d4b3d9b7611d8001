"""A third-party curriculum: always the same context, clipped into the box."""

import numpy as np

from sprlcli.api import Curriculum, CurriculumContext, EpisodeBatch, PluginParams


class FixedParams(PluginParams):
    context: list[float] = [0.0, 4.0]


class FixedContext(Curriculum[FixedParams]):
    api_version = 2
    state_fields = ("episodes",)  # what a resumed run must get back (the RNG comes free)

    def __init__(self, params: FixedParams, ctx: CurriculumContext) -> None:
        super().__init__(params, ctx)
        self.episodes = 0

    def sample(self, n: int) -> np.ndarray:  # (n, d) contexts inside the box
        return np.tile(self.ctx.space.clip(np.array(self.params.context)), (n, 1))

    def observe(self, batch: EpisodeBatch) -> None:  # every finished episode, exactly once
        self.episodes += len(batch)

    def update(self, batch: EpisodeBatch) -> dict:  # once an iteration after n_offset; logged
        return {"episodes_seen": len(batch), "episodes": self.episodes}
