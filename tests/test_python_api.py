"""`import sprl`: the doc's snippets run as written; the wrapper reports episodes exactly once."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import sprl

DOC = Path(__file__).resolve().parents[1] / "docs" / "python-api.md"
SNIPPETS = re.findall(r"```python\n(.*?)```", DOC.read_text(), flags=re.DOTALL)


def test_import_sprl_is_cheap_and_lists_its_api():
    code = "import sys, sprl; assert 'torch' not in sys.modules; print(sorted(sprl.__all__))"
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    for name in ("train", "load_run", "make_curriculum", "make_env", "CurriculumWrapper"):
        assert name in res.stdout


@pytest.fixture(scope="module")
def doc_folder(tmp_path_factory) -> Path:
    """One empty folder for all snippets: later ones read what earlier ones wrote."""
    return tmp_path_factory.mktemp("python-api-doc")


@pytest.mark.parametrize("index", range(len(SNIPPETS)))
def test_doc_snippet_runs(index, doc_folder, monkeypatch, capsys):
    assert len(SNIPPETS) >= 5
    monkeypatch.chdir(doc_folder)
    code = compile(SNIPPETS[index], f"{DOC.name} snippet {index + 1}", "exec")
    exec(code, {"__name__": "__main__"})
    assert capsys.readouterr().out.strip()  # every snippet shows something


def test_wrapper_draws_contexts_reports_each_episode_once_and_updates_every_n():
    curriculum = sprl.make_curriculum("random", space=([-4.0, 0.5], [4.0, 8.0]), seed=3)
    seen, updates = [], []
    curriculum.observe = lambda batch: seen.append(batch)  # what the loop would deliver
    curriculum.update = lambda batch: updates.append(len(batch)) or {"n": len(batch)}
    env = sprl.CurriculumWrapper(sprl.make_env("point_mass"), curriculum, update_every=2)
    obs, _ = env.reset(seed=0)
    np.testing.assert_allclose(obs[-2:], env.context, rtol=1e-6)  # the drawn context is played
    contexts, returns, ret = [env.context.copy()], [], 0.0
    while env.episodes < 5:
        obs, reward, terminated, truncated, _ = env.step(np.zeros(2))
        ret += reward
        if terminated or truncated:
            returns.append(ret)
            ret = 0.0
            obs, _ = env.reset()
            contexts.append(env.context.copy())
    assert [len(b) for b in seen] == [1] * 5  # every episode once, as it finished
    np.testing.assert_allclose([b.contexts[0] for b in seen], contexts[:5])
    np.testing.assert_allclose([b.returns[0] for b in seen], returns)
    assert updates == [2, 2] and env.update_log[-1] == {
        "after_episodes": 4,
        "batch_episodes": 2,
        "n": 2,
    }
    assert env.update() == {"n": 1} and updates[-1] == 1  # by hand: the one left over
    # a context given by the caller is played and reported as given
    obs, _ = env.reset(options={"context": np.array([-3.0, 0.5])})
    np.testing.assert_allclose(obs[-2:], [-3.0, 0.5])


def test_api_errors_name_what_and_where(tmp_path):
    with pytest.raises(sprl.SprlError, match="Did you mean 'n_envs'"):
        sprl.train(n_env=4, out=tmp_path / "x")
    with pytest.raises(sprl.SprlError, match="needs value_fn"):
        sprl.make_curriculum("plr", env="point_mass")
    with pytest.raises(sprl.SprlError, match="needs env=NAME or space"):
        sprl.make_curriculum("random")
    with pytest.raises(sprl.SprlError, match="unknown parameter"):
        sprl.make_curriculum("wb_sprl", env="point_mass", dleta=3)
    with pytest.raises(sprl.SprlError, match="not a sprl run directory"):
        sprl.load_run(tmp_path)
    assert not (tmp_path / "x").exists()


TINY = dict(iterations=2, steps_per_iteration=512, n_envs=4, eval_episodes=4, n_offset=0)


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory) -> Path:
    return sprl.train(**TINY, out=tmp_path_factory.mktemp("api") / "run").path


def _damaged(run: Path, tmp: Path, name: str, content: bytes | None) -> Path:
    """A copy of ``run`` whose file ``name`` holds ``content`` (None: is a folder)."""
    copy = tmp / "copy"
    shutil.copytree(run, copy)
    target = copy / name
    target.unlink(missing_ok=True)
    if content is None:
        target.mkdir()
    else:
        target.write_bytes(content)
    return copy


@pytest.mark.parametrize(
    "name, content, match",
    [
        ("metrics.csv", b"\xff\xfe\x00binary", "metrics.csv is not a metrics table"),
        ("metrics.csv", None, "metrics.csv is not a metrics table"),
        ("config.yaml", b"", "config.yaml is empty"),
        ("config.yaml", b"env: {name: point_mass}\n", "does not set"),
    ],
)
def test_load_run_refuses_what_evaluate_and_resume_refuse(tiny_run, tmp_path, name, content, match):
    with pytest.raises(sprl.ConfigError, match=match):
        sprl.load_run(_damaged(tiny_run, tmp_path, name, content))


def test_load_run_names_bad_rows_and_update_lines(tiny_run, tmp_path):
    run = _damaged(tiny_run, tmp_path, "updates.jsonl", b'{"accepted": true}\n{not json\n')
    with open(run / "metrics.csv", "a") as fh:
        fh.write("3,4,5," + ",".join(["9"] * 80) + "\n")
    with pytest.raises(sprl.ConfigError, match="line 4 has more cells than the header"):
        sprl.load_run(run)
    (run / "metrics.csv").write_bytes((tiny_run / "metrics.csv").read_bytes())
    loaded = sprl.load_run(run)
    assert loaded.final["iteration"] == 2
    with pytest.raises(sprl.ConfigError, match=r"updates.jsonl, line 2, is not JSON"):
        loaded.updates()
    with pytest.raises(sprl.ConfigError, match="takes a path"):
        sprl.load_run(None)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"on_event": 5}, "on_event=...\\) takes a function"),
        ({"config": [1, 2]}, "config=...\\) takes a YAML file's path or a mapping"),
        ({"set": [3]}, "takes strings PATH=VALUE"),
        ({"out": ""}, "out=...\\) takes a path"),
        ({"out": 5}, "out=...\\) takes a path"),
    ],
)
def test_train_refuses_bad_arguments_before_making_a_folder(kwargs, match, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(sprl.ConfigError, match=match):
        sprl.train(**TINY, **{"out": tmp_path / "run", **kwargs})
    assert list(tmp_path.iterdir()) == []


def test_train_takes_one_set_string_and_expands_home(tmp_path, monkeypatch):
    monkeypatch.setenv("HOME", str(tmp_path))
    run = sprl.train(**{**TINY, "iterations": 1}, set="agent.learning_rate=1e-4", out="~/r")
    assert run.path == tmp_path / "r" and run.config.agent.params["learning_rate"] == 1e-4


def test_api_refuses_bad_contexts_spaces_and_settings_with_sprl_errors():
    """docs/python-api.md promises SprlError: not numpy's reshape error, an OverflowError
    from an infinite box, or a NaN context the simulator would quietly play."""
    env = sprl.make_env("point_mass")
    for bad in ([1.0, 2.0, 3.0], [np.nan, 1.0], [9.0, 1.0], "abc", ["a", "b"], {"x": 1}):
        with pytest.raises(sprl.ConfigError, match=r"a context is 2 finite numbers, gate_position"):
            env.reset(options={"context": bad})
    with pytest.raises(sprl.ConfigError, match="options is a mapping"):
        env.reset(options=[1])
    obs, _ = env.reset(options={"context": np.array([1.0, 1.0])})
    assert np.all(np.isfinite(obs))
    with pytest.raises(sprl.ConfigError, match="render_mode 'human2'"):
        sprl.make_env("point_mass", render_mode="human2")
    for low in ([-np.inf, 0.0], [np.nan, 0.0]):
        with pytest.raises(sprl.ConfigError, match="must be finite"):
            sprl.make_curriculum("random", space=(low, [1.0, 1.0]))
    cur = sprl.make_curriculum("random", space=([-4.0, 0.5], [4.0, 8.0]))
    with pytest.raises(sprl.ConfigError, match="update_every must be a positive number"):
        sprl.CurriculumWrapper(env, cur, update_every=0)


@pytest.mark.parametrize(
    "env_id, good, bad",
    [
        ("sprl/PointMass-v0", [1.0, 1.0], ([np.nan, 1.0], [1.0, 1.0, 1.0], "ab")),
        ("sprl/Maze-v0", [0.0, 6.0], ([0.0, np.inf], [1.0])),
        ("sprl/PickAndPlace-v0", [0.5], ([np.nan], [0.5, 0.5])),
    ],
)
def test_gymnasium_ids_refuse_contexts_of_the_wrong_size_or_not_finite(env_id, good, bad):
    """A raw gym.make env: a NaN context would play a NaN episode (pick-and-place snapped it
    to the first recorded state), a wrong size failed in numpy's reshape."""
    import gymnasium as gym
    import sprl_envs  # noqa: F401 - registers the ids

    env = gym.make(env_id)
    try:
        obs, _ = env.reset(seed=0, options={"context": np.array(good)})
        assert np.all(np.isfinite(obs))
        for c in bad:
            with pytest.raises(ValueError, match=f"{env_id}: reset.*takes"):
                env.reset(options={"context": c})
    finally:
        env.close()


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"env": 5}, r"env is a plugin name"),
        ({"seed": "a"}, r"a seed is an integer >= 0"),
        ({"seed": -1}, r"a seed is an integer >= 0"),
        ({"gamma": 2.0}, r"gamma is a number in \[0, 1\]"),
        ({"gamma": float("nan")}, r"gamma is a number in \[0, 1\]"),
        ({"target": 3}, r"a target is a distribution"),
        ({"target": sprl.Uniform(np.zeros(3), np.ones(3))}, r"the target is 3-D but .* 2-D"),
        ({"value_fn": 3}, r"value_fn is a function or None"),
        ({"space": ([], [])}, r"at least one context dimension"),
    ],
)
def test_make_curriculum_refuses_what_its_first_update_would_fail_on(kwargs, match):
    args = {"env": "point_mass", **kwargs} if "space" not in kwargs else kwargs
    with pytest.raises(sprl.ConfigError, match=match):
        sprl.make_curriculum("wb_sprl", **args)


def test_wrapper_checks_its_arguments_the_call_order_contexts_and_returns():
    import gymnasium as gym

    cur = sprl.make_curriculum("random", space=([-4.0, 0.5], [4.0, 8.0]), seed=0)
    env = sprl.make_env("point_mass")
    for kwargs, match in [
        ({"update_every": "10"}, "update_every must be a positive number"),
        ({"update_every": 2.5}, "update_every must be a positive number"),
        ({"update_every": True}, "update_every must be a positive number"),
        ({"gamma": 5.0}, r"gamma is a number in \[0, 1\]"),
        ({"gamma": "x"}, r"gamma is a number in \[0, 1\]"),
    ]:
        with pytest.raises(sprl.ConfigError, match=match):
            sprl.CurriculumWrapper(env, cur, **kwargs)
    with pytest.raises(sprl.ConfigError, match="give a curriculum"):
        sprl.CurriculumWrapper(env, "wb_sprl")
    w = sprl.CurriculumWrapper(env, cur)
    with pytest.raises(gym.error.ResetNeeded, match="before reset"):
        w.step(np.zeros(2))
    with pytest.raises(sprl.ConfigError, match="not 2 finite numbers"):
        w.reset(options={"context": [1.0, 2.0, 3.0]})
    w.reset(seed=0)
    done = False
    while not done:
        _, _, terminated, truncated, _ = w.step(np.zeros(2))
        done = terminated or truncated
    with pytest.raises(gym.error.ResetNeeded, match="after the episode ended"):
        w.step(np.zeros(2))
    assert w.episodes == 1
    w.reset()
    with pytest.raises(sprl.TrainingDiverged, match="not reported to the curriculum"):
        while True:
            w.step(np.full(2, np.nan))
    assert w.episodes == 1


def test_distributions_env_arguments_and_make_env_order_are_checked_where_given():
    """Each failed only later: numpy's 'high - low < 0' at the first sample or reset, an
    AttributeError at the maze's reset, a step from a default state before any reset."""
    import gymnasium as gym
    import sprl_envs  # noqa: F401 - registers the ids

    for low, high in (([1.0, 1.0], [0.0, 0.0]), ([np.nan, 0.0], [1.0, 1.0]), ([0.0], [1, 1])):
        with pytest.raises(ValueError, match="bounds must be finite, of one shape"):
            sprl.Uniform(low, high)
    with pytest.raises(ValueError, match="a 2-D mean needs a 2 x 2 covariance"):
        sprl.Gaussian(np.zeros(2), np.eye(3))
    with pytest.raises(ValueError, match="sprl/Maze-v0: target='uniform' is not a 2-D"):
        gym.make("sprl/Maze-v0", target="uniform")
    with pytest.raises(ValueError, match="sprl/StumpTracks-v0: context_low"):
        gym.make("sprl/StumpTracks-v0", context_low=(5.0, 5.0), context_high=(1.0, 1.0))
    env = sprl.make_env("point_mass")
    with pytest.raises(gym.error.ResetNeeded, match="call reset\\(\\) before step"):
        env.step(np.zeros(2))
    env.reset(seed=0)
    assert np.all(np.isfinite(env.step(np.zeros(2))[0]))


def test_more_threads_than_cores_is_said(tmp_path):
    import os

    from sprlcli.threads import oversubscription_note

    cores = len(os.sched_getaffinity(0))
    assert oversubscription_note(cores) is None
    with pytest.warns(RuntimeWarning, match=f"train.threads={cores + 1} is more than the {cores}"):
        sprl.train(**{**TINY, "iterations": 1}, threads=cores + 1, out=tmp_path / "r")


def test_resume_continues_an_interrupted_run_and_extends_a_finished_one(tmp_path):
    def stop_after_first(kind: str, data: dict) -> None:
        if kind == "iteration" and data["iteration"] == 1:
            raise KeyboardInterrupt

    out = tmp_path / "run"
    with pytest.raises(KeyboardInterrupt):
        sprl.train(**{**TINY, "iterations": 3}, out=out, on_event=stop_after_first)
    assert not sprl.load_run(out).complete
    events: list[str] = []
    run = sprl.resume(out, on_event=lambda kind, data: events.append(kind))
    assert run.complete and [r["iteration"] for r in run.rows] == [1, 2, 3]
    assert events.count("iteration") == 2  # only the two iterations it had left
    again = sprl.resume(out)  # complete: nothing to train, the same rows
    assert [r["eval_return"] for r in again.rows] == [r["eval_return"] for r in run.rows]
    assert sprl.resume(out, iterations=4).final["iteration"] == 4
    with pytest.raises(sprl.ConfigError, match="takes a path"):
        sprl.resume("")


def test_resume_of_a_complete_run_writes_a_lost_updates_file_again(tmp_path):
    """The checkpoint holds the updates: a deleted or emptied updates.jsonl of a complete run
    comes back byte for byte (the hint of Run.updates' error), a whole one is not touched."""
    run = sprl.train(**TINY, curriculum="wb_sprl", out=tmp_path / "run")
    updates = run.path / "updates.jsonl"
    whole = updates.read_bytes()
    assert run.updates(), "wb_sprl logs an update per iteration"
    stamp = updates.stat().st_mtime_ns
    sprl.resume(run.path)
    assert updates.stat().st_mtime_ns == stamp
    for damage in (updates.unlink, lambda: updates.write_bytes(b"{not json\n")):
        damage()
        with pytest.warns(RuntimeWarning, match="updates.jsonl did not hold the run's"):
            sprl.resume(run.path)
        assert updates.read_bytes() == whole


def test_errors_name_the_python_arguments_not_the_cli_flags(tiny_run, tmp_path):
    """A Python caller is told overwrite=True and sprl.resume, not --overwrite / --resume."""
    with pytest.raises(sprl.ConfigError) as err:
        sprl.train(**TINY, out=tiny_run)
    assert f"sprl.resume('{tiny_run}')" in str(err.value) and "overwrite=True" in str(err.value)
    assert "--" not in str(err.value)
    users = tmp_path / "mine"
    users.mkdir()
    (users / "notes.txt").write_text("x")
    with pytest.raises(sprl.ConfigError, match=r"Choose another out=\.$"):
        sprl.train(**TINY, out=users)
