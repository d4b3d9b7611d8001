"""The fast paths of the training loop change nothing that is learned.

* ``substeps`` (the point-mass dynamics, rewritten with a no-crossing fast path) is
  bit-identical to the straightforward masked implementation it replaced;
* ``CurriculumVecEnv`` keeps its semantics (episode records exactly once, discounted returns,
  horizon truncation, SB3's terminal observation / time-limit infos) with its batched
  bookkeeping, and ``pop_finished_batch`` equals ``EpisodeBatch.from_records(pop_finished())``;
* a fixed-seed point-mass run with ``PointMassBatch`` learns to the same return level as the
  same run through the single-env path (a ``GymBatchEnv`` over gymnasium ``PointMassEnv``s).
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch
from sprl_agents.sb3 import PPOAgent, SACAgent
from sprl_envs.point_mass import (
    ACTION_GAIN,
    DT,
    N_SUBSTEPS,
    NOISE_STD,
    START,
    PointMassBatch,
    PointMassEnv,
    PointMassPlugin,
    reward_and_success,
    substeps,
)

from sprlcli.api import BatchEnv, EpisodeBatch, GymBatchEnv
from sprlcli.config import RunConfig, resolve
from sprlcli.training import Session
from sprlcli.vecenv import CurriculumVecEnv


def _reference_substeps(state, action, context, noise):
    """The original masked implementation of the point-mass substeps (the specification)."""
    state = np.array(state, dtype=np.float64, copy=True)
    a = np.clip(action, -10.0, 10.0)
    crashed = np.zeros(len(state), dtype=bool)
    for k in range(N_SUBSTEPS):
        live = ~crashed
        acc = ACTION_GAIN * a + NOISE_STD * noise[k]
        new = state.copy()
        new[:, 0::2] = state[:, 0::2] + DT * state[:, 1::2]
        new[:, 1::2] = state[:, 1::2] + DT * acc
        new[:, 0] = np.clip(new[:, 0], -4.0, 4.0)
        new[:, 2] = np.clip(new[:, 2], -4.0, 4.0)
        y0, y1 = state[:, 2], new[:, 2]
        crosses = ((y0 >= 0) & (y1 < 0)) | ((y0 <= 0) & (y1 > 0))
        with np.errstate(divide="ignore", invalid="ignore"):
            alpha = np.where(crosses, (0.0 - y0) / (y1 - y0), 0.0)
        x_cross = alpha * new[:, 0] + (1.0 - alpha) * state[:, 0]
        crash = crosses & (np.abs(x_cross - context[:, 0]) > 0.5 * context[:, 1]) & live
        zeros = np.zeros(crash.sum())
        new[crash] = np.stack([x_cross[crash], zeros, zeros, zeros], axis=1)
        state[live] = new[live]
        crashed |= crash
    return state, crashed


@pytest.mark.parametrize("n", [1, 7, 64])
def test_substeps_bit_identical_to_reference(n):
    rng = np.random.default_rng(n)
    state = np.tile(START, (n, 1))
    ctx = rng.uniform([-4, 0.5], [4, 8], size=(n, 2))
    crashes = crossings = 0
    for _ in range(400):
        # Strong downward pushes so points reach the wall, cross gates and crash often.
        actions = rng.normal(0.0, 6.0, size=(n, 2)) - [0.0, 4.0 * rng.random()]
        noise = rng.standard_normal((N_SUBSTEPS, n, 2))
        before = state.copy()
        got, got_crash = substeps(state, actions, ctx, noise)
        want, want_crash = _reference_substeps(state, actions, ctx, noise)
        np.testing.assert_array_equal(got, want)
        np.testing.assert_array_equal(got_crash, want_crash)
        np.testing.assert_array_equal(state, before)  # the caller's state is not written
        crashes += int(want_crash.sum())
        crossings += int(np.sum((before[:, 2] > 0) & (want[:, 2] < 0)))
        state = want
        reset = want_crash | (rng.random(n) < 0.03)
        state[reset] = START
        ctx[reset] = rng.uniform([-4, 0.5], [4, 8], size=(int(reset.sum()), 2))
    assert crashes > 0 and crossings > 0  # both branches of the wall were exercised


def test_reward_is_bit_identical_to_the_norm_formula():
    state = np.random.default_rng(0).uniform(-4.0, 4.0, size=(10_000, 4))
    dist = np.linalg.norm(state[:, 0::2] - np.array([0.0, -3.0]), axis=1)
    reward, success = reward_and_success(state)
    np.testing.assert_array_equal(reward, np.exp(-0.6 * dist))
    np.testing.assert_array_equal(success, dist < 0.25)


class _CountdownBatch(BatchEnv):
    """Slot i's episode terminates after ``int(context[0])`` steps; reward = step index.

    obs = (t, context); success is reported at t == 2 only.
    """

    def __init__(self, n: int) -> None:
        self.num_envs = n
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, shape=(2,), dtype=np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
        self.t = np.zeros(n)
        self.length = np.zeros(n)

    def reset(self, idx, contexts):
        self.t[idx] = 0
        self.length[idx] = contexts[:, 0]
        return np.stack([self.t[idx], self.length[idx]], axis=1).astype(np.float32)

    def step(self, actions):
        self.t += 1
        obs = np.stack([self.t, self.length], axis=1).astype(np.float32)
        term = self.t >= self.length
        return obs, self.t.copy(), term, np.zeros(self.num_envs, dtype=bool), self.t == 2


def _cycling_source(lengths):
    state = {"i": 0}

    def source(n):
        out = [lengths[(state["i"] + j) % len(lengths)] for j in range(n)]
        state["i"] += n
        return np.array(out, dtype=float)[:, None]

    return source


def test_vecenv_records_each_episode_once_with_its_returns_and_truncation():
    gamma, horizon, n = 0.9, 4, 3
    lengths = [2, 3, 6, 1, 5]  # 6 and 5 exceed the horizon: truncated at 4
    vec = CurriculumVecEnv(_CountdownBatch(n), _cycling_source(lengths), gamma, horizon)
    obs = vec.reset()
    np.testing.assert_array_equal(obs[:, 1], [2, 3, 6])
    done_slots = []
    for _ in range(12):
        vec.step_async(np.zeros((n, 1), dtype=np.float32))
        obs, rew, done, infos = vec.step_wait()
        assert rew.dtype == np.float32 and len(infos) == n
        for i in np.flatnonzero(done):
            info = infos[i]
            term_t, length = info["terminal_observation"]
            assert term_t == min(length, horizon)  # the last obs of the finished episode
            assert info["TimeLimit.truncated"] == (length > horizon)
            assert info["is_success"] == (term_t >= 2)
            assert obs[i, 0] == 0  # the slot already plays its next episode
            done_slots.append(i)
        for i in np.flatnonzero(~done):
            assert infos[i] == {}
    records = vec.pop_finished()
    assert len(records) == len(done_slots) > 5
    # Records come in order of finishing (by step, then slot): slot 0 (length 2) ends at
    # step 2 and draws length 1, which ends at step 3 together with slot 1 (length 3).
    assert [r.context[0] for r in records[:3]] == [2, 1, 3]
    for r in records:
        steps = int(min(r.context[0], horizon))
        assert r.length == steps
        assert r.ret == pytest.approx(sum(range(1, steps + 1)))
        assert r.discounted_return == pytest.approx(sum(gamma**t * (t + 1) for t in range(steps)))
        assert r.success == (steps >= 2)
        np.testing.assert_array_equal(r.initial_obs, [0, r.context[0]])
    assert vec.pop_finished() == []  # exactly once
    assert vec.total_steps == 12 * n


def test_pop_finished_batch_equals_records():
    def run():
        vec = CurriculumVecEnv(_CountdownBatch(4), _cycling_source([2, 3, 7, 1]), 0.95, 5)
        vec.reset()
        for _ in range(20):
            vec.step_async(np.zeros((4, 1), dtype=np.float32))
            vec.step_wait()
        return vec

    want = EpisodeBatch.from_records(run().pop_finished(), 1)
    vec = run()
    got = vec.pop_finished_batch(1)
    assert len(got) == len(want) > 10
    for field in ("contexts", "discounted_returns", "returns", "successes", "lengths"):
        np.testing.assert_array_equal(getattr(got, field), getattr(want, field))
        assert getattr(got, field).dtype == getattr(want, field).dtype
    np.testing.assert_array_equal(got.initial_obs, want.initial_obs)
    assert len(vec.pop_finished_batch(1)) == 0
    assert vec.pop_finished_batch(1).contexts.shape == (0, 1)


# --------------------------------------------------------------------------- learning


ITERATIONS = 10
LAST = 3  # the level: mean train discounted return over the last LAST iterations


def _levels(monkeypatch, single: bool) -> tuple[float, float]:
    """(first-iteration, final) train discounted return of a fixed-seed random-curriculum run."""
    cfg = resolve(
        RunConfig.model_validate(
            {
                "env": {"name": "point_mass"},
                "curriculum": {"name": "random"},
                "train": {"seed": 3, "iterations": ITERATIONS + 1, "eval_every": 0},
            }
        ),
        "test",
    )
    with monkeypatch.context() as m:
        if single:
            m.setattr(
                PointMassPlugin,
                "make_batch",
                lambda self, n, seed: GymBatchEnv([PointMassEnv() for _ in range(n)], seed),
            )
        session = Session.build(cfg)
    kind = GymBatchEnv if single else PointMassBatch
    assert isinstance(session.vec.batch, kind)
    rets = [session.run_iteration()["train_discounted_return"] for _ in range(ITERATIONS)]
    session.vec.close()
    return rets[0], float(np.mean(rets[-LAST:]))


def test_batched_env_learns_to_the_same_level_as_single_envs(monkeypatch):
    """Both paths learn (untrained ~0.65, after 10 x 4096 steps ~2.5) to levels within 0.6.

    Across seeds and n_envs in {1, 8, 16, 32}, the level after 10 iterations spreads by about
    +-0.3 (benchmarks/results/throughput.md); 0.6 is twice that and far below the gain of ~1.8.
    """
    torch.set_num_threads(1)
    first_b, level_b = _levels(monkeypatch, single=False)
    first_s, level_s = _levels(monkeypatch, single=True)
    for first, level in ((first_b, level_b), (first_s, level_s)):
        assert first < 1.0
        assert level > first + 1.0
    assert abs(level_b - level_s) < 0.6


def test_default_n_envs_for_ppo_keeps_every_rollout_at_least_one_horizon_long():
    def n_envs(env: str, **train) -> int:
        cfg = RunConfig.model_validate({"env": {"name": env}, "train": train})
        return resolve(cfg, "test").train.n_envs

    assert PPOAgent.default_n_envs(4096, 100) == 32  # point-mass: rollouts of 128 steps
    assert PPOAgent.default_n_envs(10000, 200) == 16  # maze: 32 does not divide; 625 steps
    assert PPOAgent.default_n_envs(2048, 100) == 16  # 2048 / 32 = 64 < one horizon
    assert PPOAgent.default_n_envs(3000, 100) == 8  # neither divides n_step
    assert PPOAgent.default_n_envs(1024, 100) == 8  # rollouts of 64 < one horizon
    assert SACAgent.default_n_envs(20000, 100) == 8  # replay ratio counts vectorised steps
    assert n_envs("point_mass") == 32
    assert n_envs("maze") == 16
    assert n_envs("point_mass", steps_per_iteration=512) == 8
    assert n_envs("point_mass", n_envs=4) == 4
