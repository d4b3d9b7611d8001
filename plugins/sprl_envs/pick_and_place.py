"""The pick-and-place start-state curriculum (paper section 5.3 and appendix D.4).

gymnasium-robotics' ``FetchPickAndPlace-v4`` (class ``MujocoFetchPickAndPlaceEnv``) with its
dynamics and sparse reward unchanged; only the initial cube position (xy uniform in
[1.31, 1.37] x [0.72, 0.78]) and the goal (uniform in [1.31, 1.37] x [0.87, 0.93] x
[0.59, 0.65]) are drawn from the paper's ranges.

One demonstration tau_EXPERT of a scripted controller is recorded per ``demo_seed`` as the
full simulator state (``mj_getState`` with ``mjSTATE_INTEGRATION``: time, qpos, qvel, act,
warm start, ctrl, mocap pos/quat, ...) after every step. The context c in [0, 1] indexes it:
state s_t has c_t = t / T for t = 0..T, and an episode in context c starts exactly in
tau(c). The cube is re-randomised in its range unless it touches a gripper finger in tau(c);
the goal is always re-randomised. Episodes end on success (the sparse reward's 0) or after
``HORIZON`` steps.

The controller is :class:`ScriptedController`: align 10 cm above the cube, lower until the
cube is between the fingers, close, carry to the goal, with the command law
u = sign(d) max(0.2, |d|) of :func:`command`.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import gymnasium as gym
import mujoco
import numpy as np
from pydantic import Field

from sprl_envs._context import context_array
from sprlcli.api import API_VERSION, EnvPlugin, EvalProtocol, GymBatchEnv, PluginParams
from sprlcli.contexts import Atoms, ContextSpace, Distribution, Empirical, Gaussian
from sprlcli.quiet import GYMNASIUM_ROBOTICS_NOTICES, dropping_lines

# gymnasium-robotics prints a notice about its Adroit envs on import; sprl uses none of them.
with dropping_lines("stderr", GYMNASIUM_ROBOTICS_NOTICES):
    from gymnasium_robotics.envs.fetch.pick_and_place import MujocoFetchPickAndPlaceEnv

ENV_ID = "FetchPickAndPlace-v4"  # the gymnasium id whose entry point is the base class
CUBE_XY_LOW = np.array([1.31, 0.72])
CUBE_XY_HIGH = np.array([1.37, 0.78])
GOAL_LOW = np.array([1.31, 0.87, 0.59])
GOAL_HIGH = np.array([1.37, 0.93, 0.65])
CUBE_WIDTH = 0.05  # edge length of object0 (half-size 0.025 in the Fetch XML)
HORIZON = 50  # (choice) the Fetch default; the learned policy needs ~13 steps from c = 0
GAMMA = 0.98  # (choice) the usual discount for Fetch tasks (HER)
STATE_SPEC = mujoco.mjtState.mjSTATE_INTEGRATION

ABOVE = 0.10  # the controller aligns this far above the cube
SWITCH_TOL = 0.01  # phase switch distance
U_MIN = 0.2  # lower bound on |u|
MAX_DEMO_STEPS = 300
FINGER_GEOMS = ("robot0:r_gripper_finger_link", "robot0:l_gripper_finger_link")
CUBE_GEOM = "object0"
CUBE_JOINT = "object0:joint"
N_PLACEMENT_TRIES = 100
MU1_STD = 0.01  # (choice) "negligible variance": 1e-4 as the point-mass mu1
EVAL_EPISODES = 20


# --------------------------------------------------------------------------- pure functions


def command(x_des: np.ndarray, x: np.ndarray) -> np.ndarray:
    """The demonstration's command law u = sign(d) max(0.2, |d|), d = x_des - x, per axis.

    d is in metres (as the paper writes it) and u in the action's units (one unit moves the
    mocap target 5 cm), clipped to the action box [-1, 1]; |u| >= 0.2 keeps the approach from
    slowing down near the target.
    """
    d = np.asarray(x_des, dtype=float) - np.asarray(x, dtype=float)
    return np.clip(np.sign(d) * np.maximum(U_MIN, np.abs(d)), -1.0, 1.0)


def flatten_observation(obs: dict[str, np.ndarray], context: float) -> np.ndarray:
    """[observation (25), desired_goal (3), c]: the achieved goal is observation[3:6]."""
    return np.concatenate([obs["observation"], obs["desired_goal"], [context]]).astype(np.float32)


def demo_contexts(n_states: int) -> np.ndarray:
    """c_t = t / T of the states s_0..s_T, shape (T + 1, 1)."""
    return np.linspace(0.0, 1.0, n_states)[:, None]


# --------------------------------------------------------------------------- simulator helpers


def get_state(model: mujoco.MjModel, data: mujoco.MjData) -> np.ndarray:
    state = np.empty(mujoco.mj_stateSize(model, STATE_SPEC))
    mujoco.mj_getState(model, data, state, STATE_SPEC)
    return state


def set_state(model: mujoco.MjModel, data: mujoco.MjData, state: np.ndarray) -> None:
    """Restore a full state; mj_forward then recomputes positions and contacts from it."""
    mujoco.mj_setState(model, data, state, STATE_SPEC)
    mujoco.mj_forward(model, data)


def geom_ids(model: mujoco.MjModel, names: tuple[str, ...]) -> np.ndarray:
    return np.array([mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, n) for n in names])


def touching(data: mujoco.MjData, geom: int, others: np.ndarray) -> bool:
    """Whether the active contacts (after mj_forward) pair ``geom`` with any of ``others``."""
    con = data.contact
    g1, g2 = np.asarray(con.geom1[: data.ncon]), np.asarray(con.geom2[: data.ncon])
    return bool(np.any(((g1 == geom) & np.isin(g2, others)) | ((g2 == geom) & np.isin(g1, others))))


def place_cube(model: mujoco.MjModel, data: mujoco.MjData, xy: np.ndarray) -> None:
    """Move the cube's free joint to ``xy`` (height and orientation kept, velocity zero)."""
    j = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, CUBE_JOINT)
    qa, va = model.jnt_qposadr[j], model.jnt_dofadr[j]
    data.qpos[qa : qa + 2] = xy
    data.qvel[va : va + 6] = 0.0


class PaperFetchPickAndPlaceEnv(MujocoFetchPickAndPlaceEnv):
    """``FetchPickAndPlace-v4`` with the paper's cube and goal ranges (nothing else changed).

    The original resets the cube at least 10 cm from the gripper; the paper's cube range lies
    under the gripper's initial position, so the cube is drawn from that range directly.
    """

    def _reset_sim(self) -> bool:
        mujoco.mj_resetData(self.model, self.data)
        self.data.time = self.initial_time
        self.data.qpos[:] = self.initial_qpos
        self.data.qvel[:] = self.initial_qvel
        place_cube(self.model, self.data, self.np_random.uniform(CUBE_XY_LOW, CUBE_XY_HIGH))
        mujoco.mj_forward(self.model, self.data)
        return True

    def _sample_goal(self) -> np.ndarray:
        return self.np_random.uniform(GOAL_LOW, GOAL_HIGH)


# --------------------------------------------------------------------------- demonstration


class ScriptedController:
    """The paper's hand-crafted controller, a four-phase state machine over Fetch observations.

    0 align: gripper open, move to 10 cm above the cube; 1 lower: to the cube's centre, so the
    cube is between the fingers; 2 close: no motion, close until the finger opening is within
    0.01 of the cube width; 3 carry: gripper closed, move to the goal. Each phase ends within
    ``SWITCH_TOL`` = 0.01 of its target; :meth:`act` returns None once the carry has ended.
    """

    def __init__(self) -> None:
        self.phase = 0

    def act(self, obs: dict[str, np.ndarray]) -> np.ndarray | None:
        o = obs["observation"]
        grip, cube, opening = o[:3], o[3:6], float(o[9] + o[10])
        while self.phase < 4:
            if self.phase == 2:
                if opening - CUBE_WIDTH <= SWITCH_TOL:
                    self.phase += 1
                    continue
                return np.array([0.0, 0.0, 0.0, -1.0])
            target = (cube + [0.0, 0.0, ABOVE], cube, None, obs["desired_goal"])[self.phase]
            assert target is not None  # phase 2 (close) has no target: it returned above
            if np.linalg.norm(target - grip) < SWITCH_TOL:
                self.phase += 1
                continue
            gripper = 1.0 if self.phase < 2 else -1.0
            return np.append(command(target, grip), gripper)
        return None


@dataclass(frozen=True)
class Demonstration:
    """tau_EXPERT at the steps t = 0..T: full simulator states and what the plots need.

    ``states`` (T + 1, state size) as ``mj_getState(mjSTATE_INTEGRATION)``; ``actions`` (T, 4)
    the commands that produced them; ``goal`` the goal of the recorded run; ``grip`` and
    ``cube`` (T + 1, 3) the gripper site and cube positions; ``success`` the env's success in
    the last state.
    """

    states: np.ndarray
    actions: np.ndarray
    goal: np.ndarray
    grip: np.ndarray
    cube: np.ndarray
    success: bool

    @property
    def length(self) -> int:
        return len(self.actions)

    @property
    def contexts(self) -> np.ndarray:
        return demo_contexts(len(self.states))


def run_controller(
    fetch: PaperFetchPickAndPlaceEnv, seed: int, max_steps: int = MAX_DEMO_STEPS
) -> Demonstration:
    """Reset ``fetch`` with ``seed`` (cube and goal drawn from their ranges) and record one
    closed-loop run of :class:`ScriptedController` until it finishes or ``max_steps``."""
    obs, _ = fetch.reset(seed=seed)
    ctrl = ScriptedController()
    states = [get_state(fetch.model, fetch.data)]
    grip, cube = [obs["observation"][:3].copy()], [obs["observation"][3:6].copy()]
    actions = []
    for _ in range(max_steps):
        a = ctrl.act(obs)
        if a is None:
            break
        obs, _, _, _, info = fetch.step(a)
        actions.append(a)
        states.append(get_state(fetch.model, fetch.data))
        grip.append(obs["observation"][:3].copy())
        cube.append(obs["observation"][3:6].copy())
    success = bool(fetch._is_success(obs["achieved_goal"], fetch.goal))
    return Demonstration(
        states=np.stack(states),
        actions=np.stack(actions) if actions else np.zeros((0, 4)),
        goal=fetch.goal.copy(),
        grip=np.stack(grip),
        cube=np.stack(cube),
        success=success,
    )


@lru_cache(maxsize=8)
def demonstration(seed: int) -> Demonstration:
    """The recorded demonstration of ``seed`` (recorded once per process and seed)."""
    fetch = PaperFetchPickAndPlaceEnv()
    try:
        demo = run_controller(fetch, seed)
    finally:
        fetch.close()
    for arr in (demo.states, demo.actions, demo.goal, demo.grip, demo.cube):
        arr.flags.writeable = False
    return demo


def demonstration_statistics(n_runs: int = 100, seed: int = 0) -> dict[str, float]:
    """Length and success of the scripted controller over ``n_runs`` randomised runs.

    Closed loop: the controller reacts to each run's cube and goal. Open loop: the actions of
    the recorded demonstration of ``seed`` replayed from c = 0 of the curriculum env (cube and
    goal re-randomised, as an agent would meet them), i.e. how well tau_EXPERT itself
    transfers. Seeds of the runs are ``seed + 1 .. seed + n_runs``.
    """
    fetch = PaperFetchPickAndPlaceEnv()
    runs = [run_controller(fetch, seed + 1 + i) for i in range(n_runs)]
    fetch.close()
    demo = demonstration(seed)
    env = PickAndPlaceEnv(demo_seed=seed, horizon=MAX_DEMO_STEPS)
    replay_success = []
    for i in range(n_runs):
        env.reset(seed=seed + 1 + i, options={"context": np.array([0.0])})
        ok = False
        for a in demo.actions:
            _, _, term, _, info = env.step(a)
            ok = ok or bool(info["is_success"])
            if term:
                break
        replay_success.append(ok)
    env.close()
    lengths = np.array([r.length for r in runs])
    return {
        "demo_length": float(demo.length),
        "demo_success": float(demo.success),
        "closed_loop_length_mean": float(lengths.mean()),
        "closed_loop_length_min": float(lengths.min()),
        "closed_loop_length_max": float(lengths.max()),
        "closed_loop_success_rate": float(np.mean([r.success for r in runs])),
        "open_loop_success_rate": float(np.mean(replay_success)),
    }


# --------------------------------------------------------------------------- the env


class PickAndPlaceEnv(gym.Env):
    """Fetch pick-and-place starting in the demonstration state tau(c).

    ``reset(options={"context": c})`` snaps c to the nearest recorded c_t and restores s_t
    exactly; ``options["goal"]`` may fix the goal (tests), otherwise it is drawn from its
    range. Without a context one is drawn uniformly from the recorded ones. Observation:
    [observation (25), desired_goal (3), c]; reward: the original sparse -1 / 0;
    ``info["is_success"]`` the original success; terminated on success. With
    ``render_mode="rgb_array"``, :meth:`render` returns the Fetch env's own MuJoCo camera image
    (offscreen: ``MUJOCO_GL=egl`` on a machine without a display, see ``sprl_envs._headless``).
    """

    # The Fetch env's control step: 20 substeps of 2 ms.
    metadata = {"render_modes": ["rgb_array"], "render_fps": 25}

    def __init__(
        self, demo_seed: int = 0, horizon: int = HORIZON, render_mode: str | None = None
    ) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode {render_mode!r}: allowed: {self.metadata['render_modes']}"
            )
        self.render_mode = render_mode
        self.fetch = PaperFetchPickAndPlaceEnv(render_mode=render_mode)
        self.demo = demonstration(demo_seed)
        self.horizon = horizon
        self.contexts = self.demo.contexts
        self.action_space = self.fetch.action_space
        low = np.full(29, -np.inf, dtype=np.float32)
        high = np.full(29, np.inf, dtype=np.float32)
        low[-1], high[-1] = 0.0, 1.0
        self.observation_space = gym.spaces.Box(low, high, dtype=np.float32)
        m = self.fetch.model
        self._cube_geom = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, CUBE_GEOM)
        self._finger_geoms = geom_ids(m, FINGER_GEOMS)
        robot_bodies = [b for b in range(m.nbody) if m.body(b).name.startswith("robot0:")]
        self._robot_geoms = np.flatnonzero(np.isin(m.geom_bodyid, robot_bodies))
        self._context = 0.0
        self._t = 0

    def cube_in_gripper(self) -> bool:
        """Whether the cube touches a finger (MjData.contact, after mj_forward)."""
        return touching(self.fetch.data, self._cube_geom, self._finger_geoms)

    def _randomise_cube(self) -> None:
        """Redraw the cube's xy until it does not overlap the robot (else keep it)."""
        m, d = self.fetch.model, self.fetch.data
        j = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, CUBE_JOINT)
        qa = m.jnt_qposadr[j]
        recorded = d.qpos[qa : qa + 2].copy()
        for _ in range(N_PLACEMENT_TRIES):
            place_cube(m, d, self.np_random.uniform(CUBE_XY_LOW, CUBE_XY_HIGH))
            mujoco.mj_forward(m, d)
            if not touching(d, self._cube_geom, self._robot_geoms):
                return
        place_cube(m, d, recorded)
        mujoco.mj_forward(m, d)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        options = options or {}
        c = options.get("context")
        if c is None:
            i = int(self.np_random.integers(len(self.contexts)))
        else:
            t = context_array(c, 1, "sprl/PickAndPlace-v0", "the demonstration time t")[0]
            i = int(np.argmin(np.abs(self.contexts[:, 0] - t)))
        self._context = float(self.contexts[i, 0])
        set_state(self.fetch.model, self.fetch.data, self.demo.states[i])
        if not self.cube_in_gripper():
            self._randomise_cube()
        goal = options.get("goal")
        self.fetch.goal = (
            self.np_random.uniform(GOAL_LOW, GOAL_HIGH)
            if goal is None
            else np.asarray(goal, dtype=float).copy()
        )
        self._t = 0
        obs = self.fetch._get_obs()
        success = bool(self.fetch._is_success(obs["achieved_goal"], self.fetch.goal))
        return flatten_observation(obs, self._context), {"is_success": success, "demo_index": i}

    def step(self, action: np.ndarray):
        obs, reward, _, _, info = self.fetch.step(np.asarray(action, dtype=np.float32))
        self._t += 1
        success = bool(info["is_success"])
        truncated = self._t >= self.horizon and not success
        return (
            flatten_observation(obs, self._context),
            float(reward),
            success,
            truncated,
            {"is_success": success},
        )

    def render(self) -> np.ndarray | None:
        """The Fetch camera's frame, (480, 480, 3) uint8, when ``render_mode="rgb_array"``."""
        if self.render_mode is None:
            return None
        return self.fetch.render()

    def close(self) -> None:
        self.fetch.close()


# --------------------------------------------------------------------------- the plugin


class PickAndPlaceParams(PluginParams):
    """Which recorded demonstration tau_EXPERT the contexts index."""

    demo_seed: int = Field(
        0, description="seed of the cube and goal of the one recorded demonstration tau_EXPERT"
    )


# The paper's Tables 1 to 3, pick-and-place row; J per context by a sliding window of successes.
_WINDOW = {"kind": "window", "value": "success"}
_CURRICULUM_DEFAULTS: dict[str, dict[str, Any]] = {
    "g_sprl": {"delta": 0.5, "epsilon": 0.5, "estimator": _WINDOW},
    "np_sprl": {"delta": 0.5, "epsilon": 0.5, "estimator": _WINDOW},
    "wb_sprl": {"delta": 0.5, "epsilon": 0.13, "delta_h": 0.8, "estimator": _WINDOW},
    "currot": {"delta": 0.5, "epsilon": 0.13, "estimator": _WINDOW},
    "alp_gmm": {"p_rand": 0.2, "n_rollout": 50, "s_buffer": 500},
    "goal_gan": {"delta_noise": 0.1, "n_rollout": 50, "p_success": 0.2},
    "acl": {"eta": 0.05, "eps": 0.05},
    "plr": {"rho": 0.3, "beta": 0.45, "p": 0.7},
    "vds": {"lr": 5e-4, "n_ep": 10, "n_batch": 40},
}


_ARCH = {"net_arch": [128, 128, 128], "activation_fn": "tanh"}
_AGENT_DEFAULTS: dict[str, dict[str, Any]] = {
    "sac": {
        # One gradient step per 5 env steps (the paper): sprl's SAC defaults gradient_steps
        # to n_envs, since SB3 counts train_freq in vectorised steps.
        "train_freq": 5,
        "batch_size": 512,
        "buffer_size": 100_000,
        "learning_rate": 3e-4,
        "policy_kwargs": _ARCH,
    },
    "ppo": {"policy_kwargs": _ARCH},
}


class PickAndPlacePlugin(EnvPlugin):
    """Start-state curriculum over one Fetch pick-and-place demonstration, c in [0, 1].

    Targets: mu1 = N(0, 0.01^2) (narrow Gaussian at c = 0, truncated to [0, 1]); mu2 = a Dirac
    at c = 0 (exp(-1000) on every other support point). Initial curriculum: uniform over the
    last 4 demonstration states (particle and grid methods), N(1, 0.05^2) for G-SPRL.
    """

    api_version = API_VERSION
    agent_table = _AGENT_DEFAULTS
    curriculum_table = _CURRICULUM_DEFAULTS
    Params = PickAndPlaceParams
    params: PickAndPlaceParams  # what EnvPlugin.__init__ stores: the validated Params
    gamma = GAMMA
    horizon = HORIZON
    default_agent = "sac"
    default_target = "mu1"
    n_step = 3000
    n_offset = 25

    def __init__(self, params: PickAndPlaceParams) -> None:
        super().__init__(params)
        self.demo = demonstration(params.demo_seed)
        self._space = ContextSpace(
            np.array([0.0]), np.array([1.0]), ("demo_time",), support=self.demo.contexts
        )

    @property
    def context_space(self) -> ContextSpace:
        return self._space

    def targets(self) -> dict[str, Distribution]:
        return {
            "mu1": Gaussian([0.0], [[MU1_STD**2]], [0.0], [1.0]),
            "mu2": Atoms(np.array([[0.0]])),
        }

    def initial_distribution(self, family: str) -> Distribution:
        if family == "gaussian":
            return Gaussian([1.0], [[0.05**2]], [0.0], [1.0])
        return Empirical(self.demo.contexts[-4:])

    def make_batch(self, n_envs: int, seed: int) -> GymBatchEnv:
        envs = [PickAndPlaceEnv(demo_seed=self.params.demo_seed) for _ in range(n_envs)]
        return GymBatchEnv(envs, seed)

    def make_env(self, render_mode: str | None = None) -> gym.Env:
        """One :class:`PickAndPlaceEnv` (it truncates at the horizon itself)."""
        return PickAndPlaceEnv(demo_seed=self.params.demo_seed, render_mode=render_mode)

    def evaluation(self) -> EvalProtocol:
        return EvalProtocol(
            episodes=EVAL_EPISODES,
            contexts=np.zeros((EVAL_EPISODES, 1)),
            primary="success_rate",
        )

    def render(self, path: str, contexts: np.ndarray | None = None, title: str = "") -> None:
        """The demonstration's gripper and cube xyz over c, with ``contexts`` as a histogram."""
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        c = self.demo.contexts[:, 0]
        fig, (ax, axh) = plt.subplots(
            2, 1, figsize=(6, 5), sharex=True, gridspec_kw={"height_ratios": [3, 1]}
        )
        for k, (axis, color) in enumerate(zip("xyz", ("C0", "C1", "C2"), strict=True)):
            ax.plot(c, self.demo.grip[:, k], color=color, label=f"gripper {axis}")
            ax.plot(c, self.demo.cube[:, k], color=color, ls="--", label=f"cube {axis}")
            ax.axhline(self.demo.goal[k], color=color, ls=":", lw=0.8)
        ax.set_ylabel("position [m] (dotted: goal)")
        ax.legend(ncol=3, fontsize=7, loc="center right")
        ax.set_title(title or f"pick-and-place demonstration (T = {self.demo.length})")
        if contexts is not None and len(contexts):
            idx = np.argmin(np.abs(np.asarray(contexts).reshape(-1, 1) - c[None]), axis=1)
            counts = np.bincount(idx, minlength=len(c)) / len(idx)
            axh.bar(c, counts, width=0.8 / max(len(c) - 1, 1), color="k")
        axh.set_xlabel("context c = t / T")
        axh.set_ylabel("p(c)")
        axh.set_xlim(-0.02, 1.02)
        fig.tight_layout()
        fig.savefig(path, dpi=100)
        plt.close(fig)
