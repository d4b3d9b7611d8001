"""Small helpers shared by the baseline curricula (ALP-GMM, GoalGAN, ACL, PLR, VDS)."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from typing import Literal

import numpy as np
import torch

from sprlcli.api import EpisodeBatch

EpisodeValue = Literal["discounted_return", "return", "success"]

# Snapshots draw from their own generator with this seed, so logging never moves self.rng.
SNAPSHOT_SEED = 12345
SNAPSHOT_SAMPLES = 500


def episode_values(batch: EpisodeBatch, value: EpisodeValue) -> np.ndarray:
    """The per-episode scalar a curriculum learns from: discounted return, return or success."""
    if value == "discounted_return":
        return np.asarray(batch.discounted_returns, dtype=float)
    if value == "return":
        return np.asarray(batch.returns, dtype=float)
    return np.asarray(batch.successes, dtype=float)


def snapshot_rng() -> np.random.Generator:
    return np.random.default_rng(SNAPSHOT_SEED)


def torch_seed_from(rng: np.random.Generator) -> int:
    return int(rng.integers(2**62))


def clone_torch_state(state: dict) -> dict:
    """A deep copy of a module / optimiser state_dict (tensors cloned, nested dicts copied)."""
    if isinstance(state, dict):
        return {k: clone_torch_state(v) for k, v in state.items()}
    if isinstance(state, list):
        return [clone_torch_state(v) for v in state]
    if isinstance(state, torch.Tensor):
        return state.detach().clone()
    return state


@contextlib.contextmanager
def torch_single_thread() -> Iterator[None]:
    """Run the curricula's small networks on one intra-op thread, then restore the setting.

    Batches of at most a few thousand rows through 128-256 unit layers gain nothing from
    intra-op parallelism, and on a busy CPU (the agent, other runs) the extra threads make a
    GAN step up to ~50x slower through oversubscription.
    """
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(before)
