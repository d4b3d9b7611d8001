"""Torch helpers of the network baselines (GoalGAN, VDS)."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

import numpy as np
import torch


@contextlib.contextmanager
def seeded_torch(rng: np.random.Generator) -> Iterator[None]:
    """torch's global generator seeded from the curriculum's ``rng`` inside, restored after.

    Network initialisation draws from torch's global generator; forking it keeps the agent's
    stream (seeded by the loop) untouched, and seeding from ``rng`` makes the networks part of
    the curriculum's own seed stream.
    """
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(int(rng.integers(2**62)))
        yield
