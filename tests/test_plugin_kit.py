"""The public plugin test kit (``sprlcli.testing``): it passes every installed plugin, catches
plugins that break the contract, and ``sprl plugins check`` cross-checks curriculum tables."""

from __future__ import annotations

import importlib.metadata as md
import json
import re
import sys
import types
from pathlib import Path

import numpy as np
import pytest
from sprl_agents.sb3 import PPOAgent
from sprl_curricula.simple import RandomCurriculum
from sprl_envs.point_mass import PointMassPlugin

from sprlcli import cli, registry
from sprlcli.api import API_VERSION, Curriculum, PluginParams, Snapshot, target_free
from sprlcli.testing import (
    SPACE,
    PluginCheckError,
    check_agent,
    check_curriculum,
    check_env_plugin,
    make_curriculum_context,
)

# Small settings for the built-ins whose defaults take seconds (GoalGAN pretrains 500 GAN
# steps) or whose learned phase the check's ~120 episodes would not reach (PLR replays once
# its buffer is full, ALP-GMM fits its first mixture after n_rollout episodes); a plugin not
# named here is checked with its defaults.
CURRICULUM_PARAMS = {
    "plr": {"buffer_size": 20},
    "alp_gmm": {"n_rollout": 40, "k_max": 4},
    "goal_gan": {
        "gan_steps": 5,
        "pretrain_steps": 5,
        "pretrain_samples": 50,
        "n_rollout": 20,
        "generator_layers": [16],
        "discriminator_layers": [16],
    },
    "vds": {"hidden": [16], "n_candidates": 50, "n_ep": 1, "n_batch": 4},
    "currot": {"n_particles": 100},
    "wb_sprl": {"n_particles": 100},
}
AGENT_PARAMS = {"sac": {"buffer_size": 1000, "learning_starts": 32}}


def installed(kind: str) -> list[str]:
    return [info.name for info in registry.list_plugins(kind)]


@pytest.mark.parametrize("name", installed("curricula"))
def test_every_installed_curriculum_passes_the_kit(name):
    check_curriculum(registry.load("curricula", name), CURRICULUM_PARAMS.get(name))


@pytest.mark.parametrize("name", installed("envs"))
def test_every_installed_env_passes_the_kit(name):
    check_env_plugin(registry.load("envs", name))


@pytest.mark.parametrize("name", installed("agents"))
def test_every_installed_agent_passes_the_kit(name):
    check_agent(registry.load("agents", name), AGENT_PARAMS.get(name))


def test_context_fixture_fills_what_the_loop_would_give():
    ctx = make_curriculum_context(seed=3)
    assert ctx.space is SPACE and ctx.gamma == 0.95 and ctx.horizon == 4
    c = ctx.space.uniform(5, np.random.default_rng(0))
    s0 = ctx.initial_obs_fn(c, ctx.rng)
    assert s0.shape == (5, 3)
    assert ctx.value_fn(s0).shape == (5,) and ctx.policy_fn(s0).shape == (5, 2)
    assert np.array_equal(ctx.rng.random(2), np.random.default_rng(3).random(2))
    # with an env: its space, default target, initial distributions, gamma and horizon
    env_ctx = make_curriculum_context(env=PointMassPlugin)
    plugin = PointMassPlugin(PointMassPlugin.Params())
    assert env_ctx.space == plugin.context_space and env_ctx.gamma == PointMassPlugin.gamma
    assert env_ctx.horizon == PointMassPlugin.horizon
    np.testing.assert_allclose(env_ctx.initial_obs_fn(c, None)[:, -2:], c, rtol=1e-6)


# --------------------------------------------------------------------------- broken plugins


class _UndeclaredShift(Curriculum[PluginParams]):
    """Uniform samples shifted by a counter that update() advances, its state undeclared."""

    api_version = API_VERSION

    def __init__(self, params, ctx) -> None:
        super().__init__(params, ctx)
        self.shift = 0.0

    def sample(self, n: int) -> np.ndarray:
        span = self.ctx.space.high - self.ctx.space.low
        u = (self.rng.random((n, self.ctx.space.dim)) * 0.5 + 0.1 * self.shift) % 1.0
        return self.ctx.space.low + u * span

    def update(self, batch) -> dict:
        self.shift += 1.0
        return {}


class _Tiny(_UndeclaredShift):
    """The stateful reference curriculum: its counter declared."""

    state_fields = ("shift",)


class _SnapshotDraws(_Tiny):
    def snapshot(self) -> Snapshot:
        return Snapshot(particles=self.ctx.space.uniform(10, self.rng))


class _ForgetsShift(_Tiny):
    """Overrides the state methods (as a v1 curriculum did) and keeps only the RNG."""

    def state_dict(self) -> dict:
        return {"rng": self.rng.bit_generator.state}

    def load_state_dict(self, state: dict) -> None:
        self.rng.bit_generator.state = state["rng"]


class _HiddenShift(_UndeclaredShift):
    """The undeclared counter hides in an object the field check cannot compare: the next
    samples tell."""

    @property
    def shift(self) -> float:
        return self.box.shift

    @shift.setter
    def shift(self, value: float) -> None:
        self.box = types.SimpleNamespace(shift=value)


class _NoSuchField(_Tiny):
    state_fields = ("shfit",)


class _OutOfBox(_Tiny):
    def sample(self, n: int) -> np.ndarray:
        out = super().sample(n)
        out[0] = self.ctx.space.high + 1.0
        return out


class _BadWeights(_Tiny):
    def snapshot(self) -> Snapshot:
        return Snapshot(particles=self.ctx.space.uniform(4, np.random.default_rng(0)),
                        weights=np.full(4, 0.3))  # fmt: skip


class _ReadsTargetInUpdate(_Tiny):
    """Claims to ignore the target but moves towards it at each update (its first samples
    are the same on every target: the check must play episodes to see it)."""

    uses_target = False

    def update(self, batch) -> dict:
        self.shift += float(self.ctx.target.sample(1, np.random.default_rng(0))[0, 0])
        return {}


class _EmptyBatchFails(_Tiny):
    def update(self, batch) -> dict:
        super().update(batch)
        return {"mean": float(np.max(batch.returns))}  # max of an empty array raises


@pytest.mark.parametrize(
    ("cls", "prop"),
    [
        (_SnapshotDraws, "snapshot keeps the rng"),
        (_ForgetsShift, "state fields round trip"),
        (_UndeclaredShift, "state fields round trip"),
        (_HiddenShift, "state round trip"),
        (_NoSuchField, "state_fields"),
        (_OutOfBox, "sample"),
        (_BadWeights, "snapshot"),
        (_EmptyBatchFails, "empty update"),
        (_ReadsTargetInUpdate, "uses_target"),
    ],
)
def test_the_kit_names_the_plugin_and_the_broken_property(cls, prop):
    check_curriculum(_Tiny)  # the reference passes
    with pytest.raises(PluginCheckError) as exc:
        check_curriculum(cls)
    assert exc.value.prop == prop
    assert cls.__qualname__ in str(exc.value) and f"'{prop}'" in str(exc.value)
    assert isinstance(exc.value, AssertionError)  # pytest shows it as a failed assertion


def test_the_kit_plays_episodes_of_both_kinds_and_transitions():
    """The synthetic env reaches a curriculum as the loop would: about 40 episodes an
    iteration, successes that terminate early and time-limit ends, every step observed."""
    seen: list = []

    class Recorder(_Tiny):
        needs_transitions = True

        def observe_transitions(self, obs, actions, rewards, next_obs, dones, contexts):
            seen.append(("step", obs.shape, actions.shape, contexts.shape))

        def update(self, batch):
            seen.append(("update", len(batch), set(batch.lengths.tolist())))
            return super().update(batch)

    check_curriculum(Recorder)
    updates = [s for s in seen if s[0] == "update"]
    assert all(n >= 30 for _, n, _ in updates[:-1]) and updates[-1][1] == 0  # then the empty
    assert {2, 4} <= set().union(*(lengths for *_, lengths in updates))
    assert ("step", (8, 3), (8, 2), (8, 2)) in seen


def test_requires_must_name_context_fields():
    class Typo(_Tiny):
        requires = ("value_fun",)

    with pytest.raises(PluginCheckError, match=r"requires names \['value_fun'\]"):
        check_curriculum(Typo)


def test_snapshot_that_moves_hidden_state_is_caught():
    class UsesNumpyGlobal(RandomCurriculum):
        def sample(self, n):
            seed = np.random.randint(2**31)  # noqa: NPY002 - the bug under test
            return self.ctx.space.uniform(n, np.random.default_rng(seed))

    with pytest.raises(PluginCheckError, match="outside ctx.rng"):
        check_curriculum(UsesNumpyGlobal)


def test_env_and_agent_checks_name_what_is_broken():
    class NoSuchTarget(PointMassPlugin):
        default_target = "mu3"

    with pytest.raises(PluginCheckError, match="default_target 'mu3' is not one of"):
        check_env_plugin(NoSuchTarget)

    class ForgetfulPPO(PPOAgent):
        def load(self, path: str) -> None:
            pass

    with pytest.raises(PluginCheckError, match="save / load"):
        check_agent(ForgetfulPPO, {"n_epochs": 1}, learn_steps=0)

    class PolicyForgetfulPPO(PPOAgent):  # what sprl evaluate and sprl watch call
        def load_policy(self, path: str) -> None:
            pass

    with pytest.raises(PluginCheckError, match=r"load_policy\(\) predicts other actions"):
        check_agent(PolicyForgetfulPPO, {"n_epochs": 1}, learn_steps=0)


# --------------------------------------------------------------------------- plugins check


class _TypoTable(PointMassPlugin):
    agent_table = {"ppoo": {"n_epochs": 4}, "sac": {"batch_size": 64}}  # a misspelled agent
    curriculum_table = {
        "wb_sprll": {"delta": 4.0},  # misspelled curriculum
        "currot": {"dleta": 4.0, "epsilon": 0.25},  # misspelled parameter
        "g_sprl": {"delta": 4.0},  # fine
    }


@pytest.fixture
def typo_env(monkeypatch):
    """An installed env 'typo_env' whose curriculum_table has two typos."""
    mod = types.ModuleType("fake_sprl_env")
    mod.TypoTable = _TypoTable
    monkeypatch.setitem(sys.modules, "fake_sprl_env", mod)
    real = md.entry_points

    def fake(group=None, **kw):
        eps = list(real(group=group, **kw))
        if group == "sprl.envs":
            eps.append(md.EntryPoint(name="typo_env", value="fake_sprl_env:TypoTable", group=group))
        return eps

    monkeypatch.setattr(registry.md, "entry_points", fake)
    registry.list_plugins.cache_clear()
    yield
    registry.list_plugins.cache_clear()


def test_plugins_check_reports_curriculum_table_typos(typo_env, capfd):
    problems = registry.env_table_problems(_TypoTable, "typo_env")
    assert len(problems) == 3, problems
    assert "env 'typo_env' agent_table['ppoo']" in problems[0]
    assert "Did you mean 'ppo'?" in problems[0]
    assert "env 'typo_env' curriculum_table['wb_sprll']" in problems[1]
    assert "Did you mean 'wb_sprl'?" in problems[1]
    assert "curriculum_table['currot']" in problems[2] and "dleta" in problems[2]
    assert "did you mean 'delta'?" in problems[2]

    with pytest.raises(SystemExit) as exit_:
        cli.main(["plugins", "check", "typo_env", "--json"])
    assert exit_.value.code == 4
    captured = capfd.readouterr()  # --json writes to the real stdout
    (row,) = json.loads(captured.out)
    assert row["name"] == "typo_env" and row["ok"] is False
    assert "Did you mean 'wb_sprl'?" in row["error"] and "did you mean 'delta'?" in row["error"]
    # the kit runs the same cross-check
    with pytest.raises(PluginCheckError, match="curriculum_table"):
        check_env_plugin(_TypoTable)


def test_the_docs_show_the_example_plugins_own_tests():
    """docs/plugins.md's "Testing your plugin" snippet is tests/plugin_pkg's test, verbatim."""
    repo = Path(__file__).resolve().parents[1]
    doc = (repo / "docs" / "plugins.md").read_text().split("## Testing your plugin")[1]
    snippet = re.search(r"```python\n(.*?)```", doc, flags=re.DOTALL).group(1)
    header, _, code = snippet.partition("\n")
    assert "tests/test_fixed_context.py" in header
    assert code in (repo / "tests/plugin_pkg/tests/test_fixed_context.py").read_text()


def test_only_a_class_that_says_so_itself_is_target_free():
    """A subclass of Random may sample from the target: an inherited uses_target = False
    must not get its runs shared (the kit does not check it either)."""

    class TowardsTarget(RandomCurriculum):
        def sample(self, n):
            return self.ctx.space.project(self.ctx.target.sample(n, self.rng))

    class StillFree(RandomCurriculum):
        uses_target = False

    assert target_free(RandomCurriculum) and target_free(StillFree)
    assert not target_free(TowardsTarget)
    check_curriculum(TowardsTarget)  # passes: it reads the target, and does not claim not to
