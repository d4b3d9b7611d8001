"""Running small numerical work on one thread.

A curriculum update (G-SPRL's trust-constr solve, NP-SPRL's dual, an ALP-GMM fit, a GoalGAN or
Q-ensemble step) works on at most a few thousand rows, where waking a thread pool costs more
than the parallel work saves: on a busy 2-core machine (the agent, other runs) the default
pools made one G-SPRL update up to 10x and a GAN step up to 50x slower through
oversubscription. The work runs on one thread and the settings are restored afterwards, since
the agent in the same process keeps its own (``train.threads``).
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator


@contextlib.contextmanager
def single_threaded(*, blas: bool = True) -> Iterator[None]:
    """torch's intra-op threads, and with ``blas`` numpy's BLAS / OpenMP pools, at one.

    A context manager, or a decorator (``@single_threaded()``) for a whole update.

    ``blas=False`` leaves the BLAS pools alone for torch-only work on a hot path (GoalGAN
    samples through its generator), where limiting them would cost more than it saves.
    """
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        if blas:
            from threadpoolctl import threadpool_limits

            with threadpool_limits(1):
                yield
        else:
            yield
    finally:
        torch.set_num_threads(before)
