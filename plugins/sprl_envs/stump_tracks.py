"""TeachMyAgent stump tracks on gymnasium's Box2D BipedalWalker (paper, section 6).

A context ``c = (h, spacing)`` sets the mean stump height ``h`` (in terrain steps of 14/30
world units) and the gap ``spacing`` (world units) between stumps. The track is the
"old classic" bipedal walker of TeachMyAgent, which is gymnasium's ``BipedalWalker`` body
unchanged; only the terrain generator differs:

* a flat start pad of 20 terrain steps, then
* alternately a stump, one terrain step wide and ``max(0.05, N(h, 0.1))`` terrain steps
  high, and a flat gap of ``max(0.01, spacing)`` world units, until the track ends
  (200 terrain steps).

The observation is the walker's 24-D BipedalWalker observation *without* the context, the
action the 4 motor commands, the reward BipedalWalker's (forward progress, head-angle and
torque costs, -100 on a fall), and an episode lasts at most 2000 steps.

Evaluation follows TeachMyAgent: the fixed 10 x 10 grid ``linspace(0, 3, 10) x
linspace(0, 6, 10)`` (the same in every task-space variant), a deterministic policy, and
"% mastered", the share of test tasks whose episodic return exceeds 230.
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from types import ModuleType
from typing import TYPE_CHECKING, Any, Literal

import gymnasium as gym
import numpy as np
from gymnasium.utils import EzPickle
from pydantic import Field

from sprlcli.api import API_VERSION, EnvPlugin, EvalProtocol, GymBatchEnv, PluginParams
from sprlcli.contexts import ContextSpace, Distribution, Gaussian, Uniform, as_context


def _load_bipedal_walker() -> ModuleType:
    """gymnasium's ``bipedal_walker`` module, with or without pygame.

    ``gymnasium.envs.box2d/__init__`` imports CarRacing, which needs pygame (rendering only);
    ``bipedal_walker.py`` itself does not, so without pygame it is loaded from its file.
    """
    try:
        from gymnasium.envs.box2d import bipedal_walker

        return bipedal_walker
    except gym.error.DependencyNotInstalled:
        pass
    name = "gymnasium.envs.box2d.bipedal_walker"
    if name in sys.modules:
        return sys.modules[name]
    path = Path(gym.__file__).parent / "envs" / "box2d" / "bipedal_walker.py"
    spec = importlib.util.spec_from_file_location(name, path)
    # A .py path always gets a spec with a source loader.
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


_bw = _load_bipedal_walker()
if TYPE_CHECKING:
    # The checker reads the class from its module; at run time it comes from _bw, which also
    # loads without pygame.
    from gymnasium.envs.box2d.bipedal_walker import BipedalWalker
else:
    BipedalWalker = _bw.BipedalWalker
TERRAIN_HEIGHT = _bw.TERRAIN_HEIGHT
TERRAIN_LENGTH = _bw.TERRAIN_LENGTH
TERRAIN_STARTPAD = _bw.TERRAIN_STARTPAD
TERRAIN_STEP = _bw.TERRAIN_STEP
TERRAIN_GRASS = _bw.TERRAIN_GRASS

HORIZON = 2000
MASTERY_THRESHOLD = 230.0
STUMP_HEIGHT_STD = 0.1  # TeachMyAgent's fixed std of a stump's height, in terrain steps
MIN_STUMP_HEIGHT = 0.05  # terrain steps; a stump never vanishes, it floors at this height
MIN_SPACING = 0.01  # world units; TeachMyAgent's floor on the gap
TRACK_END_X = TERRAIN_LENGTH * TERRAIN_STEP
STARTPAD_END_X = TERRAIN_STARTPAD * TERRAIN_STEP
FINISH_X = (TERRAIN_LENGTH - TERRAIN_GRASS) * TERRAIN_STEP  # the episode ends past this x

CONTEXT_NAMES = ("stump_height", "spacing")
# The three task spaces of TeachMyAgent's "no expert knowledge" setting: (low, high).
VARIANT_BOXES: dict[str, tuple[tuple[float, float], tuple[float, float]]] = {
    "default": ((0.0, 0.0), (3.0, 6.0)),
    "mostly_unfeasible": ((0.0, 0.0), (9.0, 6.0)),
    "mostly_trivial": ((-3.0, 0.0), (3.0, 6.0)),
}
TEST_GRID_BOX = VARIANT_BOXES["default"]

_GROUND_COLOR = (76, 204, 76)
_GROUND_FILL = (102, 153, 76)
_STUMP_COLORS = ((255, 255, 255), (153, 153, 153))


# --------------------------------------------------------------------------- pure functions


def stump_layout(
    h: float,
    spacing: float,
    rng: np.random.Generator,
    start_x: float = STARTPAD_END_X,
    end_x: float = TRACK_END_X,
    step: float = TERRAIN_STEP,
) -> tuple[np.ndarray, np.ndarray]:
    """Left edges (world units) and heights (terrain steps) of the stumps of one track.

    Stumps of width ``step`` start at ``start_x`` and repeat every ``step + spacing`` while
    their left edge lies before ``end_x``; heights are ``max(0.05, N(h, 0.1))``.
    """
    pitch = step + max(MIN_SPACING, float(spacing))
    n = int(np.ceil((end_x - start_x) / pitch))
    xs = start_x + pitch * np.arange(n)
    heights = np.maximum(MIN_STUMP_HEIGHT, rng.normal(float(h), STUMP_HEIGHT_STD, size=n))
    return xs, heights


def ground_vertices_x(stump_x: np.ndarray, end_x: float, step: float = TERRAIN_STEP) -> np.ndarray:
    """x of the flat ground's edge vertices: 0, the start pad's end, both sides of every
    stump, and ``end_x``; duplicates (a stump starting at the pad's end) are dropped."""
    sides = np.stack([stump_x, stump_x + step], axis=1).reshape(-1)
    x = np.concatenate([[0.0, STARTPAD_END_X], sides[sides < end_x], [end_x]])
    return x[np.concatenate([[True], np.diff(x) > 1e-9])]


def stump_test_grid(n: int = 10) -> np.ndarray:
    """TeachMyAgent's fixed test set: ``linspace(0, 3, n) x linspace(0, 6, n)``, (n*n, 2).

    The height varies fastest, as in TeachMyAgent's cartesian product.
    """
    (lo_h, lo_s), (hi_h, hi_s) = TEST_GRID_BOX
    hs = np.linspace(lo_h, hi_h, n)
    ss = np.linspace(lo_s, hi_s, n)
    return np.stack([np.tile(hs, n), np.repeat(ss, n)], axis=1)


def percent_mastered(returns: np.ndarray, threshold: float = MASTERY_THRESHOLD) -> float:
    """Percentage (0 to 100) of test tasks whose episodic return is strictly above ``threshold``.

    ``returns`` holds one (undiscounted) episodic return per test task. The share used as the
    evaluation's ``mastered`` metric is this value divided by 100.
    """
    r = np.asarray(returns, dtype=float).reshape(-1)
    if r.size == 0:
        raise ValueError("percent_mastered needs at least one return")
    if not np.all(np.isfinite(r)):
        raise ValueError("percent_mastered got a non-finite return")
    return float(100.0 * np.mean(r > threshold))


def _as_context(c: Any) -> np.ndarray:
    arr = as_context(c, 2)
    if arr is None:
        raise ValueError(f"a stump-tracks context is (stump_height, spacing), got {c!r}")
    return arr


# --------------------------------------------------------------------------- the env


class StumpTracksEnv(BipedalWalker):
    """BipedalWalker on a stump track; the context comes through ``reset(options=...)``.

    ``reset(options={"context": (h, spacing)})`` builds that track; without a context one is
    drawn uniformly from ``[context_low, context_high]``. The terrain (stump heights) and
    the walker's initial push come from ``self.np_random``, so the same seed and context
    give the same track. ``info["is_success"]`` is ``True`` only on the last step of an
    episode (terminated or truncated) whose return exceeds 230, else ``False``. With
    ``render_mode="rgb_array"``, :meth:`render` is BipedalWalker's own Box2D drawing (pygame,
    the ``video`` extra), scrolling with the walker.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 50}

    def __init__(
        self,
        context_low: tuple[float, float] = VARIANT_BOXES["default"][0],
        context_high: tuple[float, float] = VARIANT_BOXES["default"][1],
        max_episode_steps: int = HORIZON,
        render_mode: str | None = None,
    ) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode {render_mode!r}: allowed: {self.metadata['render_modes']}"
            )
        super().__init__(render_mode=render_mode, hardcore=False)
        EzPickle.__init__(self, context_low, context_high, max_episode_steps, render_mode)
        self.context_low = np.asarray(context_low, dtype=float)
        self.context_high = np.asarray(context_high, dtype=float)
        lo, hi = self.context_low, self.context_high
        if (
            lo.shape != (2,)
            or hi.shape != (2,)
            or not np.all(np.isfinite([lo, hi]))
            or np.any(hi < lo)
        ):
            raise ValueError(
                f"sprl/StumpTracks-v0: context_low={context_low!r}, context_high="
                f"{context_high!r} are not a box of (stump_height, spacing): two finite numbers "
                "each, low <= high."
            )
        self.max_episode_steps = int(max_episode_steps)
        self.context = np.zeros(2)
        self.stump_x = np.zeros(0)
        self.stump_heights = np.zeros(0)
        self._elapsed = 0
        self._return = 0.0

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        # Seed first: a context drawn here must come from the freshly seeded np_random.
        gym.Env.reset(self, seed=seed)
        if options is not None and options.get("context") is not None:
            self.context = _as_context(options["context"])
        else:
            self.context = self.np_random.uniform(self.context_low, self.context_high)
        obs, _ = super().reset(seed=None, options=None)
        # BipedalWalker.reset takes one zero-action step to build its observation; that step
        # is not part of the episode.
        self._elapsed = 0
        self._return = 0.0
        return obs, {"context": self.context.copy()}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        obs, reward, terminated, _, info = super().step(action)
        reward = float(reward)
        self._elapsed += 1
        self._return += reward
        truncated = (not terminated) and self._elapsed >= self.max_episode_steps
        info["is_success"] = bool((terminated or truncated) and self._return > MASTERY_THRESHOLD)
        return obs, reward, bool(terminated), bool(truncated), info

    def render(self) -> np.ndarray | None:
        """The current frame, (400, 600, 3) uint8, when ``render_mode="rgb_array"``."""
        if self.render_mode is not None and importlib.util.find_spec("pygame") is None:
            raise gym.error.DependencyNotInstalled(
                "stump tracks render with pygame, which is not installed: "
                "pip install 'sprl[video]' (or pip install pygame)"
            )
        return super().render()

    # BipedalWalker.reset calls these two hooks; the walker body is inherited unchanged.
    def _generate_terrain(self, hardcore: bool) -> None:
        del hardcore
        y = TERRAIN_HEIGHT
        xs, heights = stump_layout(self.context[0], self.context[1], self.np_random)
        ground_end = max(TRACK_END_X, float(xs[-1] + TERRAIN_STEP))

        self.terrain = []
        # The ground is split into edges at the stumps' sides as in TeachMyAgent: Box2D's
        # contacts (and the legs' contact flags) change where a foot crosses an edge vertex.
        ground = self.world.CreateStaticBody()
        ground_x = ground_vertices_x(xs, ground_end)
        # Reusing BipedalWalker's fixture defs (friction 2.5, category 1) is several times
        # faster than pybox2d's keyword constructors.
        for x0, x1 in zip(ground_x[:-1].tolist(), ground_x[1:].tolist(), strict=True):
            self.fd_edge.shape.vertices = [(x0, y), (x1, y)]
            ground.CreateFixture(self.fd_edge)
        ground.color1 = ground.color2 = _GROUND_COLOR
        self.terrain.append(ground)

        stumps = self.world.CreateStaticBody()
        for x, hgt in zip(xs.tolist(), heights.tolist(), strict=True):
            top = y + hgt * TERRAIN_STEP
            x1 = x + TERRAIN_STEP
            self.fd_polygon.shape.vertices = [(x, y), (x1, y), (x1, top), (x, top)]
            stumps.CreateFixture(self.fd_polygon)
        stumps.color1, stumps.color2 = _STUMP_COLORS
        self.terrain.append(stumps)

        self.stump_x, self.stump_heights = xs, heights
        self.terrain_x = [0.0, ground_end]
        self.terrain_y = [y, y]
        self.terrain_poly = [
            ([(0.0, y), (ground_end, y), (ground_end, 0.0), (0.0, 0.0)], _GROUND_FILL)
        ]

    def _generate_clouds(self) -> None:
        self.cloud_poly = []


# --------------------------------------------------------------------------- drawing


def draw_world(ax: Any, env: StumpTracksEnv) -> None:
    """Draw the env's Box2D world (ground, stumps, walker) on a matplotlib axis."""
    from matplotlib.patches import Polygon

    y = TERRAIN_HEIGHT
    xmax = env.terrain_x[-1]
    ax.add_patch(
        Polygon(
            [(0, 0), (xmax, 0), (xmax, y), (0, y)], closed=True, fc=np.divide(_GROUND_FILL, 255)
        )
    )
    ax.set_facecolor((215 / 255, 215 / 255, 1.0))
    # drawlist holds the bodies themselves: world.bodies hands out fresh SWIG proxies that
    # lack the colours set on ours.
    for body in env.drawlist:
        c1 = np.divide(body.color1, 255.0)
        c2 = np.divide(body.color2, 255.0)
        for fixture in body.fixtures:
            verts = [body.transform * v for v in fixture.shape.vertices]
            if len(verts) > 2:
                ax.add_patch(Polygon(verts, closed=True, fc=c1, ec=c2, lw=0.6))
            else:
                (x0, y0), (x1, y1) = verts
                ax.plot([x0, x1], [y0, y1], color=c1, lw=1.0)
    ax.axvline(STARTPAD_END_X, color="0.4", lw=0.5, ls=":")
    ax.axvline(FINISH_X, color="tab:red", lw=0.8, ls="--")
    ax.set_xlim(0, xmax)
    top = y + float(np.max(env.stump_heights, initial=0.0)) * TERRAIN_STEP
    assert env.hull is not None  # BipedalWalker creates it at reset; only reset envs are drawn
    ax.set_ylim(0, max(top, env.hull.position[1]) + 1.5)
    ax.set_aspect("equal")
    ax.set_xlabel("x (world units)")


# --------------------------------------------------------------------------- plugin

# delta 160 and delta_H 270 are on the scale of the undiscounted return (mastery is > 230),
# so every J(pi, c) estimate uses "return", not the discounted return.
_RETURN = {"value": "return"}
_CURRICULUM_DEFAULTS: dict[str, dict[str, Any]] = {
    # The paper's Table 1, stump-tracks row (no eps_KL is given for G-SPRL: its default stays).
    "wb_sprl": {"delta": 160.0, "epsilon": 0.25, "delta_h": 270.0, "estimator": _RETURN},
    "g_sprl": {"delta": 160.0, "estimator": _RETURN},
    # TeachMyAgent's ALP-GMM: random_task_ratio .2, fit_rate 250, on the episodic reward.
    "alp_gmm": {"p_rand": 0.2, "n_rollout": 250, "s_buffer": 500, "value": "return"},
}


class StumpTracksParams(PluginParams):
    """Parameters of the stump-tracks env plugin."""

    # default= by keyword: the checker reads a positional default as a required field.
    variant: Literal["default", "mostly_unfeasible", "mostly_trivial"] = Field(
        default="default",
        description=(
            "Task space of the context c = (h, spacing): default [0, 3] x [0, 6], "
            "mostly_unfeasible [0, 9] x [0, 6], mostly_trivial [-3, 3] x [0, 6]."
        ),
    )


# TeachMyAgent's SAC student. Plain data (YAML-able): the agent adapter maps the activation
# name "relu" to torch.nn.ReLU.
_AGENT_DEFAULTS: dict[str, dict[str, Any]] = {
    "sac": {
        "policy_kwargs": {"net_arch": [400, 300], "activation_fn": "relu"},
        "learning_rate": 1e-3,
        "ent_coef": 0.005,
        "batch_size": 1000,
        "buffer_size": 2_000_000,
        "gamma": 0.99,
        "learning_starts": 10_000,
    }
}


class StumpTracksPlugin(EnvPlugin):
    """TeachMyAgent stump tracks: context (mean stump height h, spacing), target uniform."""

    api_version = API_VERSION
    agent_table = _AGENT_DEFAULTS
    curriculum_table = _CURRICULUM_DEFAULTS
    Params = StumpTracksParams
    params: StumpTracksParams  # what EnvPlugin.__init__ stores: the validated Params
    gamma = 0.99
    horizon = HORIZON
    default_agent = "sac"
    default_target = "uniform"
    # The paper updates every 50 episodes (about 54k steps on average: 370 updates in 20M
    # steps); the loop counts steps, and 20000 keeps early updates (short falling episodes)
    # frequent.
    n_step = 20000
    n_offset = 0

    def __init__(self, params: PluginParams | None = None) -> None:
        super().__init__(params if params is not None else StumpTracksParams())
        low, high = VARIANT_BOXES[self.params.variant]
        self._space = ContextSpace(low=np.array(low), high=np.array(high), names=CONTEXT_NAMES)

    @property
    def context_space(self) -> ContextSpace:
        return self._space

    def targets(self) -> dict[str, Distribution]:
        # Only the task spaces inside this variant's box: a target outside it would be piled up
        # on the box's edge by the loop's projection, i.e. silently be another target.
        low, high = self._space.low, self._space.high
        named = {
            name: Uniform(lo, hi)
            for name, (lo, hi) in VARIANT_BOXES.items()
            if np.all(np.asarray(lo) >= low) and np.all(np.asarray(hi) <= high)
        }
        return {"uniform": Uniform(low, high), **named}

    def initial_distribution(self, family: str) -> Distribution:
        low, high = self._space.low, self._space.high
        if family == "particles":
            return Uniform(low, high)
        if family == "gaussian":
            # Centred, std a quarter of each range (about 95% of the mass inside the box).
            std = (high - low) / 4.0
            return Gaussian((low + high) / 2.0, np.diag(std**2), low=low, high=high)
        raise ValueError(f"unknown initial distribution family {family!r}")

    def make_env(self, render_mode: str | None = None) -> StumpTracksEnv:
        """One env whose default contexts are drawn from this plugin's task space."""
        low, high = tuple(self._space.low), tuple(self._space.high)
        return StumpTracksEnv(low, high, HORIZON, render_mode=render_mode)

    def make_batch(self, n_envs: int, seed: int) -> GymBatchEnv:
        return GymBatchEnv([self.make_env() for _ in range(n_envs)], seed)

    def evaluation(self) -> EvalProtocol:
        grid = stump_test_grid()
        return EvalProtocol(
            episodes=len(grid),
            contexts=grid,
            deterministic=True,
            primary="mastered",
            mastery_threshold=MASTERY_THRESHOLD,
        )

    def render(self, path: str, contexts: np.ndarray | None = None, title: str = "") -> None:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        if contexts is None:
            c = (self._space.low + self._space.high) / 2.0
            note = "box centre"
        else:
            cs = np.atleast_2d(np.asarray(contexts, dtype=float))
            c = cs[0]
            note = f"first of {len(cs)} contexts"
        env = self.make_env()
        try:
            env.reset(seed=0, options={"context": c})
            fig = Figure(figsize=(16, 2.8), dpi=120)
            FigureCanvasAgg(fig)
            ax = fig.add_subplot(1, 1, 1)
            draw_world(ax, env)
            head = f"{title}: " if title else ""
            ax.set_title(
                f"{head}stump tracks, h = {c[0]:.2f}, spacing = {c[1]:.2f} ({note}); "
                f"{len(env.stump_x)} stumps",
                fontsize=9,
            )
            fig.savefig(path, bbox_inches="tight")
        finally:
            env.close()
