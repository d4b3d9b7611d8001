"""Config resolution: overrides, paper defaults, and errors that name what and where."""

from __future__ import annotations

from pathlib import Path

import pytest

from sprlcli import config as cfgmod
from sprlcli.errors import ConfigError, PluginError


def resolve(sets=(), flags=None, data=None):
    raw = cfgmod.build_raw(data or {}, flags or {}, list(sets))
    return cfgmod.resolve(cfgmod.validate(raw, "test"), "test")


def test_defaults_come_from_the_env_and_flags_override_them():
    cfg = resolve(flags={"env.name": "point_mass", "curriculum.name": "random"})
    assert cfg.env.target == "mu1" and cfg.agent.name == "ppo"
    assert cfg.train.steps_per_iteration == 4096 and cfg.train.n_offset == 5
    assert cfg.agent.params["n_epochs"] == 4 and cfg.agent.params["gae_lambda"] == 0.99
    cfg = resolve(["agent.learning_rate=1e-4", "agent.n_epochs=2", "train.n_envs=4"])
    assert cfg.agent.params["learning_rate"] == 1e-4 and cfg.agent.params["n_epochs"] == 2
    assert cfg.train.n_envs == 4


def test_the_core_takes_the_agent_and_its_n_envs_from_the_plugins(monkeypatch):
    """No agent named in the core: the env names its default, the agent its n_envs."""
    from sprl_agents.sb3 import PPOAgent
    from sprl_envs.point_mass import PointMassPlugin

    monkeypatch.setattr(PPOAgent, "default_n_envs", classmethod(lambda cls, n_step, h: 2))
    assert resolve().train.n_envs == 2
    monkeypatch.setattr(PointMassPlugin, "default_agent", None)
    with pytest.raises(ConfigError, match="names no default agent"):
        resolve()
    assert resolve(flags={"agent.name": "sac"}).agent.name == "sac"


def test_file_then_flags_then_set(tmp_path: Path):
    f = tmp_path / "c.yaml"
    f.write_text("train: {seed: 3, iterations: 7}\ncurriculum: {name: random}\n")
    raw = cfgmod.build_raw(cfgmod.load_yaml(f), {"train.seed": 5}, ["train.iterations=9"])
    cfg = cfgmod.validate(raw, str(f))
    assert (cfg.train.seed, cfg.train.iterations, cfg.curriculum.name) == (5, 9, "random")


@pytest.mark.parametrize(
    ("sets", "needle"),
    [
        (["agent.lerning_rate=1"], "did you mean 'learning_rate'"),
        (["agent.learning_rate=abc"], "learning_rate"),
        (["train.iteratons=3"], "did you mean 'iterations'"),
        (["train.iterations=zero"], "train.iterations"),
        (["env.target=mu3"], "Allowed: mu1, mu2"),
        (["train.eval_targets=[mu3]"], "train.eval_targets in test: env 'point_mass' has no"),
        (["env.target=mu1", "train.eval_targets=[mu1]"], "'mu1' is the run's own target"),
        (["env.target=mu1", "train.eval_targets=[mu2, mu2]"], "'mu2' is named twice"),
        (
            ["env.name=maze", "train.eval_targets=[feasible]"],
            "evaluated on every run of env 'maze' already",
        ),
    ],
)
def test_bad_values_are_config_errors(sets, needle):
    with pytest.raises(ConfigError) as exc:
        resolve(sets)
    assert needle in exc.value.message
    assert exc.value.exit_code == 3


def test_unknown_plugin_is_a_plugin_error():
    with pytest.raises(PluginError) as exc:
        resolve(["curriculum.name=randm"])
    assert "did you mean 'random'" in exc.value.message.lower()


def test_malformed_yaml_names_the_line(tmp_path: Path):
    f = tmp_path / "bad.yaml"
    f.write_text("train:\n  seed: [1, 2\n")
    with pytest.raises(ConfigError) as exc:
        cfgmod.load_yaml(f)
    assert str(f) in exc.value.message and "line" in exc.value.message


def test_set_values_are_parsed_as_yaml():
    assert cfgmod.parse_set("a.b=[1, 2]") == (["a", "b"], [1, 2])
    assert cfgmod.parse_set("a=true") == (["a"], True)
    with pytest.raises(ConfigError):
        cfgmod.parse_set("no_equals_sign")


def test_eval_targets_resolve_and_only_a_set_one_enters_the_trained_settings():
    cfg = resolve(["env.target=mu1", "train.eval_targets=[mu2]"])
    assert cfg.train.eval_targets == ["mu2"]
    assert cfgmod.trained_settings(cfg)["train"]["eval_targets"] == ["mu2"]
    # A run trained before the field existed resumes without a note about it.
    assert "eval_targets" not in cfgmod.trained_settings(resolve())["train"]
