"""The envs outside sprl's loop: gymnasium ids, the context contract, rgb_array frames."""

from __future__ import annotations

import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
import sprl_envs  # registers the ids (and picks MuJoCo's offscreen GL before mujoco loads)

from sprlcli import registry

# A context inside each env's box, and the frame size its renderer produces.
CASES = {
    "sprl/PointMass-v0": ([1.0, 3.0], (480, 480, 3)),
    "sprl/Maze-v0": ([0.0, 6.0], (480, 480, 3)),
    "sprl/PickAndPlace-v0": ([0.5], (480, 480, 3)),
    "sprl/StumpTracks-v0": ([1.0, 2.0], (400, 600, 3)),
}


def test_importing_sprl_envs_registers_ids_without_loading_simulators():
    code = (
        "import sys, sprl_envs, gymnasium as gym\n"
        "ids = [e.id for e in sprl_envs.ENV_IDS]\n"
        "assert all(i in gym.registry for i in ids), ids\n"
        "heavy = [m for m in ('mujoco', 'Box2D', 'torch', 'matplotlib') if m in sys.modules]\n"
        "assert not heavy, heavy\n"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr


@pytest.mark.parametrize("env_id", list(CASES))
def test_make_by_id_and_module_qualified_id_with_the_paper_horizon(env_id):
    entry = next(e for e in sprl_envs.ENV_IDS if e.id == env_id)
    plugin = registry.load("envs", entry.plugin)
    context, _ = CASES[env_id]
    for name in (env_id, f"sprl_envs:{env_id}"):
        env = gym.make(name)
        try:
            assert env.spec.max_episode_steps == plugin.horizon
            obs, _ = env.reset(seed=0, options={"context": np.array(context)})
            assert env.observation_space.contains(obs)
            obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
            assert np.isfinite(reward) and "is_success" in info
        finally:
            env.close()


def _mujoco_gl_or_skip() -> None:
    """Skip (naming the backend) where no offscreen OpenGL context can be made."""
    import os

    import mujoco

    try:
        ctx = mujoco.GLContext(16, 16)
        ctx.make_current()
        ctx.free()
    except Exception as exc:  # no EGL / OSMesa library, or no device
        pytest.skip(f"no MuJoCo GL backend (MUJOCO_GL={os.environ.get('MUJOCO_GL')}): {exc}")


@pytest.mark.parametrize("env_id", list(CASES))
def test_rgb_array_frames_have_the_size_and_change(env_id):
    if env_id == "sprl/PickAndPlace-v0":
        _mujoco_gl_or_skip()
    if env_id == "sprl/StumpTracks-v0":
        pytest.importorskip("pygame", reason="stump tracks render with pygame (sprl[video])")
    context, shape = CASES[env_id]
    env = gym.make(env_id, render_mode="rgb_array")
    assert "rgb_array" in env.metadata["render_modes"] and env.metadata["render_fps"] > 0
    try:
        env.reset(seed=0, options={"context": np.array(context)})
        env.action_space.seed(0)
        frames = [env.render()]
        for _ in range(3):
            env.step(env.action_space.sample())
            frames.append(env.render())
    finally:
        env.close()
    for f in frames:
        assert f.shape == shape and f.dtype == np.uint8
    assert all(np.any(a != b) for a, b in zip(frames, frames[1:], strict=False))


def test_without_render_mode_render_returns_nothing_and_unknown_modes_are_refused():
    env = gym.make("sprl/PointMass-v0").unwrapped
    env.reset(seed=0)
    assert env.render() is None
    with pytest.raises(ValueError, match="ansi"):
        gym.make("sprl/Maze-v0", render_mode="ansi")
