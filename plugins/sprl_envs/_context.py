"""The context a gymnasium env of sprl_envs takes at ``reset(options={"context": c})``."""

from __future__ import annotations

from typing import Any

import numpy as np

from sprlcli.contexts import as_context
from sprlcli.errors import excerpt


def context_array(c: Any, dim: int, env: str, names: str) -> np.ndarray:
    """``c`` as ``dim`` finite floats; a ValueError naming the env and the context otherwise.

    The envs' own check, for ``gymnasium.make`` users: without it a NaN context plays a NaN
    episode, and a context of the wrong size fails in numpy's reshape. The bounds stay the
    caller's contract (docs/envs.md); ``sprl.make_env`` checks them too.
    """
    arr = as_context(c, dim)
    if arr is None:
        raise ValueError(
            f"{env}: reset(options={{'context': {excerpt(c)}}}) takes {dim} finite number(s) "
            f"({names})."
        )
    return arr
