"""The pick-and-place start-state curriculum: demonstration, exact restores, targets, env API."""

from __future__ import annotations

import json
import warnings

import gymnasium as gym
import gymnasium_robotics
import mujoco
import numpy as np
import pytest
import yaml
from gymnasium.utils.env_checker import check_env
from sprl_envs.pick_and_place import (
    CUBE_JOINT,
    CUBE_XY_HIGH,
    CUBE_XY_LOW,
    ENV_ID,
    GOAL_HIGH,
    GOAL_LOW,
    PaperFetchPickAndPlaceEnv,
    PickAndPlaceEnv,
    PickAndPlacePlugin,
    ScriptedController,
    command,
    demonstration,
    get_state,
)

from sprlcli.contexts import Atoms, Empirical

SEED = 0


@pytest.fixture(scope="module")
def env() -> PickAndPlaceEnv:
    e = PickAndPlaceEnv(demo_seed=SEED)
    yield e
    e.close()


def cube_qpos_slice(model: mujoco.MjModel) -> slice:
    j = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, CUBE_JOINT)
    return slice(model.jnt_qposadr[j], model.jnt_qposadr[j] + 7)


def test_base_class_is_the_registered_fetch_pick_and_place():
    gym.register_envs(gymnasium_robotics)
    entry = gym.spec(ENV_ID).entry_point
    assert entry.endswith(":" + PaperFetchPickAndPlaceEnv.__mro__[1].__name__)


def test_command_law_is_bounded_below_by_02_and_clipped():
    u = command(np.array([0.003, -0.5, 3.0]), np.zeros(3))
    np.testing.assert_allclose(u, [0.2, -0.5, 1.0])


def test_paper_ranges_for_cube_and_goal():
    fetch = PaperFetchPickAndPlaceEnv()
    cubes, goals = [], []
    for s in range(30):
        obs, _ = fetch.reset(seed=s)
        cubes.append(obs["achieved_goal"])
        goals.append(obs["desired_goal"])
    fetch.close()
    cubes, goals = np.array(cubes), np.array(goals)
    assert np.all((cubes[:, :2] >= CUBE_XY_LOW) & (cubes[:, :2] <= CUBE_XY_HIGH))
    assert np.all((goals >= GOAL_LOW) & (goals <= GOAL_HIGH))
    assert np.ptp(cubes[:, 0]) > 0.03 and np.ptp(goals[:, 2]) > 0.03


def test_demonstration_phases_and_success():
    demo = demonstration(SEED)
    assert demo.success
    assert 30 <= demo.length <= 100
    np.testing.assert_allclose(demo.contexts[[0, -1], 0], [0.0, 1.0])
    # The cube is lifted from the table towards the goal, the gripper closed on it.
    assert demo.cube[-1, 2] > demo.cube[0, 2] + 0.1
    assert np.linalg.norm(demo.cube[-1] - demo.goal) < 0.05
    # Recording is deterministic and cached per seed.
    assert demonstration(SEED) is demo
    other = PaperFetchPickAndPlaceEnv()
    ctrl = ScriptedController()
    obs, _ = other.reset(seed=SEED)
    for a in demo.actions:
        np.testing.assert_array_equal(ctrl.act(obs), a)
        obs, *_ = other.step(a)
    assert ctrl.act(obs) is None
    np.testing.assert_array_equal(get_state(other.model, other.data), demo.states[-1])
    other.close()


def test_restoring_tau_c_reproduces_the_recorded_state(env):
    demo = env.demo
    m = env.fetch.model
    # mjSTATE_INTEGRATION starts [time, qpos, qvel, ...]; a re-placed cube differs in its x, y
    # and has zero velocity, everything else is the recorded state.
    j = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, CUBE_JOINT)
    cube = np.zeros(len(demo.states[0]), dtype=bool)
    cube[1 + m.jnt_qposadr[j] : 1 + m.jnt_qposadr[j] + 2] = True
    cube[1 + m.nq + m.jnt_dofadr[j] : 1 + m.nq + m.jnt_dofadr[j] + 6] = True
    held = 0
    for i in range(len(demo.states)):
        obs, info = env.reset(seed=i, options={"context": demo.contexts[i]})
        assert info["demo_index"] == i and obs[-1] == pytest.approx(demo.contexts[i, 0])
        state = get_state(m, env.fetch.data)
        if env.cube_in_gripper():
            held += 1
            np.testing.assert_array_equal(state, demo.states[i])
        else:
            np.testing.assert_array_equal(state[~cube], demo.states[i][~cube])
    assert 0 < held < len(demo.states)
    assert not _held_at(env, 0.0)
    assert _held_at(env, 1.0)


def _held_at(env: PickAndPlaceEnv, c: float) -> bool:
    env.reset(seed=0, options={"context": [c]})
    return env.cube_in_gripper()


def test_cube_rerandomised_only_when_not_in_the_gripper(env):
    sl = cube_qpos_slice(env.fetch.model)
    starts = []
    for s in range(10):
        env.reset(seed=s, options={"context": [0.0]})
        starts.append(env.fetch.data.qpos[sl][:2].copy())
    starts = np.array(starts)
    assert np.all((starts >= CUBE_XY_LOW) & (starts <= CUBE_XY_HIGH))
    assert len(np.unique(starts[:, 0])) == 10
    held = []
    goals = []
    for s in range(10):
        obs, _ = env.reset(seed=s, options={"context": [1.0]})
        held.append(env.fetch.data.qpos[sl].copy())
        goals.append(obs[25:28])
    np.testing.assert_array_equal(np.ptp(np.array(held), axis=0), 0.0)
    goals = np.array(goals)
    assert np.all((goals >= GOAL_LOW) & (goals <= GOAL_HIGH)) and np.ptp(goals[:, 1]) > 0.01


def test_last_state_and_doing_nothing_is_a_success(env):
    demo = env.demo
    _, info = env.reset(seed=0, options={"context": [1.0], "goal": demo.goal})
    assert info["is_success"]
    _, reward, terminated, truncated, info = env.step(np.zeros(4, dtype=np.float32))
    assert terminated and info["is_success"] and reward == 0.0 and not truncated
    # With the goal re-randomised the held cube is often, not always, within 5 cm of it.
    wins = []
    for s in range(20):
        env.reset(seed=s, options={"context": [1.0]})
        wins.append(env.step(np.zeros(4, dtype=np.float32))[2])
    assert np.mean(wins) >= 0.4


def test_random_actions_from_c0_fail(env):
    rng = np.random.default_rng(0)
    for s in range(5):
        env.reset(seed=s, options={"context": [0.0]})
        truncated, steps = False, 0
        while not truncated:
            _, reward, terminated, truncated, info = env.step(rng.uniform(-1, 1, 4))
            steps += 1
            assert reward == -1.0 and not terminated and not info["is_success"]
        assert steps == env.horizon


def test_env_checker_passes():
    e = PickAndPlaceEnv(demo_seed=SEED)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # unbounded Box and "no spec" notices only
        check_env(e, skip_render_check=True)
    e.close()


def test_plugin_contexts_targets_and_defaults():
    plugin = PickAndPlacePlugin(PickAndPlacePlugin.Params())
    space = plugin.context_space
    demo = demonstration(SEED)
    np.testing.assert_array_equal(space.support, demo.contexts)
    rng = np.random.default_rng(0)
    mu1 = plugin.targets()["mu1"].sample(1000, rng)
    assert np.all((mu1 >= 0) & (mu1 <= 1)) and np.mean(space.project(mu1) == 0.0) > 0.5
    mu2 = plugin.targets()["mu2"]
    assert isinstance(mu2, Atoms) and np.all(mu2.sample(10, rng) == 0.0)
    lm = mu2.cell_log_masses(space.support, 1.0)
    assert lm[0] == pytest.approx(0.0) and np.all(lm[1:] < -900)
    init = plugin.initial_distribution("particles")
    assert isinstance(init, Empirical)
    np.testing.assert_array_equal(np.unique(init.sample(200, rng)), demo.contexts[-4:, 0])
    g = plugin.initial_distribution("gaussian").sample(200, rng)
    assert np.all(g <= 1.0) and g.mean() > 0.9
    ev = plugin.evaluation()
    assert ev.primary == "success_rate" and np.all(ev.contexts == 0.0)
    sac = plugin.agent_defaults("sac")
    assert (sac["train_freq"], sac["batch_size"], sac["buffer_size"]) == (5, 512, 100_000)
    assert plugin.curriculum_defaults("wb_sprl")["epsilon"] == 0.13
    assert plugin.curriculum_defaults("np_sprl")["estimator"]["kind"] == "window"
    assert (plugin.default_agent, plugin.n_step, plugin.n_offset) == ("sac", 3000, 25)


def test_batch_resets_to_contexts_and_steps(tmp_path):
    plugin = PickAndPlacePlugin(PickAndPlacePlugin.Params())
    batch = plugin.make_batch(2, seed=3)
    obs = batch.reset(np.arange(2), np.array([[0.0], [1.0]]))
    assert obs.shape == (2, 29) and obs.dtype == np.float32
    np.testing.assert_array_equal(obs[:, -1], [0.0, 1.0])
    obs, rew, term, trunc, succ = batch.step(np.zeros((2, 4), dtype=np.float32))
    assert rew.shape == (2,) and not term[0] and np.array_equal(term, succ)
    batch.close()
    path = tmp_path / "demo.png"
    plugin.render(str(path), contexts=np.array([[0.0], [1.0], [1.0]]))
    assert path.stat().st_size > 1000


def test_sac_trains_one_iteration_end_to_end(sprl, tmp_path):
    """`sprl train` with the env's defaults (SAC) and WB-SPRL's window estimator, one update."""
    run = tmp_path / "run"
    res = sprl(
        "train", "--env", "pick_and_place", "--curriculum", "wb_sprl", "--iterations", "1",
        "--steps-per-iteration", "300", "--n-envs", "2", "--set", "train.n_offset=0",
        "--set", "train.eval_episodes=4", "--out", str(run), "--json",
    )  # fmt: skip
    assert res.returncode == 0, res.stderr
    final = json.loads(res.stdout.strip().splitlines()[-1])["final"]
    # p_0 is the end of the demonstration: most of its episodes succeed at once.
    assert final["episodes"] > 6 and final["train_success_rate"] > 0.3
    assert "eval_success_rate" in final and "cur_accepted" in final
    cfg = yaml.safe_load((run / "config.yaml").read_text())
    assert cfg["agent"]["name"] == "sac" and cfg["agent"]["params"]["train_freq"] == 5
    assert cfg["curriculum"]["params"]["estimator"]["kind"] == "window"
