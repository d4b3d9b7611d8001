"""Running small numerical work on one thread.

A curriculum update (G-SPRL's trust-constr solve, NP-SPRL's dual, an ALP-GMM fit, a GoalGAN or
Q-ensemble step) works on at most a few thousand rows, where waking a thread pool costs more
than the parallel work saves: on a busy 2-core machine (the agent, other runs) the default
pools made one G-SPRL update up to 10x and a GAN step up to 50x slower through
oversubscription. The work runs on one thread and the settings are restored afterwards, since
the agent in the same process keeps its own (``train.threads``).

A launcher's worker process, one of several runs side by side, goes further: the whole process
runs on one thread (:func:`single_threaded_process`), for good.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator

# The environment variables that size the BLAS / OpenMP pools; they take effect only in a
# process that has not loaded those libraries yet.
THREAD_VARS = (
    "OMP_NUM_THREADS",
    "MKL_NUM_THREADS",
    "OPENBLAS_NUM_THREADS",
    "NUMEXPR_NUM_THREADS",
    "VECLIB_MAXIMUM_THREADS",
)


def oversubscription_note(threads: int) -> str | None:
    """What to tell a user whose ``train.threads`` exceeds the cores this process may use
    (None when it does not): 1000 threads on 2 cores made a 0.4 s run take 71 s."""
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        cores = os.cpu_count() or 1
    if threads <= cores:
        return None
    return (
        f"train.threads={threads} is more than the {cores} core(s) this process may use; "
        "torch's threads then take turns and training slows down (the paper's runs use 1)."
    )


def single_threaded_process() -> None:
    """Put this whole process on one thread, without restoring anything (a worker process).

    The pool variables are set before torch is imported here, so they size the pools of a
    process that has not imported torch yet; torch's intra-op and inter-op threads follow.
    """
    for var in THREAD_VARS:
        os.environ[var] = "1"
    import torch

    torch.set_num_threads(1)
    interop = getattr(torch, "set_interop_threads", None)  # absent from some builds
    if interop is not None:
        with contextlib.suppress(RuntimeError):  # only settable before any parallel work
            interop(1)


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
