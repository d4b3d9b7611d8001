"""Plugin discovery: listing without imports, de-duplication, contract checks, errors."""

from __future__ import annotations

import importlib.metadata as md
import subprocess
import sys
import types

import pytest

from sprlcli import registry
from sprlcli.api import API_VERSION, DEPRECATED_API_VERSIONS, Curriculum, PluginParams, Snapshot
from sprlcli.errors import PluginError


class _Dist:
    def __init__(self, name: str, version: str) -> None:
        self.metadata = {"Name": name}
        self.version = version


def _fake_entry_points(monkeypatch, eps: list[tuple[str, str, str]]) -> None:
    """Replace the sprl.curricula group by (name, value, distribution) entries."""
    real = md.entry_points

    def fake(group=None, **kw):
        if group != "sprl.curricula":
            return real(group=group, **kw)
        out = []
        for name, value, dist in eps:
            ep = md.EntryPoint(name=name, value=value, group=group)
            object.__setattr__(ep, "dist", _Dist(dist, "9.9"))
            out.append(ep)
        return out

    monkeypatch.setattr(registry.md, "entry_points", fake)
    registry.list_plugins.cache_clear()


@pytest.fixture(autouse=True)
def _clear_cache():
    registry.list_plugins.cache_clear()
    yield
    registry.list_plugins.cache_clear()


class GoodCurriculum(Curriculum):
    api_version = API_VERSION
    Params = PluginParams

    def sample(self, n):
        raise NotImplementedError

    def snapshot(self):
        return Snapshot(particles=None)


class OldCurriculum(GoodCurriculum):
    api_version = 0  # older than any version this sprl still loads


class V1Curriculum(GoodCurriculum):
    """As a plugin written for API version 1 declares itself."""

    api_version = 1


class Incomplete(Curriculum):
    api_version = API_VERSION


@pytest.fixture
def fake_module(monkeypatch):
    mod = types.ModuleType("fake_sprl_plugins")
    mod.Good = GoodCurriculum
    mod.Old = OldCurriculum
    mod.V1 = V1Curriculum
    mod.Incomplete = Incomplete
    mod.NotAClass = 42
    monkeypatch.setitem(sys.modules, "fake_sprl_plugins", mod)
    return mod


def test_builtins_are_listed_with_their_distribution():
    names = {p.name: p for p in registry.list_plugins("curricula")}
    assert {"default", "random"} <= set(names)
    assert names["random"].distribution == "sprl"
    assert {p.name for p in registry.list_plugins("envs")} >= {"point_mass"}
    assert {p.name for p in registry.list_plugins("agents")} >= {"ppo", "sac"}


def test_listing_imports_no_plugin():
    code = (
        "import sys; from sprlcli import registry\n"
        "[registry.list_plugins(k) for k in registry.GROUPS]\n"
        "prefixes = ('sprl_envs', 'sprl_curricula', 'sprl_agents')\n"
        "bad = [m for m in sys.modules if m.startswith(prefixes)]\n"
        "assert not bad, bad\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_duplicate_entry_points_are_listed_once(monkeypatch, fake_module):
    _fake_entry_points(
        monkeypatch,
        [
            ("good", "fake_sprl_plugins:Good", "dist-a"),
            ("good", "fake_sprl_plugins:Good", "dist-a"),
        ],
    )
    assert [p.name for p in registry.list_plugins("curricula")] == ["good"]


def test_unknown_name_suggests_the_closest(monkeypatch, fake_module):
    _fake_entry_points(monkeypatch, [("good", "fake_sprl_plugins:Good", "dist-a")])
    with pytest.raises(PluginError) as exc:
        registry.load("curricula", "goood")
    assert "did you mean 'good'" in exc.value.message.lower()
    assert exc.value.exit_code == 4


@pytest.mark.parametrize(
    ("value", "cause"),
    [
        ("fake_sprl_plugins:Old", "api_version"),
        ("fake_sprl_plugins:Incomplete", "does not implement sample"),
        ("fake_sprl_plugins:NotAClass", "subclass of sprlcli.api.Curriculum"),
        ("fake_sprl_plugins:Missing", "AttributeError"),
        ("no_such_module_xyz:Thing", "ModuleNotFoundError"),
    ],
)
def test_broken_plugin_message_names_everything(monkeypatch, fake_module, value, cause):
    _fake_entry_points(monkeypatch, [("broken", value, "dist-b")])
    with pytest.raises(PluginError) as exc:
        registry.load("curricula", "broken")
    msg = exc.value.message
    for part in ("sprl.curricula", "'broken'", "dist-b", "9.9", value, cause):
        assert part in msg, (part, msg)


def test_a_v1_plugin_loads_with_a_notice_naming_it_and_its_distribution(monkeypatch, fake_module):
    assert API_VERSION == 2 and 1 in DEPRECATED_API_VERSIONS
    _fake_entry_points(monkeypatch, [("v1", "fake_sprl_plugins:V1", "dist-c")])
    with pytest.warns(registry.PluginDeprecationWarning) as caught:
        assert registry.load("curricula", "v1") is V1Curriculum
    (notice,) = [str(w.message) for w in caught]
    assert "\n" not in notice and "curriculum 'v1'" in notice and "dist-c 9.9" in notice
    assert "version 1" in notice and "version 2" in notice
    with pytest.warns(registry.PluginDeprecationWarning):
        assert registry.check("curricula")[0].ok  # it still passes `sprl plugins check`


def test_a_curriculum_names_its_params_once_as_the_type_argument():
    class P(PluginParams):
        x: int = 1

    class C(Curriculum[P]):
        def sample(self, n):
            raise NotImplementedError

    class D(C):  # inherits them
        pass

    assert C.Params is P and D.Params is P
    with pytest.raises(TypeError, match=r"Params is PluginParams, but the class derives from"):

        class Wrong(Curriculum[P]):
            Params = PluginParams


def test_check_reports_broken_and_good(monkeypatch, fake_module):
    _fake_entry_points(
        monkeypatch,
        [("good", "fake_sprl_plugins:Good", "dist-a"), ("old", "fake_sprl_plugins:Old", "dist-a")],
    )
    results = {r.info.name: r for r in registry.check("curricula")}
    assert results["good"].ok and not results["old"].ok
    assert "api_version" in results["old"].error


def test_cli_plugins_check_exit_codes(sprl):
    ok = sprl("plugins", "check", "point_mass")
    assert ok.returncode == 0, ok.stderr
    unknown = sprl("plugins", "check", "no_such_plugin")
    assert unknown.returncode == 4
    assert "Traceback" not in unknown.stderr


def test_from_params_validates_a_mapping_and_takes_a_params_instance():
    """Every plugin kind is built through from_params, from a mapping, None or a Params."""
    import numpy as np
    from pydantic import ValidationError

    from sprlcli.api import Agent, AgentContext, CurriculumContext
    from sprlcli.testing import SPACE, SyntheticBatch
    from sprlcli.vecenv import CurriculumVecEnv

    curriculum = registry.load("curricula", "alp_gmm")
    rng = np.random.default_rng(0)
    ctx = CurriculumContext(space=SPACE, target=None, initial=None, rng=rng, gamma=0.9)
    built = curriculum.from_params({"p_rand": 0.5}, ctx)
    assert isinstance(built, curriculum) and built.params.p_rand == 0.5
    assert curriculum.from_params(None, ctx).params == curriculum.Params()
    assert curriculum.from_params(built.params, ctx).params is built.params
    with pytest.raises(ValidationError, match="p_rand"):
        curriculum.from_params({"p_rand": 2.0}, ctx)

    agent: type[Agent] = registry.load("agents", "ppo")
    vec = CurriculumVecEnv(SyntheticBatch(2), lambda k: SPACE.uniform(k, ctx.rng), 0.9, 10)
    actx = AgentContext(seed=0, gamma=0.9, steps_per_iteration=64, n_envs=2)
    ppo = agent.from_params({"n_epochs": 2}, vec, actx)
    assert isinstance(ppo, agent) and ppo.model.n_epochs == 2


class CrashingCurriculum(GoodCurriculum):
    """A third-party curriculum with a bug in its constructor."""

    def __init__(self, params, ctx):
        super().__init__(params, ctx)
        raise TypeError("unsupported operand type(s) for +: 'int' and 'NoneType'")


class RefusingCurriculum(GoodCurriculum):
    """A curriculum that rejects its (valid) parameters for the given context space."""

    def __init__(self, params, ctx):
        super().__init__(params, ctx)
        raise ValueError("needs a 2-D context space, got 3 dimensions " + "x" * 400)


class NeedyCurriculum(GoodCurriculum):
    """A curriculum whose optional dependency is not installed."""

    def __init__(self, params, ctx):
        super().__init__(params, ctx)
        import sprl_no_such_package_xyz  # noqa: F401


def test_a_plugin_failing_while_it_builds_is_named_with_its_distribution(monkeypatch, fake_module):
    """A bug in a plugin's constructor is the plugin's error (exit 4, its distribution named);
    a ValueError is its parameters' (exit 3); neither is an "unexpected failure"."""
    import sprlcli.pyapi as pyapi
    from sprlcli.errors import ConfigError

    fake_module.Crashing = CrashingCurriculum
    fake_module.Refusing = RefusingCurriculum
    fake_module.Needy = NeedyCurriculum
    _fake_entry_points(
        monkeypatch,
        [
            ("crashing", "fake_sprl_plugins:Crashing", "dist-c"),
            ("refusing", "fake_sprl_plugins:Refusing", "dist-r"),
            ("needy", "fake_sprl_plugins:Needy", "dist-n"),
        ],
    )
    with pytest.raises(PluginError) as crashed:
        pyapi.make_curriculum("crashing", space=([0.0, 0.0], [1.0, 1.0]))
    msg = crashed.value.message
    for part in ("'crashing'", "dist-c", "9.9", "fake_sprl_plugins:Crashing", "TypeError"):
        assert part in msg, (part, msg)
    assert "'int' and 'NoneType'" in msg and "--debug" in msg
    assert crashed.value.exit_code == 4
    assert isinstance(crashed.value.__cause__, TypeError)  # --debug shows the real traceback

    with pytest.raises(ConfigError) as refused:
        pyapi.make_curriculum("refusing", space=([0.0, 0.0], [1.0, 1.0]))
    msg = refused.value.message
    assert "curriculum 'refusing' cannot be built" in msg
    assert "needs a 2-D context space, got 3 dimensions" in msg  # the reason, unmangled
    assert len(msg) < 300 and refused.value.exit_code == 3

    # A missing package is named as such, not as a bug in the plugin's code.
    with pytest.raises(PluginError) as needy:
        pyapi.make_curriculum("needy", space=([0.0, 0.0], [1.0, 1.0]))
    msg = needy.value.message
    assert "needs 'sprl_no_such_package_xyz'" in msg and "dist-n" in msg, msg
    assert "fault in the plugin's code" not in msg and needy.value.exit_code == 4


class OutOfMemoryError(RuntimeError):
    """Named as torch's (torch.OutOfMemoryError, torch.cuda.OutOfMemoryError)."""


class GreedyCurriculum(GoodCurriculum):
    """A curriculum too big for the machine; ``failure`` is the allocation error it meets."""

    def __init__(self, params, ctx):
        super().__init__(params, ctx)
        raise self.failure


@pytest.mark.parametrize(
    "failure",
    [
        MemoryError(),
        OutOfMemoryError("CUDA out of memory. Tried to allocate 20.00 GiB"),
        RuntimeError("[enforce fail at alloc_cpu.cpp:117] DefaultCPUAllocator: out of memory"),
    ],
    ids=["python", "torch", "runtime-error"],
)
def test_running_out_of_memory_while_building_is_not_called_a_plugin_bug(
    monkeypatch, fake_module, failure
):
    """An allocation failure is the machine's limit (exit 1), with what to do about it."""
    import sprlcli.pyapi as pyapi
    from sprlcli.errors import OutOfMemory

    monkeypatch.setattr(GreedyCurriculum, "failure", failure, raising=False)
    fake_module.Greedy = GreedyCurriculum
    _fake_entry_points(monkeypatch, [("greedy", "fake_sprl_plugins:Greedy", "dist-g")])
    with pytest.raises(OutOfMemory) as oom:
        pyapi.make_curriculum("greedy", space=([0.0, 0.0], [1.0, 1.0]))
    msg = oom.value.message
    assert msg.startswith("curriculum 'greedy' ran out of memory while it was being built")
    assert type(failure).__name__ in msg and "--n-envs" in msg and "--device" in msg
    assert "fault in the plugin's code" not in msg and oom.value.exit_code == 1
    assert oom.value.__cause__ is failure


def test_reason_survives_a_message_that_fails_to_render_and_bounds_a_huge_one():
    from sprlcli.errors import reason

    class Unprintable(Exception):
        def __str__(self):
            raise RuntimeError("no")

    assert reason(Unprintable()) == "Unprintable"
    huge = reason(ValueError("word " * 10**6))
    assert len(huge) == 200 and huge.endswith("...")
