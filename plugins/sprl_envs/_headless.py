"""Pick MuJoCo's offscreen GL backend on a machine without a display.

MuJoCo reads ``MUJOCO_GL`` once, when ``mujoco`` is first imported, and defaults to GLFW, which
needs a display. ``sprl_envs`` is imported before any of its env modules (the package first),
so setting the default here makes ``render_mode="rgb_array"`` work on a headless server with
EGL (Debian's ``libegl1`` and ``libegl-mesa0``). A value the user set is never changed.
"""

from __future__ import annotations

import os
import sys


def default_mujoco_gl() -> None:
    """``MUJOCO_GL=egl`` on Linux without ``DISPLAY`` / ``WAYLAND_DISPLAY``, unless already set
    or MuJoCo was imported already (then its choice is made and changing the variable would
    only mislead)."""
    if not sys.platform.startswith("linux") or "mujoco" in sys.modules:
        return
    if os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"):
        return
    os.environ.setdefault("MUJOCO_GL", "egl")
