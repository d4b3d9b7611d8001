"""Torch helpers of the network baselines (GoalGAN, VDS): seeding, a lean optimiser."""

from __future__ import annotations

import contextlib
from collections.abc import Iterable, Iterator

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


def _scalar_dtype() -> torch.dtype:
    """The dtype of torch.optim's step counters (``optimizer._get_scalar_dtype``)."""
    return torch.float64 if torch.get_default_dtype() == torch.float64 else torch.float32


class LeanRMSprop(torch.optim.RMSprop):
    """torch's RMSprop (foreach; no momentum, centring or weight decay) stepped without
    RMSprop.step's per-step bookkeeping.

    ``RMSprop.step`` re-collects every group's state, switches grad mode behind a dynamo graph
    break and groups the tensors by device and dtype at every step: on GoalGAN's small networks
    that costs about as much as the update's arithmetic. This step runs the same
    ``torch._foreach_*`` calls as ``torch.optim.RMSprop(foreach=True)`` in the same order, so
    parameters and state are the same bit for bit (a test pins it), and it keeps RMSprop's
    state_dict: checkpoints of either load into the other. Optimiser hooks still run (torch
    wraps every optimiser's ``step`` with them).
    """

    def __init__(self, params: Iterable[torch.nn.Parameter], lr: float) -> None:
        super().__init__(params, lr=lr, foreach=True)

    def zero_grad(self, set_to_none: bool = True) -> None:
        if not set_to_none:
            super().zero_grad(set_to_none=False)
            return
        for group in self.param_groups:
            for p in group["params"]:
                p.grad = None

    @torch.no_grad()
    def step(self, closure: None = None) -> None:  # type: ignore[override]
        """v <- alpha v + (1 - alpha) g^2;  theta <- theta - lr g / (sqrt(v) + eps)."""
        if closure is not None:
            raise ValueError("LeanRMSprop.step takes no closure")
        for group in self.param_groups:
            params = [p for p in group["params"] if p.grad is not None]
            if not params:
                continue
            grads = [p.grad for p in params]
            states = [self.state[p] for p in params]
            for p, state in zip(params, states, strict=True):
                if not state:  # as RMSprop._init_group initialises it
                    state["step"] = torch.zeros((), dtype=_scalar_dtype())
                    state["square_avg"] = torch.zeros_like(p, memory_format=torch.preserve_format)
            square_avgs = [s["square_avg"] for s in states]
            alpha = group["alpha"]
            torch._foreach_add_([s["step"] for s in states], torch.tensor(1.0), alpha=1.0)
            torch._foreach_mul_(square_avgs, alpha)
            torch._foreach_addcmul_(square_avgs, grads, grads, value=1 - alpha)
            avg = torch._foreach_sqrt(square_avgs)
            torch._foreach_add_(avg, group["eps"])
            torch._foreach_addcdiv_(params, grads, avg, value=-group["lr"])
