"""The point-mass gate environment (paper section 5.2, REFERENCE section 3).

A point mass starts at (0, 3) and must pass a gate in a wall at y = 0 to reach the goal
(0, -3). The context c = (gate position, gate width) lies in [-4, 4] x [0.5, 8]. The
dynamics are those of the authors' reference code: 10 Euler substeps of dt = 0.01 per env
step, velocity += dt * (1.5 a + N(0, 0.05^2)); crossing the wall outside the gate crashes
the point (it stops on the wall and the episode terminates).

The dynamics are one pure batched function, :func:`substeps`, shared by the gymnasium env
(one point) and :class:`PointMassBatch` (all points advanced together in numpy), so both
give the same trajectories for the same actions and noise.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import gymnasium as gym
import numpy as np

from sprl_envs._context import context_array
from sprl_envs.frames import PaintedFrames, PointMassPainter
from sprlcli.api import API_VERSION, BatchEnv, EnvPlugin, EvalProtocol, PluginParams, RNGState
from sprlcli.contexts import Atoms, ContextSpace, Distribution, Gaussian, GaussianMixture, Uniform

N_SUBSTEPS = 10
DT = 0.01
NOISE_STD = 0.05
ACTION_GAIN = 1.5
GOAL = np.array([0.0, -3.0])
START = np.array([0.0, 0.0, 3.0, 0.0])  # [x, xdot, y, ydot]
HORIZON = 100
GAMMA = 0.95
SUCCESS_RADIUS = 0.25
CONTEXT_LOW = np.array([-4.0, 0.5])
CONTEXT_HIGH = np.array([4.0, 8.0])
MODES = np.array([[-3.0, 0.5], [3.0, 0.5]])

_OBS_LOW = np.array([-4.0, -np.inf, -4.0, -np.inf, *CONTEXT_LOW], dtype=np.float32)
_OBS_HIGH = np.array([4.0, np.inf, 4.0, np.inf, *CONTEXT_HIGH], dtype=np.float32)
OBSERVATION_SPACE = gym.spaces.Box(_OBS_LOW, _OBS_HIGH, dtype=np.float32)
ACTION_SPACE = gym.spaces.Box(-10.0, 10.0, shape=(2,), dtype=np.float32)


def substeps(
    state: np.ndarray, action: np.ndarray, context: np.ndarray, noise: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """One env step for a batch: ``N_SUBSTEPS`` Euler substeps with wall crossing.

    state (n, 4) = [x, xdot, y, ydot]; action (n, 2), clipped to [-10, 10]; context (n, 2) =
    (gate position, gate width); noise (N_SUBSTEPS, n, 2) standard-normal draws, scaled by
    ``NOISE_STD`` here. Returns the new state and a crash flag per point. A crashed point
    stops at the wall crossing [x_cross, 0, 0, 0] and its later substeps are skipped.
    """
    state = np.asarray(state, dtype=np.float64)
    pos, vel = state[:, 0::2], state[:, 1::2]  # (n, 2) each: (x, y) and (xdot, ydot)
    acc = ACTION_GAIN * np.clip(action, -10.0, 10.0) + NOISE_STD * noise  # (N_SUBSTEPS, n, 2)
    dv = DT * acc  # the same products as DT * acc[k] in the loop, in one call
    crashed = np.zeros(len(state), dtype=bool)
    any_crashed = False
    for k in range(N_SUBSTEPS):
        # Every substep builds fresh arrays, so the caller's state is never written.
        new_pos = np.minimum(np.maximum(pos + DT * vel, -4.0), 4.0)
        new_vel = vel + dv[k]
        y0, y1 = pos[:, 1], new_pos[:, 1]
        # Fast path (most substeps): nobody has crashed and no y changes sign. y0 * y1 <= 0
        # holds wherever the wall is crossed (and at a few more points), so it is a cheap
        # test for whether the exact crossing rule below has anything to do.
        if any_crashed or (y0 * y1 <= 0.0).any():
            crosses = ((y0 >= 0) & (y1 < 0)) | ((y0 <= 0) & (y1 > 0))
            with np.errstate(divide="ignore", invalid="ignore"):
                alpha = np.where(crosses, (0.0 - y0) / (y1 - y0), 0.0)
            x_cross = alpha * new_pos[:, 0] + (1.0 - alpha) * pos[:, 0]
            crash = crosses & (np.abs(x_cross - context[:, 0]) > 0.5 * context[:, 1]) & ~crashed
            new_pos[crash, 0] = x_cross[crash]
            new_pos[crash, 1] = 0.0
            new_vel[crash] = 0.0
            new_pos[crashed], new_vel[crashed] = pos[crashed], vel[crashed]  # frozen
            crashed |= crash
            any_crashed = bool(crashed.any())
        pos, vel = new_pos, new_vel
    out = np.empty((len(state), 4))
    out[:, 0::2], out[:, 1::2] = pos, vel
    return out, crashed


def reward_and_success(state: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """exp(-0.6 * |(x, y) - goal|) per point, and whether it is within 0.25 of the goal."""
    dx, dy = state[:, 0] - GOAL[0], state[:, 2] - GOAL[1]
    dist = np.sqrt(dx * dx + dy * dy)  # what np.linalg.norm computes, without its overhead
    return np.exp(-0.6 * dist), dist < SUCCESS_RADIUS


class PointMassEnv(PaintedFrames, gym.Env):
    """One point mass; its context arrives through ``reset(options={"context": c})``.

    Without a context the env draws one uniformly from the context box (so gymnasium's env
    checker can run it). Episodes are truncated after ``HORIZON`` steps. With
    ``render_mode="rgb_array"``, :meth:`render` returns a top-down frame (wall, gate, goal,
    the point and its trail; :mod:`sprl_envs.frames`).
    """

    # One env step is N_SUBSTEPS * DT = 0.1 s of simulated time.
    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, render_mode: str | None = None) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode {render_mode!r}: allowed: {self.metadata['render_modes']}"
            )
        self.render_mode = render_mode
        self.observation_space = OBSERVATION_SPACE
        self.action_space = ACTION_SPACE
        self._state = START.copy()
        self._context = np.array([0.0, 8.0])
        self._t = 0

    def _obs(self) -> np.ndarray:
        return np.concatenate([self._state, self._context]).astype(np.float32)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        ctx = None if options is None else options.get("context")
        if ctx is None:
            ctx = self.np_random.uniform(CONTEXT_LOW, CONTEXT_HIGH)
        self._context = context_array(ctx, 2, "sprl/PointMass-v0", "gate_position, gate_width")
        self._state = START.copy()
        self._t = 0
        self._new_episode = True
        return self._obs(), {}

    def make_painter(self) -> PointMassPainter:
        return PointMassPainter(GOAL, SUCCESS_RADIUS)

    def painted_context(self) -> np.ndarray:
        return self._context

    def painted_position(self) -> tuple[float, float]:
        return float(self._state[0]), float(self._state[2])

    def step(self, action: np.ndarray):
        noise = self.np_random.standard_normal((N_SUBSTEPS, 1, 2))
        return self.step_with_noise(action, noise)

    def step_with_noise(self, action: np.ndarray, noise: np.ndarray):
        """:meth:`step` with the substep noise given (shape (N_SUBSTEPS, 1, 2))."""
        state, crashed = substeps(
            self._state[None],
            np.asarray(action, dtype=np.float64)[None],
            self._context[None],
            noise,
        )
        self._state = state[0]
        self._t += 1
        reward, success = reward_and_success(state)
        truncated = self._t >= HORIZON and not crashed[0]
        info = {"is_success": bool(success[0])}
        return self._obs(), float(reward[0]), bool(crashed[0]), bool(truncated), info


class PointMassBatch(BatchEnv):
    """``num_envs`` point masses advanced together in numpy (no per-env Python work).

    The horizon is enforced here as in :class:`PointMassEnv`; the substep noise comes from
    one generator for the whole batch, drawn as (N_SUBSTEPS, num_envs, 2) per step.
    """

    def __init__(self, num_envs: int, seed: int) -> None:
        self.num_envs = num_envs
        self.observation_space = OBSERVATION_SPACE
        self.action_space = ACTION_SPACE
        self.rng = np.random.default_rng(seed)
        self.state = np.tile(START, (num_envs, 1))
        self.contexts = np.tile([0.0, 8.0], (num_envs, 1))
        self.t = np.zeros(num_envs, dtype=int)

    def _obs(self, idx: np.ndarray | slice = slice(None)) -> np.ndarray:
        return np.concatenate([self.state[idx], self.contexts[idx]], axis=1).astype(np.float32)

    def reset(self, idx: np.ndarray, contexts: np.ndarray) -> np.ndarray:
        self.state[idx] = START
        self.contexts[idx] = contexts
        self.t[idx] = 0
        return self._obs(idx)

    def step(self, actions: np.ndarray):
        noise = self.rng.standard_normal((N_SUBSTEPS, self.num_envs, 2))
        return self.step_with_noise(actions, noise)

    def rng_state(self) -> Mapping[str, Any]:
        return self.rng.bit_generator.state

    def set_rng_state(self, state: RNGState) -> None:
        assert isinstance(state, Mapping)  # what rng_state returned: one bit-generator state
        self.rng.bit_generator.state = state

    def step_with_noise(self, actions: np.ndarray, noise: np.ndarray):
        self.state, crashed = substeps(self.state, actions, self.contexts, noise)
        self.t += 1
        reward, success = reward_and_success(self.state)
        truncated = (self.t >= HORIZON) & ~crashed
        return self._obs(), reward, crashed, truncated, success


class PointMassParams(PluginParams):
    """The point-mass env has no parameters: it is exactly the paper's."""


# The paper's Tables 1 to 3, point-mass row.
_CURRICULUM_DEFAULTS: dict[str, dict[str, Any]] = {
    "g_sprl": {
        "delta": 4.0,
        "epsilon": 0.25,
        "std_lower_bound": [0.2, 0.1875],
        "kl_threshold": 8000,
    },
    "np_sprl": {"delta": 4.0, "epsilon": 0.25, "entropy_lower_bound": 4.0, "kl_threshold": 1000},
    "wb_sprl": {"delta": 4.0, "epsilon": 0.25, "delta_h": 6.0},
    "currot": {"delta": 4.0, "epsilon": 0.25},
    "alp_gmm": {"p_rand": 0.2, "n_rollout": 100, "s_buffer": 500},
    "goal_gan": {"delta_noise": 0.1, "n_rollout": 200, "p_success": 0.3},
    "acl": {"eta": 0.01, "eps": 0.2},
    "plr": {"rho": 0.3, "beta": 0.3, "p": 0.7},
    "vds": {"lr": 5e-4, "n_ep": 3, "n_batch": 40},
}


_ARCH = {"net_arch": [128, 128, 128], "activation_fn": "tanh"}
_AGENT_DEFAULTS: dict[str, dict[str, Any]] = {
    "ppo": {
        "n_epochs": 4,
        "batch_size": 4096 // 8,
        "gae_lambda": 0.99,
        "ent_coef": 0.0,
        "policy_kwargs": _ARCH,
    },
    "sac": {"policy_kwargs": _ARCH},
}


class PointMassPlugin(EnvPlugin):
    """Point-mass gate: contexts (gate position, gate width), targets mu1 and mu2.

    mu1 = 0.5 N([-3, 0.5], 1e-4 I) + 0.5 N([3, 0.5], 1e-4 I) (two narrow gates);
    mu2 = the same two points as atoms (exp(-1000) elsewhere on grids).
    """

    api_version = API_VERSION
    agent_table = _AGENT_DEFAULTS
    curriculum_table = _CURRICULUM_DEFAULTS
    Params = PointMassParams
    gamma = GAMMA
    horizon = HORIZON
    default_agent = "ppo"
    default_target = "mu1"
    n_step = 4096
    n_offset = 5

    _space = ContextSpace(CONTEXT_LOW, CONTEXT_HIGH, ("gate_position", "gate_width"), grid=(50, 50))

    @property
    def context_space(self) -> ContextSpace:
        return self._space

    def targets(self) -> dict[str, Distribution]:
        narrow = [Gaussian(m, 1e-4 * np.eye(2)) for m in MODES]
        return {"mu1": GaussianMixture([0.5, 0.5], narrow), "mu2": Atoms(MODES, [0.5, 0.5])}

    def initial_distribution(self, family: str) -> Distribution:
        if family == "gaussian":
            return Gaussian([0.0, 4.25], np.diag([2.0**2, 1.875**2]), CONTEXT_LOW, CONTEXT_HIGH)
        return Uniform(CONTEXT_LOW, CONTEXT_HIGH)

    def make_batch(self, n_envs: int, seed: int) -> BatchEnv:
        return PointMassBatch(n_envs, seed)

    def make_env(self, render_mode: str | None = None) -> gym.Env:
        """One :class:`PointMassEnv` (it truncates at the horizon itself)."""
        return PointMassEnv(render_mode=render_mode)

    def initial_observations(self, contexts: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        start = np.tile(START, (len(contexts), 1))
        return np.concatenate([start, contexts], axis=1).astype(np.float32)

    def evaluation(self) -> EvalProtocol:
        return EvalProtocol(episodes=50, primary="discounted_return")

    def render(self, path: str, contexts: np.ndarray | None = None, title: str = "") -> None:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(5, 4))
        if contexts is not None:
            ax.scatter(contexts[:, 0], contexts[:, 1], s=6, alpha=0.5, label="contexts")
        ax.scatter(MODES[:, 0], MODES[:, 1], marker="*", s=150, c="red", label="target modes")
        ax.set_xlim(CONTEXT_LOW[0], CONTEXT_HIGH[0])
        ax.set_ylim(CONTEXT_LOW[1], CONTEXT_HIGH[1])
        ax.set_xlabel("gate position")
        ax.set_ylabel("gate width")
        ax.set_title(title or "point-mass context space")
        ax.legend(loc="upper right")
        fig.tight_layout()
        fig.savefig(path, dpi=100)
        plt.close(fig)
