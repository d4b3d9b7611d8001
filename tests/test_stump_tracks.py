"""Stump tracks: terrain follows the context, seeding, the walker's dynamics, the env
checker, % mastered, the plugin's contract and its picture."""

from __future__ import annotations

import json
import warnings
from importlib.metadata import entry_points

import numpy as np
import pydantic
import pytest
import yaml
from gymnasium.utils.env_checker import check_env
from sprl_envs.stump_tracks import (
    MIN_STUMP_HEIGHT,
    STARTPAD_END_X,
    TERRAIN_HEIGHT,
    TERRAIN_STEP,
    TRACK_END_X,
    StumpTracksEnv,
    StumpTracksPlugin,
    ground_vertices_x,
    percent_mastered,
    stump_layout,
    stump_test_grid,
)

from sprlcli.api import GymBatchEnv


def make_track(context, seed=0):
    env = StumpTracksEnv()
    env.reset(seed=seed, options={"context": context})
    return env


def stump_tops(env):
    """Heights above the ground of the Box2D stump fixtures, in terrain steps."""
    stumps = env.terrain[1]
    tops = [max(v[1] for v in f.shape.vertices) for f in stumps.fixtures]
    return (np.sort(tops) - TERRAIN_HEIGHT) / TERRAIN_STEP


# --------------------------------------------------------------------------- terrain


def test_stump_layout_count_and_heights():
    rng = np.random.default_rng(0)
    for spacing in (0.0, 1.0, 6.0):
        xs, heights = stump_layout(1.0, spacing, rng)
        pitch = TERRAIN_STEP + max(0.01, spacing)
        assert len(xs) == int(np.ceil((TRACK_END_X - STARTPAD_END_X) / pitch))
        assert xs[0] == pytest.approx(STARTPAD_END_X)
        assert np.allclose(np.diff(xs), pitch)
        assert xs[-1] < TRACK_END_X
    _, h2 = stump_layout(2.0, 0.0, np.random.default_rng(1))
    assert h2.mean() == pytest.approx(2.0, abs=0.03)
    assert h2.std() == pytest.approx(0.1, abs=0.02)
    _, h0 = stump_layout(0.0, 0.0, np.random.default_rng(1))
    assert h0.min() == MIN_STUMP_HEIGHT  # N(0, 0.1) below the floor is clipped up to it


def test_env_terrain_follows_context():
    dense_tall = make_track((2.5, 0.2))
    sparse_low = make_track((0.5, 5.0))
    assert len(dense_tall.stump_x) > 5 * len(sparse_low.stump_x)
    # The Box2D world holds exactly the generated stumps, at the generated heights.
    for env in (dense_tall, sparse_low):
        assert len(env.terrain[1].fixtures) == len(env.stump_x)
        assert np.allclose(stump_tops(env), np.sort(env.stump_heights), atol=1e-5)
    assert stump_tops(dense_tall).min() > stump_tops(sparse_low).max()
    assert np.median(stump_tops(dense_tall)) == pytest.approx(2.5, abs=0.05)
    # Taller mean height, taller stumps, on the same random draws.
    low, high = make_track((1.0, 2.0), seed=3), make_track((2.0, 2.0), seed=3)
    assert np.allclose(high.stump_heights - low.stump_heights, 1.0)


@pytest.mark.parametrize("h", [-0.3, -1.0, -3.0])
def test_flat_ground_for_negative_heights(h):
    env = make_track((h, 0.0), seed=4)
    tops = stump_tops(env)
    # N(h, 0.1) exceeds the 0.05 floor with probability < 3e-4 for h <= -0.3: every stump
    # is a floor bump of 0.05 terrain steps (2.3 cm), i.e. the track is flat.
    assert np.allclose(tops, MIN_STUMP_HEIGHT, atol=1e-5)
    assert tops.max() * TERRAIN_STEP < 0.025


def test_ground_edges_split_at_stump_sides():
    xs = np.array([STARTPAD_END_X, STARTPAD_END_X + 1.0])
    gx = ground_vertices_x(xs, TRACK_END_X)
    expected = [0.0, STARTPAD_END_X, STARTPAD_END_X + TERRAIN_STEP]
    expected += [STARTPAD_END_X + 1.0, STARTPAD_END_X + 1.0 + TERRAIN_STEP, TRACK_END_X]
    assert np.allclose(gx, expected)
    env = make_track((1.0, 3.0))
    assert (
        len(env.terrain[0].fixtures) == len(ground_vertices_x(env.stump_x, env.terrain_x[-1])) - 1
    )


def test_same_seed_same_terrain():
    a, b = make_track((1.5, 1.0), seed=7), make_track((1.5, 1.0), seed=7)
    assert np.array_equal(a.stump_heights, b.stump_heights)
    assert np.array_equal(stump_tops(a), stump_tops(b))
    c = make_track((1.5, 1.0), seed=8)
    assert not np.allclose(a.stump_heights, c.stump_heights)
    # Without a new seed, the next episode draws a new track from the same stream.
    first = a.stump_heights.copy()
    a.reset(options={"context": (1.5, 1.0)})
    assert not np.allclose(first, a.stump_heights)


def test_default_context_drawn_from_the_variant_box():
    env = StumpTracksPlugin(StumpTracksPlugin.Params(variant="mostly_unfeasible")).make_env()
    contexts = np.array([env.reset(seed=s)[1]["context"] for s in range(40)])
    assert np.all(contexts >= [0.0, 0.0]) and np.all(contexts <= [9.0, 6.0])
    assert contexts[:, 0].max() > 3.0  # beyond the default box
    with pytest.raises(ValueError, match="stump_height, spacing"):
        env.reset(options={"context": [1.0, 2.0, 3.0]})


# --------------------------------------------------------------------------- dynamics


def test_idle_walker_falls_with_low_return():
    env = make_track((1.0, 3.0))
    ret, terminated, truncated, info = 0.0, False, False, {}
    for _ in range(2000):
        _, r, terminated, truncated, info = env.step(np.zeros(4, dtype=np.float32))
        ret += r
        if terminated or truncated:
            break
    assert terminated and not truncated
    assert r == -100.0  # the fall penalty replaces the last step's reward
    assert ret < 0.0 and not info["is_success"]
    assert env.hull.position[0] < STARTPAD_END_X  # it never reached a stump


def test_horizon_truncates_and_success_needs_return_above_230():
    env = StumpTracksEnv(max_episode_steps=30)
    obs, _ = env.reset(seed=0, options={"context": (0.0, 6.0)})
    assert obs.shape == (24,) and obs.dtype == np.float32
    for t in range(30):
        _, _, terminated, truncated, info = env.step(np.zeros(4, dtype=np.float32))
        assert not terminated and truncated == (t == 29)
        assert not info["is_success"]  # the return is far below 230
    env.reset(seed=0, options={"context": (0.0, 6.0)})
    for _ in range(29):
        _, _, _, truncated, info = env.step(np.zeros(4, dtype=np.float32))
        assert not truncated and not info["is_success"]
    env._return = 1000.0  # stand-in for a walker that ran the whole track
    _, _, _, truncated, info = env.step(np.zeros(4, dtype=np.float32))
    assert truncated and info["is_success"]


def test_gymnasium_env_checker_passes():
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(StumpTracksEnv())
    messages = [str(w.message) for w in caught if "spec" not in str(w.message)]
    assert messages == []


# --------------------------------------------------------------------------- evaluation


def test_percent_mastered_known_returns():
    assert percent_mastered([231.0, 230.0, 229.0, 500.0, -100.0]) == pytest.approx(40.0)
    assert percent_mastered([1.0, 2.0], threshold=1.5) == pytest.approx(50.0)
    with pytest.raises(ValueError):
        percent_mastered([])


def test_percent_mastered_on_fake_policy_over_test_grid():
    protocol = StumpTracksPlugin().evaluation()
    grid = protocol.contexts
    # A fake policy that masters every track whose mean stump height is below 1.5.
    returns = np.where(grid[:, 0] < 1.5, 300.0, -50.0)
    # linspace(0, 3, 10) has 5 heights below 1.5 (0, 1/3, 2/3, 1, 4/3).
    assert percent_mastered(returns, protocol.mastery_threshold) == pytest.approx(50.0)


def test_evaluation_protocol_is_the_fixed_grid():
    for variant in ("default", "mostly_unfeasible", "mostly_trivial"):
        protocol = StumpTracksPlugin(StumpTracksPlugin.Params(variant=variant)).evaluation()
        grid = protocol.contexts
        assert grid.shape == (100, 2) and protocol.episodes == 100
        assert np.allclose(np.unique(grid[:, 0]), np.linspace(0, 3, 10))
        assert np.allclose(np.unique(grid[:, 1]), np.linspace(0, 6, 10))
        assert len(np.unique(grid, axis=0)) == 100
        assert protocol.deterministic and protocol.primary == "mastered"
        assert protocol.mastery_threshold == 230.0
    assert np.array_equal(stump_test_grid()[:2], [[0.0, 0.0], [1 / 3, 0.0]])


# --------------------------------------------------------------------------- plugin


def test_params_and_context_spaces():
    boxes = {
        "default": ([0, 0], [3, 6]),
        "mostly_unfeasible": ([0, 0], [9, 6]),
        "mostly_trivial": ([-3, 0], [3, 6]),
    }
    for variant, (low, high) in boxes.items():
        plugin = StumpTracksPlugin(StumpTracksPlugin.Params(variant=variant))
        assert np.array_equal(plugin.context_space.low, low)
        assert np.array_equal(plugin.context_space.high, high)
        targets = plugin.targets()
        # only the boxes inside this variant's: default lies inside both others, no box in it
        inside = {n for n, (lo, hi) in boxes.items() if np.all(lo >= low) and np.all(hi <= high)}
        assert set(targets) == {"uniform", *inside} and variant in targets
        assert np.array_equal(targets["uniform"].low, low)
        for name in inside:
            lo, hi = boxes[name]
            assert np.array_equal(targets[name].low, lo) and np.array_equal(targets[name].high, hi)
    with pytest.raises(pydantic.ValidationError):
        StumpTracksPlugin.Params(variant="hard")
    with pytest.raises(pydantic.ValidationError):
        StumpTracksPlugin.Params(spacing=3)
    assert StumpTracksPlugin.default_target == "uniform" and StumpTracksPlugin.horizon == 2000
    assert StumpTracksPlugin.gamma == 0.99 and StumpTracksPlugin.default_agent == "sac"


def test_initial_distributions_cover_the_box():
    plugin = StumpTracksPlugin(StumpTracksPlugin.Params(variant="mostly_trivial"))
    rng = np.random.default_rng(0)
    for family in ("particles", "gaussian"):
        c = plugin.initial_distribution(family).sample(4000, rng)
        assert plugin.context_space.contains(c).all()
        assert np.allclose(c.mean(0), [0.0, 3.0], atol=0.1)
        assert np.all(c.std(0) > [1.2, 0.9])  # broad: at least a fifth of each range
    with pytest.raises(ValueError):
        plugin.initial_distribution("mixture")


def test_agent_and_curriculum_defaults_are_plain_data():
    plugin = StumpTracksPlugin()
    sac = plugin.agent_defaults("sac")
    assert yaml.safe_load(yaml.safe_dump(sac)) == sac
    assert sac["policy_kwargs"] == {"net_arch": [400, 300], "activation_fn": "relu"}
    assert sac["ent_coef"] == 0.005 and sac["batch_size"] == 1000
    assert sac["buffer_size"] == 2_000_000 and sac["learning_starts"] == 10_000
    assert plugin.agent_defaults("ppo") == {}
    wb = plugin.curriculum_defaults("wb_sprl")
    assert wb == {
        "delta": 160.0,
        "epsilon": 0.25,
        "delta_h": 270.0,
        "estimator": {"value": "return"},
    }
    assert plugin.curriculum_defaults("g_sprl")["delta"] == 160.0
    assert plugin.curriculum_defaults("random") == {}
    wb["estimator"]["value"] = "success"  # a caller's edit does not leak into the table
    assert plugin.curriculum_defaults("wb_sprl")["estimator"] == {"value": "return"}


@pytest.mark.parametrize("name", ["wb_sprl", "g_sprl", "alp_gmm"])
def test_curriculum_defaults_validate_against_the_curricula(name):
    (ep,) = [e for e in entry_points(group="sprl.curricula") if e.name == name]
    params = ep.load().Params(**StumpTracksPlugin().curriculum_defaults(name))
    if name == "alp_gmm":
        assert params.n_rollout == 250 and params.value == "return"
    else:
        assert params.delta == 160.0 and params.estimator.value == "return"


def test_make_batch_steps_envs_with_their_contexts():
    batch = StumpTracksPlugin().make_batch(3, seed=5)
    assert isinstance(batch, GymBatchEnv)
    contexts = np.array([[0.0, 0.0], [3.0, 0.0], [1.0, 6.0]])
    obs = batch.reset(np.arange(3), contexts)
    assert obs.shape == (3, 24)
    assert [len(e.stump_x) for e in batch.envs][0] > len(batch.envs[2].stump_x)
    assert np.allclose([np.median(e.stump_heights) for e in batch.envs], [0.05, 3.0, 1.0], atol=0.1)
    out = batch.step(np.zeros((3, 4), dtype=np.float32))
    assert [a.shape for a in out] == [(3, 24), (3,), (3,), (3,), (3,)]
    batch.close()


def test_entry_point_resolves_to_the_plugin():
    (ep,) = [e for e in entry_points(group="sprl.envs") if e.name == "stump_tracks"]
    assert ep.load() is StumpTracksPlugin


def test_render_writes_png(tmp_path):
    import matplotlib.image

    path = tmp_path / "track.png"
    StumpTracksPlugin().render(str(path), contexts=np.array([[2.0, 1.0], [0.0, 0.0]]), title="t")
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    img = matplotlib.image.imread(str(path))
    assert img.shape[1] > 4 * img.shape[0]  # the whole track, wide
    # Not blank: the picture has the sky, the ground and the stumps' colours.
    assert len(np.unique(img.reshape(-1, img.shape[-1])[:, :3], axis=0)) > 10


@pytest.mark.slow
def test_sprl_train_end_to_end(sprl, tmp_path):
    """A tiny `sprl train --env stump_tracks` run: the plugin's defaults reach the run's config
    and the final evaluation reports % mastered on the 100-task grid."""
    run = tmp_path / "run"
    res = sprl(
        "train", "--env", "stump_tracks", "--curriculum", "wb_sprl", "--iterations", "2",
        "--steps-per-iteration", "300", "--n-envs", "2", "--out", str(run), "--json",
        "--set", "agent.learning_starts=100", "--set", "agent.buffer_size=5000",
        "--set", "agent.batch_size=64",
    )  # fmt: skip
    assert res.returncode == 0, res.stderr
    cfg = yaml.safe_load((run / "config.yaml").read_text())
    assert cfg["agent"]["name"] == "sac" and cfg["env"]["target"] == "uniform"
    assert cfg["agent"]["params"]["policy_kwargs"]["net_arch"] == [400, 300]
    assert cfg["curriculum"]["params"]["delta"] == 160.0
    # The last line: pykeops (imported by the OT code) prints a CUDA warning to stdout.
    final = json.loads(res.stdout.strip().splitlines()[-1])["final"]
    assert final["env_steps"] == 600 and final["eval_episodes"] == 100.0
    assert final["eval_mastered"] == 0.0  # 600 steps of SAC master nothing
