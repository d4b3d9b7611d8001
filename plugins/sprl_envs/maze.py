"""The MuJoCo square-ring maze (paper section 5.1, appendix D.2.1).

A sphere of radius 0.15 slides on two prismatic joints (x, y) through a square ring: its centre
is free in [-1, 13]^2 minus the inner block (1, 11)^2 and starts uniform in [-1, 1]^2. The
context c = (goal_x, goal_y) in [-3, 15]^2 is the goal; most of that box is wall or inner
block, so the target mu (uniform over the box) is mostly infeasible. The reward is sparse: 1
when |position - c| < 0.15, which also ends the episode; horizon 200, gamma 0.995.

The maze is the reference code's ring shifted by +6 so that every number of the paper holds.
The MuJoCo model (``assets/maze.xml``) is the single source of truth for the walls: the free
region, the ``feasible`` target and the picture are all derived from its wall geoms.

Actuation: two velocity servos (force = kv (ctrl - qvel), kv = 50, unit mass); the normalised
action a in [-1, 1]^2 is projected onto the unit disk and scaled to ctrl = 3 a, and one env
step is ``frame_skip`` = 10 simulator steps of 0.01 s, so one env step moves the sphere by at
most 3 * 0.1 = 0.3 (Euclidean).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from importlib import resources
from typing import Any

import gymnasium as gym
import mujoco
import numpy as np
from pydantic import Field

from sprl_envs._context import context_array
from sprl_envs.frames import MazePainter, PaintedFrames
from sprlcli.api import (
    API_VERSION,
    BatchEnv,
    EnvPlugin,
    EvalProtocol,
    GymBatchEnv,
    PluginParams,
    RNGState,
)
from sprlcli.contexts import ContextSpace, Distribution, Gaussian, Uniform

CONTEXT_LOW = np.array([-3.0, -3.0])
CONTEXT_HIGH = np.array([15.0, 15.0])
START_LOW = np.array([-1.0, -1.0])
START_HIGH = np.array([1.0, 1.0])
GOAL_RADIUS = 0.15
HORIZON = 200
WALL_PREFIX = "wall"


# --------------------------------------------------------------------------- the model


def load_model() -> mujoco.MjModel:
    """The maze's MjModel, compiled from the packaged ``assets/maze.xml``."""
    xml = resources.files("sprl_envs").joinpath("assets/maze.xml").read_text()
    return mujoco.MjModel.from_xml_string(xml)


def frame_skip(model: mujoco.MjModel) -> int:
    """Simulator steps per env step, stored in the model as the custom numeric ``frame_skip``."""
    return int(model.numeric("frame_skip").data[0])


def ball_radius(model: mujoco.MjModel) -> float:
    return float(model.geom("ball").size[0])


def wall_boxes(model: mujoco.MjModel) -> tuple[np.ndarray, np.ndarray]:
    """The x-y extents (lo, hi), each (k, 2), of the model's axis-aligned wall boxes."""
    lo, hi = [], []
    for g in range(model.ngeom):
        name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g) or ""
        if not name.startswith(WALL_PREFIX):
            continue
        if model.geom_type[g] != mujoco.mjtGeom.mjGEOM_BOX or not np.allclose(
            model.geom_quat[g], [1, 0, 0, 0]
        ):
            raise ValueError(f"wall geom '{name}' must be an axis-aligned box")
        centre, half = model.geom_pos[g, :2], model.geom_size[g, :2]
        lo.append(centre - half)
        hi.append(centre + half)
    return np.array(lo), np.array(hi)


def union_area(lo: np.ndarray, hi: np.ndarray, box_lo: np.ndarray, box_hi: np.ndarray) -> float:
    """Exact area of the union of rectangles [lo_i, hi_i] clipped to [box_lo, box_hi].

    Coordinate compression: on the grid of all rectangle edges every cell is either wholly
    inside the union or wholly outside it, so testing the cell centres is exact.
    """
    lo, hi = np.clip(lo, box_lo, box_hi), np.clip(hi, box_lo, box_hi)
    xs = np.unique(np.concatenate([lo[:, 0], hi[:, 0], [box_lo[0], box_hi[0]]]))
    ys = np.unique(np.concatenate([lo[:, 1], hi[:, 1], [box_lo[1], box_hi[1]]]))
    cx, cy = np.meshgrid((xs[1:] + xs[:-1]) / 2, (ys[1:] + ys[:-1]) / 2, indexing="ij")
    centres = np.stack([cx.ravel(), cy.ravel()], axis=1)
    covered = np.any(
        np.all((centres[:, None] > lo[None]) & (centres[:, None] < hi[None]), axis=-1), axis=1
    )
    areas = np.outer(np.diff(xs), np.diff(ys)).ravel()
    return float(areas[covered].sum())


@dataclass(frozen=True)
class FreeRegion:
    """Where the sphere's centre can be: inside [low, high] and outside every wall box
    inflated by the sphere radius (open boxes, so touching a wall counts as free).

    The inflation uses square corners, which matches the paper's "[-1, 13]^2 minus (1, 11)^2"
    and only leaves out the slivers at the inner block's four convex corners (area
    (1 - pi/4) r^2 = 5e-3 each) that the round sphere can also reach.
    """

    low: np.ndarray
    high: np.ndarray
    obstacle_lo: np.ndarray  # (k, 2)
    obstacle_hi: np.ndarray  # (k, 2)

    @classmethod
    def from_model(cls, model: mujoco.MjModel) -> FreeRegion:
        lo, hi = wall_boxes(model)
        r = ball_radius(model)
        return cls(low=lo.min(0), high=hi.max(0), obstacle_lo=lo - r, obstacle_hi=hi + r)

    def contains(self, c: np.ndarray, atol: float = 1e-9) -> np.ndarray:
        """Boolean (n,): which points c (n, 2) a sphere centre can occupy."""
        c = np.atleast_2d(np.asarray(c, dtype=float))
        in_box = np.all((c >= self.low - atol) & (c <= self.high + atol), axis=-1)
        # atol: the XML's decimal half-widths do not add up exactly (14.075 - 0.925 - 0.15)
        lo, hi = self.obstacle_lo + atol, self.obstacle_hi - atol
        in_obstacle = np.all((c[:, None] > lo[None]) & (c[:, None] < hi[None]), axis=-1).any(axis=1)
        return in_box & ~in_obstacle

    @property
    def area(self) -> float:
        blocked = union_area(self.obstacle_lo, self.obstacle_hi, self.low, self.high)
        return float(np.prod(self.high - self.low)) - blocked


class FeasibleUniform(Distribution):
    """Uniform over the reachable goals: the free region intersected with the context box.

    Sampling rejects uniform draws from the box (about 30 % of the maze's box is free).
    """

    def __init__(self, region: FreeRegion, low: np.ndarray, high: np.ndarray) -> None:
        self.region = region
        self.low = np.asarray(low, dtype=float)
        self.high = np.asarray(high, dtype=float)
        self.dim = self.low.size
        clipped = FreeRegion(
            low=np.maximum(region.low, self.low),
            high=np.minimum(region.high, self.high),
            obstacle_lo=region.obstacle_lo,
            obstacle_hi=region.obstacle_hi,
        )
        self._log_density = -np.log(clipped.area)

    def sample(self, n: int, rng: np.random.Generator) -> np.ndarray:
        out = np.empty((0, self.dim))
        while len(out) < n:
            need = n - len(out)
            c = rng.uniform(self.low, self.high, size=(4 * need + 8, self.dim))
            out = np.concatenate([out, c[self.region.contains(c)][:need]])
        return out

    def log_prob(self, c: np.ndarray) -> np.ndarray:
        c = np.atleast_2d(np.asarray(c, dtype=float))
        inside = np.all((c >= self.low) & (c <= self.high), axis=-1) & self.region.contains(c)
        return np.where(inside, self._log_density, -np.inf)


# --------------------------------------------------------------------------- dynamics


def action_to_ctrl(action: np.ndarray, v_max: np.ndarray) -> np.ndarray:
    """Velocity targets from normalised actions (..., 2): clip to the unit disk, scale by v_max.

    The disk (not the square) bounds the speed, hence one env step's displacement, in every
    direction alike.
    """
    a = np.nan_to_num(np.asarray(action, dtype=float))
    norm = np.linalg.norm(a, axis=-1, keepdims=True)
    return a / np.maximum(norm, 1.0) * v_max


def goal_reached(pos: np.ndarray, goal: np.ndarray, radius: float = GOAL_RADIUS) -> np.ndarray:
    """|pos - goal| < radius, over the last axis."""
    return np.linalg.norm(pos - goal, axis=-1) < radius


def observation_space(model: mujoco.MjModel) -> gym.spaces.Box:
    """Box over [position (2), velocity (2), goal (2)]; velocities are bounded by 2 v_max."""
    v = 2.0 * model.actuator_ctrlrange[:, 1]
    low = np.concatenate([CONTEXT_LOW, -v, CONTEXT_LOW]).astype(np.float32)
    high = np.concatenate([CONTEXT_HIGH, v, CONTEXT_HIGH]).astype(np.float32)
    return gym.spaces.Box(low, high, dtype=np.float32)


def make_obs(qpos: np.ndarray, qvel: np.ndarray, goal: np.ndarray, space: gym.spaces.Box):
    """Observation(s) [x, y, vx, vy, goal_x, goal_y], clipped into ``space`` (the clip only
    guards against a contact transient; speeds stay below v_max < 2 v_max)."""
    obs = np.concatenate([qpos, qvel, goal], axis=-1)
    return np.clip(obs, space.low, space.high).astype(np.float32)


class MazeEnv(PaintedFrames, gym.Env):
    """The maze as a gymnasium env (without time limit; :func:`make_env` adds it).

    The goal comes from ``reset(options={"context": c})``; without one it is drawn from
    ``target`` (uniform over the context box by default) with the env's ``np_random``, which
    also draws the start position. With ``render_mode="rgb_array"``, :meth:`render` returns a
    top-down frame drawn from the model's wall geoms (:mod:`sprl_envs.frames`).
    """

    # gym.Env types it as any Space; this env's is always observation_space(model)'s Box.
    observation_space: gym.spaces.Box
    # One env step is frame_skip (10) simulator steps of 0.01 s.
    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(
        self,
        model: mujoco.MjModel | None = None,
        target: Distribution | None = None,
        render_mode: str | None = None,
    ) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode {render_mode!r}: allowed: {self.metadata['render_modes']}"
            )
        self.render_mode = render_mode
        self.model = load_model() if model is None else model
        self.data = mujoco.MjData(self.model)
        self.frame_skip = frame_skip(self.model)
        self.v_max = self.model.actuator_ctrlrange[:, 1].copy()
        if target is not None and not (isinstance(target, Distribution) and target.dim == 2):
            raise ValueError(
                f"sprl/Maze-v0: target={target!r} is not a 2-D distribution of goals (e.g. "
                "sprl.Uniform(low, high)); leave it out for the uniform one."
            )
        self.target = Uniform(CONTEXT_LOW, CONTEXT_HIGH) if target is None else target
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        self.observation_space = observation_space(self.model)
        self.goal = np.zeros(2)
        self._t = 0

    def _obs(self) -> np.ndarray:
        return make_obs(self.data.qpos, self.data.qvel, self.goal, self.observation_space)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        context = None if options is None else options.get("context")
        if context is None:
            context = self.target.sample(1, self.np_random)[0]
        self.goal = context_array(context, 2, "sprl/Maze-v0", "the goal x, y").copy()
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[:] = self.np_random.uniform(START_LOW, START_HIGH)
        mujoco.mj_forward(self.model, self.data)
        self._t = 0
        self._new_episode = True
        return self._obs(), {}

    def make_painter(self) -> MazePainter:
        lo, hi = wall_boxes(self.model)
        return MazePainter(
            lo,
            hi,
            (START_LOW, START_HIGH),
            (CONTEXT_LOW, CONTEXT_HIGH),
            ball_radius(self.model),
            GOAL_RADIUS,
        )

    def painted_context(self) -> np.ndarray:
        return self.goal

    def painted_position(self) -> tuple[float, float]:
        x, y = self.data.qpos
        return float(x), float(y)

    def step(self, action: np.ndarray):
        self.data.ctrl[:] = action_to_ctrl(action, self.v_max)
        mujoco.mj_step(self.model, self.data, nstep=self.frame_skip)
        self._t += 1
        success = bool(goal_reached(self.data.qpos, self.goal))
        return self._obs(), float(success), success, False, {"is_success": success}


def make_env(
    model: mujoco.MjModel | None = None,
    target: Distribution | None = None,
    render_mode: str | None = None,
) -> gym.Env:
    """A :class:`MazeEnv` truncated at the horizon of 200 steps."""
    env = MazeEnv(model, target, render_mode=render_mode)
    return gym.wrappers.TimeLimit(env, max_episode_steps=HORIZON)


# --------------------------------------------------------------------------- batched


class MazeBatchEnv(BatchEnv):
    """``n`` mazes sharing one MjModel, each with its own MjData, stepped in one loop.

    Same semantics as ``GymBatchEnv`` over :func:`make_env` envs with the same seed: slot i
    draws its start positions from ``default_rng(SeedSequence(seed).generate_state(n)[i])``
    (what gymnasium's ``reset(seed=...)`` builds) and is truncated after 200 steps. It skips
    the per-env wrapper and bookkeeping calls.
    """

    def __init__(self, n_envs: int, seed: int, model: mujoco.MjModel | None = None) -> None:
        self.model = load_model() if model is None else model
        self.datas = [mujoco.MjData(self.model) for _ in range(n_envs)]
        self.num_envs = n_envs
        self.frame_skip = frame_skip(self.model)
        self.v_max = self.model.actuator_ctrlrange[:, 1].copy()
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        self.observation_space = observation_space(self.model)
        seeds = np.random.SeedSequence(seed).generate_state(n_envs)
        self.rngs = [np.random.default_rng(int(s)) for s in seeds]
        self.goals = np.zeros((n_envs, 2))
        self.t = np.zeros(n_envs, dtype=int)
        self._qpos = np.zeros((n_envs, 2))
        self._qvel = np.zeros((n_envs, 2))

    def reset(self, idx: np.ndarray, contexts: np.ndarray) -> np.ndarray:
        idx = np.asarray(idx, dtype=int)
        for i, c in zip(idx, np.asarray(contexts, dtype=float), strict=True):
            d = self.datas[i]
            mujoco.mj_resetData(self.model, d)
            d.qpos[:] = self.rngs[i].uniform(START_LOW, START_HIGH)
            mujoco.mj_forward(self.model, d)
            self.goals[i] = c.reshape(2)
            self.t[i] = 0
            self._qpos[i], self._qvel[i] = d.qpos, d.qvel
        return make_obs(self._qpos[idx], self._qvel[idx], self.goals[idx], self.observation_space)

    def rng_state(self) -> list[Mapping[str, Any]]:
        return [r.bit_generator.state for r in self.rngs]

    def set_rng_state(self, state: RNGState) -> None:
        assert isinstance(state, Sequence)  # what rng_state returned: one state per env
        for r, st in zip(self.rngs, state, strict=True):
            r.bit_generator.state = st

    def step(self, actions: np.ndarray):
        ctrl = action_to_ctrl(actions, self.v_max)
        for i, d in enumerate(self.datas):
            d.ctrl[:] = ctrl[i]
            mujoco.mj_step(self.model, d, nstep=self.frame_skip)
            self._qpos[i], self._qvel[i] = d.qpos, d.qvel
        self.t += 1
        success = goal_reached(self._qpos, self.goals)
        truncated = self.t >= HORIZON  # as TimeLimit: also True on a success at step 200
        obs = make_obs(self._qpos, self._qvel, self.goals, self.observation_space)
        return obs, success.astype(np.float64), success.copy(), truncated, success


# --------------------------------------------------------------------------- plugin


# The paper's Tables 1 to 3, maze row (and section 5.1's 50 x 50 grid for NP-SPRL). delta = .65
# and delta_H = .9 are success rates (the authors' maze code uses the undiscounted sparse reward),
# so the self-paced curricula estimate J from episode successes, not discounted returns.
# WB-SPRL's kernel bandwidth is the reference code's 0.3 * eps_M = 0.3: the default (a tenth of
# the 18-wide box, 1.8) averages the failures in the walls and the inner block into the 2-wide
# corridor, so the performance constraint looks violated and p stalls on half of the ring
# (measured: docs/results/maze-quick/RUN.md).
_CURRICULUM_DEFAULTS: dict[str, dict[str, Any]] = {
    "g_sprl": {"delta": 0.65, "epsilon": 0.25, "estimator": {"value": "success"}},
    "np_sprl": {"delta": 0.65, "epsilon": 0.25, "grid": 50, "estimator": {"value": "success"}},
    "wb_sprl": {
        "delta": 0.65,
        "epsilon": 1.0,
        "delta_h": 0.9,
        "estimator": {"value": "success", "bandwidth": 0.3},
    },
    "currot": {"delta": 0.65, "epsilon": 1.0, "estimator": {"value": "success"}},
    "alp_gmm": {"p_rand": 0.2, "n_rollout": 100, "s_buffer": 500},
    "goal_gan": {"delta_noise": 0.1, "n_rollout": 100, "p_success": 0.3},
    "acl": {"eta": 0.01, "eps": 0.2},
    "plr": {"rho": 0.3, "beta": 0.3, "p": 0.7},
    "vds": {"lr": 5e-4, "n_ep": 10, "n_batch": 40},
}

# PPO updates every n_step = 10000 env steps with 20 minibatches.
_N_STEP = 10000
_PPO_MINIBATCHES = 20
_ARCH = {"net_arch": [128, 128, 128], "activation_fn": "tanh"}
_AGENT_DEFAULTS: dict[str, dict[str, Any]] = {
    "ppo": {
        "n_epochs": 10,
        "batch_size": _N_STEP // _PPO_MINIBATCHES,
        "gae_lambda": 0.995,
        "ent_coef": 0.0,
        "policy_kwargs": _ARCH,
    },
    "sac": {"policy_kwargs": _ARCH},
}


class MazePlugin(EnvPlugin):
    """The maze env plugin: goal contexts, targets ``uniform`` (mu) and ``feasible``."""

    api_version = API_VERSION
    agent_table = _AGENT_DEFAULTS
    curriculum_table = _CURRICULUM_DEFAULTS
    gamma = 0.995
    horizon = HORIZON
    default_agent = "ppo"
    default_target = "uniform"
    n_step = _N_STEP
    n_offset = 5

    class Params(PluginParams):
        """The maze has no free parameters; ``batched`` only picks the implementation."""

        # default= by keyword: the checker reads a positional default as a required field.
        batched: bool = Field(
            default=True,
            description="step all envs in one MazeBatchEnv (same semantics as a GymBatchEnv "
            "over MazeEnv, less overhead) instead of a GymBatchEnv",
        )

    def __init__(self, params: PluginParams | None = None) -> None:
        super().__init__(params if params is not None else self.Params())
        self.model = load_model()
        self.region = FreeRegion.from_model(self.model)

    @property
    def context_space(self) -> ContextSpace:
        return ContextSpace(
            low=CONTEXT_LOW, high=CONTEXT_HIGH, names=("goal_x", "goal_y"), grid=(50, 50)
        )

    def targets(self) -> dict[str, Distribution]:
        return {
            "uniform": Uniform(CONTEXT_LOW, CONTEXT_HIGH),
            "feasible": FeasibleUniform(self.region, CONTEXT_LOW, CONTEXT_HIGH),
        }

    def initial_distribution(self, family: str) -> Distribution:
        if family == "particles":
            return Uniform(START_LOW, START_HIGH)
        if family == "gaussian":
            return Gaussian(np.zeros(2), 0.06 * np.eye(2), CONTEXT_LOW, CONTEXT_HIGH)
        raise ValueError(
            f"unknown initial distribution family '{family}'; allowed: gaussian, particles"
        )

    def make_env(self, render_mode: str | None = None) -> gym.Env:
        """One time-limited gymnasium env (sharing the plugin's MjModel)."""
        return make_env(self.model, render_mode=render_mode)

    def make_batch(self, n_envs: int, seed: int) -> BatchEnv:
        if getattr(self.params, "batched", True):
            return MazeBatchEnv(n_envs, seed, self.model)
        return GymBatchEnv([make_env(self.model) for _ in range(n_envs)], seed)

    def evaluation(self) -> EvalProtocol:
        return EvalProtocol(episodes=100, primary="success_rate", extra_targets=("feasible",))

    def initial_observations(self, contexts: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """s0 for each context: a start position uniform in [-1, 1]^2, zero velocity."""
        contexts = np.atleast_2d(np.asarray(contexts, dtype=float))
        pos = rng.uniform(START_LOW, START_HIGH, size=(len(contexts), 2))
        space = observation_space(self.model)
        return make_obs(pos, np.zeros_like(pos), contexts, space)

    def render(self, path: str, contexts: np.ndarray | None = None, title: str = "") -> None:
        render_maze(self.model, path, contexts, title)


def render_maze(
    model: mujoco.MjModel, path: str, contexts: np.ndarray | None = None, title: str = ""
) -> None:
    """PNG of the walls (black), the start region (red) and optional contexts, as Figure 1."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle

    fig, ax = plt.subplots(figsize=(5, 5))
    lo, hi = wall_boxes(model)
    for a, b in zip(lo, hi, strict=True):
        ax.add_patch(Rectangle(a, *(b - a), facecolor="black", edgecolor="none", zorder=1))
    ax.add_patch(
        Rectangle(
            (float(START_LOW[0]), float(START_LOW[1])),
            *(START_HIGH - START_LOW),
            facecolor="red",
            alpha=0.4,
            zorder=2,
        )
    )
    if contexts is not None and len(contexts):
        c = np.atleast_2d(contexts)
        ax.scatter(c[:, 0], c[:, 1], s=4, c="tab:blue", alpha=0.6, zorder=3, label="contexts")
        ax.legend(loc="center")
    ax.set_xlim(CONTEXT_LOW[0], CONTEXT_HIGH[0])
    ax.set_ylim(CONTEXT_LOW[1], CONTEXT_HIGH[1])
    ax.set_aspect("equal")
    ax.set_xlabel("goal_x")
    ax.set_ylabel("goal_y")
    ax.set_title(title or "maze: walls (black), start region (red)")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
