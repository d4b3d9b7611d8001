"""Evaluation rolls all target episodes out together, and that changes no result."""

from __future__ import annotations

import numpy as np
import pytest
import sprl_envs.point_mass as pm

from sprlcli.evaluation import run_episodes

ENV = pm.PointMassPlugin(pm.PointMassPlugin.Params())


def gate_seeking_policy(obs: np.ndarray) -> np.ndarray:
    """A fixed numpy controller (no float32 network, so batching cannot change its output):
    aim at the gate while above the wall, then at the goal."""
    x, xdot, y, ydot, gate = obs[:, 0], obs[:, 1], obs[:, 2], obs[:, 3], obs[:, 4]
    target_x = np.where(y > 0.2, gate, 0.0)
    target_y = np.where(y > 0.2, -0.5, -3.0)
    return np.stack([2.0 * (target_x - x) - xdot, 2.0 * (target_y - y) - ydot], axis=1)


def contexts(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.uniform(pm.CONTEXT_LOW, pm.CONTEXT_HIGH, size=(n, 2))


def test_one_policy_forward_per_step_for_all_episodes():
    calls = []

    def policy(obs):
        calls.append(len(obs))
        return gate_seeking_policy(obs)

    res = run_episodes(ENV, policy, contexts(50), seed=1)
    assert len(calls) <= pm.HORIZON and set(calls) == {50}
    assert len(res.returns) == 50 and res.lengths.max() <= pm.HORIZON


def test_batched_equals_sequential_without_noise(monkeypatch):
    """Noise-free dynamics: every episode's numbers are the same bit for bit whether the
    50 episodes are stepped together or one at a time."""
    monkeypatch.setattr(pm, "NOISE_STD", 0.0)
    c = contexts(50)
    batched = run_episodes(ENV, gate_seeking_policy, c, seed=1)
    single = run_episodes(ENV, gate_seeking_policy, c, seed=1, max_slots=1)
    for field in ("discounted_returns", "returns", "successes", "lengths"):
        np.testing.assert_array_equal(getattr(batched, field), getattr(single, field))
    assert 0 < batched.successes.sum() < 50  # both outcomes occur, so the check has teeth


def test_batched_and_sequential_agree_in_distribution_with_noise():
    """With the dynamics noise the two draw it in another order, so per-episode numbers
    differ; the mean discounted return agrees within its standard error."""
    c = contexts(200, seed=2)
    batched = run_episodes(ENV, gate_seeking_policy, c, seed=3)
    single = run_episodes(ENV, gate_seeking_policy, c, seed=4, max_slots=1)
    diff = batched.discounted_returns - single.discounted_returns  # same contexts: paired
    se = diff.std(ddof=1) / np.sqrt(len(diff))
    assert abs(diff.mean()) <= 3 * se + 1e-9
    assert batched.metrics()["success_rate"] == pytest.approx(
        single.metrics()["success_rate"], abs=0.1
    )


def test_an_env_failing_to_build_its_evaluation_batch_is_named(monkeypatch):
    """The evaluation batch is built apart from the training one (another size): a plugin
    failing there is named like one failing at the start of the run (exit 4, its entry point),
    and running out of memory there says so (exit 1)."""
    from sprlcli.errors import OutOfMemory, PluginError

    env = pm.PointMassPlugin(pm.PointMassPlugin.Params())

    def broken(n_envs, seed):
        raise KeyError("slot")

    monkeypatch.setattr(env, "make_batch", broken)
    with pytest.raises(PluginError) as failed:
        run_episodes(env, gate_seeking_policy, contexts(3), seed=1, env_name="point_mass")
    msg = failed.value.message
    assert "'point_mass'" in msg and "sprl_envs.point_mass" in msg and "KeyError" in msg, msg
    assert failed.value.exit_code == 4 and isinstance(failed.value.__cause__, KeyError)
    with pytest.raises(KeyError):  # a library caller that names no env gets the env's error
        run_episodes(env, gate_seeking_policy, contexts(3), seed=1)

    def too_big(n_envs, seed):
        raise MemoryError(f"cannot allocate {n_envs} simulators")

    monkeypatch.setattr(env, "make_batch", too_big)
    with pytest.raises(OutOfMemory) as oom:
        run_episodes(env, gate_seeking_policy, contexts(3), seed=1, env_name="point_mass")
    assert oom.value.exit_code == 1 and "ran out of memory" in oom.value.message
    assert "cannot allocate 3 simulators" in oom.value.message and "--n-envs" in oom.value.message


def test_a_stochastic_evaluation_moves_no_training_and_eval_targets_draw_as_their_runs(
    tmp_path, monkeypatch
):
    """With a stochastic protocol the policy samples from torch's global RNG, which training
    draws from too. A run also evaluated on mu2 must still train exactly as a run evaluated
    on mu2 alone, and report for mu2 what that run reports (the premise of shared runs)."""
    import dataclasses

    from sprl_envs.point_mass import PointMassPlugin

    import sprl

    plain = PointMassPlugin.evaluation
    monkeypatch.setattr(
        PointMassPlugin,
        "evaluation",
        lambda self: dataclasses.replace(plain(self), deterministic=False),
    )
    budget = dict(
        curriculum="random", iterations=3, steps_per_iteration=512, n_envs=4, n_offset=0,
        eval_every=1, eval_episodes=6,
    )  # fmt: skip
    both = sprl.train(target="mu1", eval_targets=["mu2"], out=tmp_path / "both", **budget)
    alone = sprl.train(target="mu2", out=tmp_path / "alone", **budget)
    assert len(both.rows) == len(alone.rows) == 3
    for a, b in zip(both.rows, alone.rows, strict=True):
        assert a["train_discounted_return"] == b["train_discounted_return"]
        assert a["eval_mu2_discounted_return"] == b["eval_discounted_return"]
        assert a["eval_mu2_success_rate"] == b["eval_success_rate"]
