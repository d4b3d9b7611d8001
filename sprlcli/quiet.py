"""Third-party output that tells sprl's users nothing, filtered where sprl triggers it.

Filters are scoped to the one import or call that prints, never installed globally, so a
library's other messages (and its warnings elsewhere) still show:

* KeOps prints "[KeOps] Warning : CUDA libraries not found ..." when pykeops is imported (by
  geomloss) on a machine without CUDA: expected on a CPU, and sprl picks the CPU backends
  itself (:mod:`sprlcli.ot`);
* gymnasium-robotics prints a notice about its Adroit hand envs' reward versions to stderr on
  import; sprl uses none of them (``sprl_envs.pick_and_place``);
* SB3's PPO warns about a truncated last minibatch that sprl's settings choose
  (``sprl_agents.sb3``, a ``warnings`` filter around the constructor).
"""

from __future__ import annotations

import contextlib
import io
import sys
from collections.abc import Iterator
from typing import TextIO

KEOPS_NOTICES = (
    "CUDA libraries not found or could not be loaded",
    "CUDA libraries detected, but no GPUs found",
)
GYMNASIUM_ROBOTICS_NOTICES = ("environment's reward functions were updated in v1.2.1",)


@contextlib.contextmanager
def dropping_lines(
    stream: str, needles: tuple[str, ...], to: TextIO | None = None
) -> Iterator[None]:
    """Capture Python-level writes to ``stream`` ('stdout' or 'stderr') while active, then
    pass on every line that contains none of ``needles`` (to ``to``, default: ``stream``)."""
    buf = io.StringIO()
    redirect = contextlib.redirect_stdout if stream == "stdout" else contextlib.redirect_stderr
    try:
        with redirect(buf):
            yield
    finally:
        target = to or getattr(sys, stream)
        kept = [
            line
            for line in buf.getvalue().splitlines(keepends=True)
            if not any(n in line for n in needles)
        ]
        if kept:
            target.write("".join(kept))
            target.flush()
