"""The SB3 adapter's speed choices keep PPO's semantics; a diverged agent is reported."""

from __future__ import annotations

import copy

import gymnasium as gym
import numpy as np
import pytest
import torch
from sprl_agents.sb3 import (
    _predicts_gaussian_mean,
    build_policy_kwargs,
    without_distribution_checks,
)
from stable_baselines3 import PPO

from sprlcli.api import BatchEnv
from sprlcli.config import RunConfig, resolve
from sprlcli.errors import TrainingDiverged
from sprlcli.training import Session
from sprlcli.vecenv import CurriculumVecEnv


def test_default_adam_is_fused_unless_the_user_chooses():
    assert build_policy_kwargs(None)["optimizer_kwargs"] == {"fused": True}
    # An agent's SB3 defaults (PPO: eps 1e-5) are kept when the user gives no optimizer kwargs.
    assert build_policy_kwargs(None, {"eps": 1e-5})["optimizer_kwargs"] == {
        "eps": 1e-5,
        "fused": True,
    }
    given = build_policy_kwargs({"optimizer_kwargs": {"betas": (0.8, 0.9)}}, {"eps": 1e-5})
    assert given["optimizer_kwargs"] == {"betas": (0.8, 0.9), "fused": True}
    for choice in ({"foreach": True}, {"fused": False}, {"differentiable": True}):
        assert build_policy_kwargs({"optimizer_kwargs": choice})["optimizer_kwargs"] == choice
    other = build_policy_kwargs({"optimizer_class": torch.optim.RMSprop})
    assert "optimizer_kwargs" not in other


@pytest.mark.parametrize("agent", ["ppo", "sac"])
def test_agents_build_sb3s_own_optimizer_settings_fused(agent):
    """PPO's policy uses Adam(eps=1e-5) when SB3 picks the optimizer kwargs; SAC's torch's."""
    cfg = resolve(
        RunConfig.model_validate(
            {"env": {"name": "point_mass"}, "agent": {"name": agent}, "train": {"n_envs": 2}}
        ),
        "test",
    )
    session = Session.build(cfg)
    policy = session.agent.model.policy
    opts = (
        [policy.optimizer] if agent == "ppo" else [policy.actor.optimizer, policy.critic.optimizer]
    )
    for opt in opts:
        assert opt.defaults["fused"] is True
        assert opt.defaults["eps"] == (1e-5 if agent == "ppo" else 1e-8)
    session.vec.close()


def test_fused_adam_makes_the_same_update():
    torch.manual_seed(0)
    net = torch.nn.Sequential(torch.nn.Linear(6, 128), torch.nn.Tanh(), torch.nn.Linear(128, 2))
    nets = [net, copy.deepcopy(net)]
    opts = [
        torch.optim.Adam(nets[0].parameters(), lr=3e-4),
        torch.optim.Adam(nets[1].parameters(), lr=3e-4, fused=True),
    ]
    x = torch.randn(512, 6)
    for _ in range(20):
        for n, opt in zip(nets, opts, strict=True):
            opt.zero_grad()
            n(x).pow(2).mean().backward()
            opt.step()
    for p, q in zip(nets[0].parameters(), nets[1].parameters(), strict=True):
        torch.testing.assert_close(p, q, rtol=1e-5, atol=1e-6)


def test_distribution_checks_are_off_only_inside_and_restored():
    before = torch.distributions.Distribution._validate_args
    with without_distribution_checks():
        torch.distributions.Normal(torch.tensor([float("nan")]), torch.tensor([1.0]))
    assert torch.distributions.Distribution._validate_args == before
    with pytest.raises(RuntimeError), without_distribution_checks():
        raise RuntimeError("boom")
    assert torch.distributions.Distribution._validate_args == before


class _Still(BatchEnv):
    def __init__(self, n: int) -> None:
        self.num_envs = n
        self.observation_space = gym.spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)

    def reset(self, idx, contexts):
        return np.zeros((len(idx), 1), dtype=np.float32)

    def step(self, actions):
        n = self.num_envs
        z = np.zeros(n, dtype=bool)
        return np.zeros((n, 1), dtype=np.float32), np.zeros(n), z, z, z


def test_non_finite_actions_stop_the_loop_naming_the_slots():
    vec = CurriculumVecEnv(_Still(4), lambda k: np.zeros((k, 1)), gamma=0.9, horizon=10)
    vec.reset()
    vec.step(np.zeros((4, 2)))
    actions = np.zeros((4, 2))
    actions[1, 0], actions[3, 1] = np.nan, np.inf
    with pytest.raises(TrainingDiverged, match=r"slots \[1, 3\] after 4 env steps"):
        vec.step(actions)


def test_a_diverging_run_exits_1_in_one_paragraph_and_saves_no_nan_checkpoint(sprl, tmp_path):
    out = tmp_path / "run"
    res = sprl(
        "train", "--env", "point_mass", "--curriculum", "random", "--iterations", "3",
        "--steps-per-iteration", "1024", "--set", "agent.learning_rate=1e6",
        "--set", "train.eval_every=1", "--out", str(out),
    )  # fmt: skip
    assert res.returncode == 1
    assert "Traceback" not in res.stderr
    assert "training has diverged" in res.stderr and str(out) in res.stderr
    assert "non-finite (NaN or inf) weights" in res.stderr
    for ckpt in (out / "checkpoints").glob("iter_*"):
        model = PPO.load(ckpt / "agent.zip", device="cpu")
        assert all(bool(torch.isfinite(p).all()) for p in model.policy.parameters())


def test_ppo_predicts_the_actions_sb3_predicts_bit_for_bit():
    cfg = resolve(
        RunConfig.model_validate(
            {
                "env": {"name": "point_mass"},
                "agent": {"name": "ppo"},
                "train": {"n_envs": 4, "steps_per_iteration": 256},
            }
        ),
        "test",
    )
    session = Session.build(cfg)
    agent, model = session.agent, session.agent.model
    agent.learn(256)  # weights away from their initialisation
    rng = np.random.default_rng(0)
    obs = rng.standard_normal((50, *model.observation_space.shape)).astype(np.float32)
    assert _predicts_gaussian_mean(model.policy, obs)  # sprl's own path, not SB3's
    sb3 = lambda o, det=True: model.predict(o, deterministic=det)[0]  # noqa: E731
    for batch in (obs, obs[:1], obs.astype(np.float64)):
        model.policy.set_training_mode(True)  # where PPO's update leaves it
        ours = agent.predict(batch, deterministic=True)
        assert not any(m.training for m in model.policy.modules())  # as SB3's predict sets it
        assert ours.dtype == sb3(batch).dtype and ours.shape == (len(batch), 2)
        assert np.array_equal(ours, sb3(batch))
    with torch.no_grad():  # actions far outside the box: both clip them the same
        model.policy.action_net.weight.mul_(1e4)
    clipped = agent.predict(obs)
    assert np.array_equal(clipped, sb3(obs))
    assert (np.abs(clipped) == model.action_space.high).any()
    # A single unbatched observation and stochastic actions are SB3's own.
    assert np.array_equal(agent.predict(obs[0]), sb3(obs[0]))
    torch.manual_seed(1)
    stochastic = agent.predict(obs, deterministic=False)
    torch.manual_seed(1)
    assert np.array_equal(stochastic, sb3(obs, False))
    session.vec.close()
