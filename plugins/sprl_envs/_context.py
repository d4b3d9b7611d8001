"""The context a gymnasium env of sprl_envs takes at ``reset(options={"context": c})``."""

from __future__ import annotations

from typing import Any

import numpy as np


def context_array(c: Any, dim: int, env: str, names: str) -> np.ndarray:
    """``c`` as ``dim`` finite floats; a ValueError naming the env and the context otherwise.

    The envs' own check, for ``gymnasium.make`` users: without it a NaN context plays a NaN
    episode, and a context of the wrong size fails in numpy's reshape. The bounds stay the
    caller's contract (docs/envs.md); ``sprl.make_env`` checks them too.
    """
    try:
        arr = np.asarray(c, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        arr = None
    if arr is None or arr.size != dim or not np.all(np.isfinite(arr)):
        text = repr(c)
        text = text if len(text) <= 80 else text[:77] + "..."
        raise ValueError(
            f"{env}: reset(options={{'context': {text}}}) takes {dim} finite number(s) ({names})."
        )
    return arr
