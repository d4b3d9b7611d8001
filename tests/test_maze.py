"""The MuJoCo maze: walls hold, every corridor is reachable, targets and batching as specified."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from sprl_envs.maze import (
    GOAL_RADIUS,
    HORIZON,
    MazeBatchEnv,
    MazeEnv,
    MazePlugin,
    action_to_ctrl,
    load_model,
    make_env,
    union_area,
    wall_boxes,
)

from sprlcli.api import GymBatchEnv
from sprlcli.contexts import Gaussian, Uniform
from sprlcli.registry import check_contract

# Soft contacts: on impact at full speed the sphere sinks into a wall by at most about one
# substep's travel, v_max dt = 0.03 (measured 0.029); at rest under the largest force < 1e-3.
PEN_TOL = 0.03
REST_TOL = 2e-3


@pytest.fixture(scope="module")
def plugin() -> MazePlugin:
    return MazePlugin(MazePlugin.Params())


def wall_overlap(plugin: MazePlugin, pos: np.ndarray) -> np.ndarray:
    """How deep (n,) the sphere at centres ``pos`` (n, 2) overlaps the nearest wall box
    (<= 0: no contact); the boxes are read from the model, the radius is the paper's 0.15."""
    lo, hi = wall_boxes(plugin.model)
    nearest = np.clip(pos[:, None], lo[None], hi[None])
    dist = np.linalg.norm(pos[:, None] - nearest, axis=-1)  # 0 inside a box
    return (0.15 - dist).max(axis=1)


def in_spec_free_space(pos: np.ndarray, tol: float) -> np.ndarray:
    """The paper's free space [-1, 13]^2 minus (1, 11)^2, written out independently of the XML.

    Near the inner block's convex corners the round sphere can go up to 0.15 (1 - 1/sqrt 2)
    = 0.044 into (1, 11)^2, so callers checking physics pass that as part of ``tol``.
    """
    in_outer = np.all((pos >= -1 - tol) & (pos <= 13 + tol), axis=-1)
    in_inner = np.all((pos > 1 + tol) & (pos < 11 - tol), axis=-1)
    return in_outer & ~in_inner


def run_batch(batch: MazeBatchEnv, actions_fn, n_steps: int, starts: np.ndarray | None = None):
    """Step a batch (goals far outside, so nothing terminates); returns positions (T, n, 2)."""
    n = batch.num_envs
    batch.reset(np.arange(n), np.full((n, 2), 100.0))
    if starts is not None:
        for d, s in zip(batch.datas, starts, strict=True):
            d.qpos[:] = s
    traj = []
    for t in range(n_steps):
        batch.step(actions_fn(t))
        traj.append(np.array([d.qpos.copy() for d in batch.datas]))
    return np.array(traj)


# ------------------------------------------------------------------------------ geometry


def test_free_region_matches_the_paper(plugin):
    reg = plugin.region
    assert reg.area == pytest.approx(14**2 - 10**2)
    free = np.array([[0, 0], [-1, -1], [13, 13], [-1, 6], [12, 6], [6, 12.9], [1, 1], [11, 5]])
    blocked = np.array([[6, 6], [1.05, 6], [6, 10.95], [-1.1, 0], [13.1, 5], [-2.5, 14], [14, 14]])
    assert reg.contains(free).all()
    assert not reg.contains(blocked).any()
    rng = np.random.default_rng(0)
    c = rng.uniform(-3, 15, size=(20000, 2))
    np.testing.assert_array_equal(reg.contains(c), in_spec_free_space(c, tol=0.0))


def test_union_area_exact_on_overlaps():
    lo = np.array([[0.0, 0.0], [1.0, 1.0], [5.0, 5.0]])
    hi = np.array([[2.0, 2.0], [3.0, 3.0], [9.0, 9.0]])
    # 4 + 4 - 1 overlap, the third clipped to [5, 6]^2
    assert union_area(lo, hi, np.zeros(2), np.full(2, 6.0)) == pytest.approx(8.0)


# ------------------------------------------------------------------------------ walls hold


def test_max_pushes_in_every_direction_never_cross_walls(plugin):
    angles = np.arange(8) * np.pi / 4
    dirs = np.stack([np.cos(angles), np.sin(angles)], axis=1)
    # one start in each corridor, each pushed in all 8 directions for 300 steps
    starts = np.array([[0.0, 0.0], [6.0, 0.0], [12.0, 6.0], [6.0, 12.0], [0.0, 6.0]])
    s = np.repeat(starts, len(dirs), axis=0)
    a = np.tile(dirs, (len(starts), 1))
    batch = MazeBatchEnv(len(s), seed=0, model=plugin.model)
    traj = run_batch(batch, lambda t: a, 300, starts=s)
    flat = traj.reshape(-1, 2)
    assert wall_overlap(plugin, flat).max() <= PEN_TOL
    assert in_spec_free_space(flat, tol=PEN_TOL + 0.045).all()
    final = traj[-1]
    assert wall_overlap(plugin, final).max() <= REST_TOL
    # pushes do arrive at the walls: every outer face and every inner face is touched
    for axis, value in [(0, -1), (0, 13), (1, -1), (1, 13), (0, 1), (0, 11), (1, 1), (1, 11)]:
        assert np.any(np.abs(final[:, axis] - value) < REST_TOL), (axis, value)


def test_pushing_into_corners_holds(plugin):
    # outer concave corners and the inner block's convex corners, pushed diagonally
    starts = np.array(
        [[0, 0], [12, 0], [12, 12], [0, 12], [-0.5, -0.5], [12.5, -0.5], [12.5, 12.5], [-0.5, 12.5]]
    )
    a = np.array(
        [[-1, -1], [1, -1], [1, 1], [-1, 1], [1, 1], [-1, 1], [-1, -1], [1, -1]]
    ) / np.sqrt(2)
    batch = MazeBatchEnv(len(starts), seed=0, model=plugin.model)
    traj = run_batch(batch, lambda t: a, 300, starts=starts)
    assert wall_overlap(plugin, traj.reshape(-1, 2)).max() <= PEN_TOL
    final = traj[-1]
    assert wall_overlap(plugin, final).max() <= REST_TOL
    np.testing.assert_allclose(final[:4], [[-1, -1], [13, -1], [13, 13], [-1, 13]], atol=REST_TOL)
    # pushed diagonally onto a convex corner of the inner block, the frictionless sphere slides
    # off it, around the block, into the opposite outer corner
    corners = np.array([[1.15, 1.15], [10.85, 1.15], [10.85, 10.85], [1.15, 10.85]])
    closest = np.linalg.norm(traj[:, 4:] - corners, axis=-1).min(axis=0)
    np.testing.assert_allclose(closest, 0.15, atol=PEN_TOL)
    np.testing.assert_allclose(final[4:], [[13, 13], [-1, 13], [-1, -1], [13, -1]], atol=REST_TOL)


def test_random_actions_never_cross_walls_and_steps_are_bounded(plugin):
    rng = np.random.default_rng(1)
    n, T = 32, 1500
    # actions held for 10 steps, so the sphere reaches full speed and hits walls hard
    held = rng.uniform(-1, 1, size=(T // 10 + 1, n, 2)) * 1.5  # also out-of-range actions
    batch = MazeBatchEnv(n, seed=1, model=plugin.model)
    traj = run_batch(batch, lambda t: held[t // 10], T)
    flat = traj.reshape(-1, 2)
    assert wall_overlap(plugin, flat).max() <= PEN_TOL
    assert in_spec_free_space(flat, tol=PEN_TOL + 0.045).all()
    steps = np.linalg.norm(np.diff(traj, axis=0), axis=-1)
    assert steps.max() <= 0.3 + 1e-6  # one env step moves at most 0.3
    assert steps.max() > 0.29  # ... and full speed is reached
    assert np.ptp(flat[:, 0]) > 8 and np.ptp(flat[:, 1]) > 8  # it did explore the ring


def test_action_to_ctrl_projects_onto_the_disk():
    v = np.array([3.0, 3.0])
    np.testing.assert_allclose(action_to_ctrl(np.array([0.5, -0.5]), v), [1.5, -1.5])
    np.testing.assert_allclose(action_to_ctrl(np.array([1.0, 1.0]), v), [3 / np.sqrt(2)] * 2)
    np.testing.assert_allclose(action_to_ctrl(np.array([10.0, 0.0]), v), [3.0, 0.0])
    assert np.all(np.isfinite(action_to_ctrl(np.array([np.nan, 1.0]), v)))


# ------------------------------------------------------------------------------ reachability


def route(goal: np.ndarray) -> list[np.ndarray]:
    """Waypoints along the ring's centre lines from the start square to ``goal``."""
    if goal[0] > 11:  # right corridor (and its corners): along the bottom first
        return [np.array([12.0, 0.0]), goal]
    if goal[1] > 11:  # top corridor: up the left first
        return [np.array([0.0, 12.0]), goal]
    return [goal]  # bottom and left corridors: straight from the start square


def drive(env, goal: np.ndarray, waypoints: list[np.ndarray], seed: int):
    """Waypoint P-controller; returns (success, steps, positions)."""
    obs, _ = env.reset(seed=seed, options={"context": goal})
    k, path = 0, [obs[:2]]
    for t in range(1, HORIZON + 1):
        target = waypoints[k]
        if k < len(waypoints) - 1 and np.linalg.norm(obs[:2] - target) < 0.2:
            k += 1
            target = waypoints[k]
        obs, r, term, trunc, info = env.step((target - obs[:2]) / 0.3)
        path.append(obs[:2])
        if term or trunc:
            return bool(info["is_success"]) and r == 1.0 and term, t, np.array(path)
    raise AssertionError("TimeLimit did not truncate")


GOALS = {
    "bottom": [6.0, -0.5],
    "right": [12.5, 6.0],
    "top": [6.0, 12.8],
    "left": [-0.8, 6.0],
    "corner_bottom_right": [12.9, -0.9],
    "corner_top_right": [12.9, 12.9],
    "corner_top_left": [-0.9, 12.9],
    "inner_face_top": [6.0, 11.05],
    "inner_face_right": [11.0, 2.0],
}


@pytest.mark.parametrize("name", list(GOALS))
def test_scripted_path_reaches_goals_in_every_corridor(plugin, name):
    goal = np.array(GOALS[name])
    assert plugin.region.contains(goal).all()
    env = make_env(plugin.model)
    ok, steps, path = drive(env, goal, route(goal), seed=3)
    assert ok, (name, steps, path[-1])
    assert np.linalg.norm(path[-1] - goal) < GOAL_RADIUS


def test_the_long_way_round_passes_all_four_corridors(plugin):
    goal = np.array([0.0, 3.0])
    waypoints = [np.array(w) for w in ([12.0, 0.0], [12.0, 12.0], [0.0, 12.0])] + [goal]
    ok, steps, path = drive(make_env(plugin.model), goal, waypoints, seed=0)
    assert ok and steps > 140  # about 45 units at <= 0.3 per step


@pytest.mark.parametrize("goal", [[6.0, 6.0], [6.0, 1.4], [-2.0, 6.0], [14.0, 14.0], [10.6, 10.6]])
def test_goals_inside_walls_are_unreachable(plugin, goal):
    goal = np.array(goal)
    assert not plugin.region.contains(goal).any()
    feasible = plugin.targets()["feasible"]
    assert feasible.log_prob(goal)[0] == -np.inf
    # greedy pushes towards the goal from each corridor get stuck at the wall, never succeed
    env = MazeEnv(plugin.model)
    for start in ([0.0, 0.0], [6.0, 0.0], [12.0, 6.0], [6.0, 12.0], [0.0, 6.0]):
        env.reset(seed=0, options={"context": goal})
        env.data.qpos[:] = start
        for _ in range(HORIZON):
            obs, r, term, _, info = env.step((goal - env.data.qpos) / 0.3)
            assert r == 0.0 and not term and not info["is_success"]


# ------------------------------------------------------------------------------ targets


def test_feasible_target_samples_only_free_goals_and_is_normalised(plugin):
    feasible = plugin.targets()["feasible"]
    rng = np.random.default_rng(0)
    c = feasible.sample(5000, rng)
    assert c.shape == (5000, 2)
    assert plugin.region.contains(c).all() and in_spec_free_space(c, tol=0.0).all()
    # it covers all four corridors
    assert (c[:, 1] < 1).any() and (c[:, 0] > 11).any() and (c[:, 1] > 11).any()
    assert (c[:, 0] < 1).any()
    assert np.allclose(feasible.log_prob(c), -np.log(96.0))
    u = rng.uniform(-3, 15, size=(200000, 2))
    assert np.mean(np.exp(feasible.log_prob(u))) * 18**2 == pytest.approx(1.0, abs=0.02)
    assert np.array_equal(
        feasible.sample(10, np.random.default_rng(5)), feasible.sample(10, np.random.default_rng(5))
    )


def test_plugin_declarations(plugin):
    check_contract("envs", MazePlugin)
    space = plugin.context_space
    assert space.names == ("goal_x", "goal_y") and space.grid == (50, 50)
    np.testing.assert_array_equal(space.low, [-3, -3])
    np.testing.assert_array_equal(space.high, [15, 15])
    assert isinstance(plugin.targets()["uniform"], Uniform)
    assert (MazePlugin.gamma, MazePlugin.horizon) == (0.995, 200)
    assert (MazePlugin.n_step, MazePlugin.n_offset) == (10000, 5)
    ev = plugin.evaluation()
    assert ev.primary == "success_rate" and ev.extra_targets == ("feasible",)
    rng = np.random.default_rng(0)
    p0 = plugin.initial_distribution("particles").sample(1000, rng)
    assert np.all(np.abs(p0) <= 1)
    g = plugin.initial_distribution("gaussian")
    assert isinstance(g, Gaussian)
    np.testing.assert_allclose(g.cov, 0.06 * np.eye(2))
    with pytest.raises(ValueError, match="allowed"):
        plugin.initial_distribution("beta")
    ppo = plugin.agent_defaults("ppo")
    assert ppo["batch_size"] == 500 and ppo["n_epochs"] == 10 and ppo["gae_lambda"] == 0.995
    assert ppo["ent_coef"] == 0.0 and ppo["policy_kwargs"]["net_arch"] == [128, 128, 128]
    success = {"value": "success"}
    assert plugin.curriculum_defaults("wb_sprl") == {
        "delta": 0.65,
        "epsilon": 1.0,
        "delta_h": 0.9,
        # The reference code's 0.3 * eps_M (docs/results/maze-quick/RUN.md).
        "estimator": {"value": "success", "bandwidth": 0.3},
    }
    assert plugin.curriculum_defaults("g_sprl") == {
        "delta": 0.65,
        "epsilon": 0.25,
        "estimator": success,
    }
    assert plugin.curriculum_defaults("vds")["n_ep"] == 10
    assert plugin.curriculum_defaults("np_sprl")["grid"] == 50
    obs0 = plugin.initial_observations(np.array([[5.0, 6.0], [0.0, 0.0]]), rng)
    assert obs0.shape == (2, 6) and np.all(obs0[:, 2:4] == 0) and np.all(np.abs(obs0[:, :2]) <= 1)
    np.testing.assert_array_equal(obs0[:, 4:], [[5, 6], [0, 0]])


@pytest.mark.parametrize("name", ["g_sprl", "np_sprl", "wb_sprl", "currot"])
def test_self_paced_defaults_are_valid_params_with_success_rate_thresholds(plugin, name):
    """delta = .65 (and delta_H = .9) are success rates: J must be estimated from successes,
    and the defaults must build the curriculum's real Params model."""
    from sprlcli.registry import load

    params = load("curricula", name).Params(**plugin.curriculum_defaults(name))
    assert params.delta == 0.65 and params.estimator.value == "success"


# ------------------------------------------------------------------------------ gym env


def test_gymnasium_env_checker_passes(plugin):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(MazeEnv(plugin.model))
    # the only remark is that a spec-less env cannot have its render modes tested
    assert all("render" in str(w.message) for w in caught), [str(w.message) for w in caught]


def test_reward_termination_and_truncation(plugin):
    env = make_env(plugin.model)
    obs, _ = env.reset(seed=4, options={"context": np.array([100.0, 100.0])})
    assert obs.shape == (6,) and env.observation_space.contains(obs)
    start = obs[:2].copy()
    assert np.all(np.abs(start) <= 1)
    # goal at the start: standing still succeeds at once
    obs, _ = env.reset(seed=4, options={"context": start})
    obs, r, term, trunc, info = env.step(np.zeros(2))
    assert (r, term, trunc, info["is_success"]) == (1.0, True, False, True)
    # unreachable goal: zero reward, truncation at the horizon
    env.reset(seed=4, options={"context": np.array([6.0, 6.0])})
    for t in range(1, HORIZON + 1):
        obs, r, term, trunc, info = env.step(np.array([0.0, 1.0]))
        assert r == 0.0 and not term and trunc == (t == HORIZON)
    np.testing.assert_array_equal(obs[4:], [6.0, 6.0])
    # the same seed gives the same start; no context draws one from the target
    a, _ = env.reset(seed=9)
    b, _ = env.reset(seed=9)
    np.testing.assert_array_equal(a, b)
    assert np.all((a[4:] >= -3) & (a[4:] <= 15))


def test_batched_env_matches_gym_batch(plugin):
    n, seed = 6, 11
    rng = np.random.default_rng(2)
    ctx_rng = np.random.default_rng(3)
    gym_b = GymBatchEnv([make_env(plugin.model) for _ in range(n)], seed)
    fast = plugin.make_batch(n, seed)
    assert isinstance(fast, MazeBatchEnv)
    # goals near the start square, so episodes both succeed and truncate
    ctx = ctx_rng.uniform(-1.5, 2.5, size=(n, 2))
    np.testing.assert_array_equal(gym_b.reset(np.arange(n), ctx), fast.reset(np.arange(n), ctx))
    n_success = n_trunc = 0
    for _ in range(450):
        a = rng.uniform(-1, 1, size=(n, 2)).astype(np.float32)
        out_g, out_f = gym_b.step(a), fast.step(a)
        for x, y in zip(out_g, out_f, strict=True):
            np.testing.assert_array_equal(x, y)
        done = np.flatnonzero(out_g[2] | out_g[3])
        n_success += int(out_g[4].sum())
        n_trunc += int(out_g[3].sum())
        if done.size:
            c = ctx_rng.uniform(-1.5, 2.5, size=(done.size, 2))
            np.testing.assert_array_equal(gym_b.reset(done, c), fast.reset(done, c))
    assert n_success > 0 and n_trunc > 0


def test_render_writes_a_png(plugin, tmp_path):
    import matplotlib.image as mpimg

    path = tmp_path / "maze.png"
    contexts = plugin.targets()["feasible"].sample(300, np.random.default_rng(0))
    plugin.render(str(path), contexts, title="feasible goals")
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    img = mpimg.imread(path)
    dark = np.mean(img[..., :3].max(axis=-1) < 0.2)
    assert img.ndim == 3 and dark > 0.2  # the walls, drawn from the model's geoms


def test_model_loads_from_package_data():
    m = load_model()
    assert m.nq == 2 and m.nu == 2 and m.geom("ball").size[0] == pytest.approx(0.15)


def test_ppo_runs_on_the_curriculum_vec_env(plugin):
    """One short PPO iteration through the loop's VecEnv with the maze's PPO defaults."""
    import torch
    from stable_baselines3 import PPO

    from sprlcli.vecenv import CurriculumVecEnv

    rng = np.random.default_rng(0)
    initial = plugin.initial_distribution("particles")
    venv = CurriculumVecEnv(
        plugin.make_batch(4, seed=0), lambda n: initial.sample(n, rng), plugin.gamma, 200
    )
    kw = plugin.agent_defaults("ppo")
    kw["policy_kwargs"] = {
        "net_arch": kw["policy_kwargs"]["net_arch"],
        "activation_fn": torch.nn.Tanh,
    }
    kw["batch_size"], kw["n_epochs"] = 128, 2  # keep the test short
    model = PPO("MlpPolicy", venv, n_steps=128, seed=0, gamma=plugin.gamma, device="cpu", **kw)
    model.learn(total_timesteps=1024)
    records = venv.pop_finished()
    assert records, "goals in the start square are found by chance within 1024 steps"
    for r in records:
        assert np.all(np.abs(r.context) <= 1) and 1 <= r.length <= HORIZON
        if r.success:  # sparse reward: 1 once, at the last step
            assert r.ret == 1.0 and r.discounted_return == pytest.approx(0.995 ** (r.length - 1))
        else:
            assert r.ret == 0.0 and r.length == HORIZON
