"""What sprl guarantees about a user's files and results (docs/guarantees.md)."""

from __future__ import annotations

import csv
import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import pytest
import yaml

from sprlcli.runs import RunDir

TINY = [
    "train",
    "--env",
    "point_mass",
    "--target",
    "mu1",
    "--curriculum",
    "random",
    "--iterations",
    "2",
    "--steps-per-iteration",
    "512",
    "--n-envs",
    "4",
    "--set",
    "train.eval_episodes=4",
]


def _rows(run: Path) -> list[dict[str, str]]:
    with (run / "metrics.csv").open() as fh:
        return list(csv.DictReader(fh))


# --------------------------------------------------------------------------- --overwrite


def test_overwrite_refuses_a_folder_sprl_did_not_make(sprl, tmp_path):
    victim = tmp_path / "v"
    (victim / "sub").mkdir(parents=True)
    (victim / "important.txt").write_text("x")
    res = sprl(*TINY, "--out", str(victim), "--overwrite")
    assert res.returncode == 3, res.stderr
    assert "not a sprl run directory" in res.stderr and "Traceback" not in res.stderr
    assert "--overwrite" not in res.stderr
    assert (victim / "important.txt").read_text() == "x" and (victim / "sub").is_dir()


def test_overwrite_refuses_the_working_directory(sprl, tmp_path):
    (tmp_path / "notes.txt").write_text("mine")
    res = sprl(*TINY, "--out", ".", "--overwrite", cwd=tmp_path)
    assert res.returncode == 3 and "Traceback" not in res.stderr
    assert (tmp_path / "notes.txt").read_text() == "mine"


def test_overwrite_refuses_cwd_even_when_it_is_a_run(sprl, tmp_path):
    run = tmp_path / "run"
    assert sprl(*TINY, "--out", str(run)).returncode == 0
    res = sprl(*TINY, "--out", ".", "--overwrite", cwd=run)
    assert res.returncode == 3 and "working directory" in res.stderr
    assert (run / "COMPLETE").exists()


def test_overwrite_replaces_a_run_directory(sprl, tmp_path):
    run = tmp_path / "run"
    assert sprl(*TINY, "--out", str(run)).returncode == 0
    (run / "stray.txt").write_text("from the old run")
    res = sprl(*TINY, "--out", str(run), "--overwrite")
    assert res.returncode == 0, res.stderr
    assert not (run / "stray.txt").exists() and (run / "COMPLETE").exists()


# --------------------------------------------------------------------------- final metrics row


def test_kill_between_checkpoint_and_metrics_is_repaired_on_resume(sprl, tmp_path, monkeypatch):
    """A kill after the last checkpoint but before metrics.csv: resume rewrites the files."""
    from sprlcli import config as cfgmod
    from sprlcli.training import train

    raw = cfgmod.build_raw(
        {},
        {
            "env.name": "point_mass",
            "env.target": "mu1",
            "curriculum.name": "random",
            "train.iterations": 2,
            "train.steps_per_iteration": 512,
            "train.n_envs": 4,
        },
        ["train.eval_episodes=4", "train.n_offset=0"],
    )
    cfg = cfgmod.resolve(cfgmod.validate(raw, "test"), "test")
    run = RunDir.create(tmp_path / "run", cfg, ["test"])
    real = RunDir.write_metrics

    def killed_at_last_row(self, rows):
        if len(rows) == cfg.train.iterations:
            raise KeyboardInterrupt  # the process dies right after the last checkpoint
        real(self, rows)

    monkeypatch.setattr(RunDir, "write_metrics", killed_at_last_row)
    with pytest.raises(KeyboardInterrupt):
        train(cfg, run)
    monkeypatch.setattr(RunDir, "write_metrics", real)
    assert len(_rows(run.path)) == 1 and run.latest_checkpoint().name == "iter_00002"
    assert not run.is_complete

    res = sprl("train", "--resume", str(run.path))
    assert res.returncode == 0, res.stderr
    assert [r["iteration"] for r in _rows(run.path)] == ["1", "2"]
    assert run.is_complete
    updates = (run.path / "updates.jsonl").read_text().splitlines()
    assert len(updates) == 2  # one update per iteration with n_offset 0


# --------------------------------------------------------------------------- shared fixtures

TINY_SPEC = {
    "name": "tiny",
    "env": {"name": "point_mass"},
    "targets": ["mu1"],
    "agent": {"name": "ppo", "params": {"n_epochs": 1, "batch_size": 128}},
    "curricula": {"default": {}},
    "seeds": 3,
    "train": {
        "iterations": 50,
        "steps_per_iteration": 512,
        "n_offset": 0,
        "n_envs": 4,
        "eval_every": 0,
        "eval_episodes": 4,
    },
    "evaluation": {"metric": "eval_discounted_return", "final_last": 1},
    "profiles": {"paper": {}},
    "claims": [],
}


def _tiny_cfg(iterations: int = 2):
    from sprlcli import config as cfgmod

    flags = {
        "env.name": "point_mass",
        "env.target": "mu1",
        "curriculum.name": "random",
        "train.iterations": iterations,
        "train.steps_per_iteration": 512,
        "train.n_envs": 4,
    }
    raw = cfgmod.build_raw({}, flags, ["train.eval_episodes=4", "train.n_offset=0"])
    return cfgmod.resolve(cfgmod.validate(raw, "test"), "test")


@pytest.fixture(scope="module")
def trained(tmp_path_factory) -> Path:
    """One finished tiny run (2 iterations, checkpoints iter_00001 and iter_00002); copy it."""
    from sprlcli.training import train

    cfg = _tiny_cfg()
    run = RunDir.create(tmp_path_factory.mktemp("trained") / "run", cfg, ["test"])
    train(cfg, run)
    return run.path


@pytest.fixture
def run_copy(trained, tmp_path) -> Path:
    dest = tmp_path / "run"
    shutil.copytree(trained, dest)
    return dest


def _unfinish(run: Path) -> None:
    """Make a finished run look interrupted after its last checkpoint."""
    (run / "COMPLETE").unlink()
    shutil.rmtree(run / "final")


def _tree(root: Path) -> dict[str, tuple[int, int]]:
    """Every path under ``root`` with its size and mtime: equal before and after = untouched."""
    return {
        str(p.relative_to(root)): (p.stat().st_size, p.stat().st_mtime_ns)
        for p in sorted(root.rglob("*"))
    }


def _main(capsys, monkeypatch, *argv: str) -> tuple[int, str]:
    """``sprl ARGV`` in this process (as fast as a library call); its exit code and stderr."""
    from sprlcli import cli

    monkeypatch.setitem(cli._STATE, "debug", False)
    with pytest.raises(SystemExit) as exc:
        cli.main(list(argv))
    captured = capsys.readouterr()
    return exc.value.code, captured.err + captured.out


# --------------------------------------------------------------------------- Ctrl-C, crashes


def _blocking_run(task: dict, stop) -> dict:
    """Stand-in for ``launch.run_one``: starts, then waits for the launcher's stop flag.

    With ``ignore_stop`` in its config it never stops by itself (a very long iteration).
    """
    path = Path(task["path"])
    path.mkdir(parents=True, exist_ok=True)
    (path / "started").write_text(str(os.getpid()))
    while task["config"].get("ignore_stop") or not stop():
        time.sleep(0.02)
    return {"run_id": task["run_id"], "status": "interrupted", "path": str(path), "log": ""}


def _crash_or_finish(task: dict, stop) -> dict:
    """Stand-in for ``launch.run_one``: 'boom' dies by SIGKILL (as the OOM killer does)."""
    path = Path(task["path"])
    path.mkdir(parents=True, exist_ok=True)
    log = path / "log.txt"
    log.write_text("started\n")
    if task["run_id"] == "boom":
        os.kill(os.getpid(), signal.SIGKILL)
    if task["run_id"] == "survivor":
        # Still running when boom dies: finish only once the launcher reported that death.
        boom_log = path.parent / "boom" / "log.txt"
        deadline = time.monotonic() + 120
        while "SIGKILL" not in (boom_log.read_text() if boom_log.exists() else ""):
            if time.monotonic() > deadline:
                return {
                    "run_id": task["run_id"],
                    "status": "failed",
                    "path": str(path),
                    "log": str(log),
                    "error": "boom's death was never reported",
                }
            time.sleep(0.02)
    return {"run_id": task["run_id"], "status": "complete", "path": str(path), "log": str(log)}


def _tasks(tmp_path: Path, ids: list[str], **config) -> list:
    from sprlcli.launch import Task

    cfg = {"train": {"steps_per_iteration": 1}, **config}
    return [Task(i, str(tmp_path / i), cfg, 1) for i in ids]


def _sigint_self_when(*conditions) -> threading.Thread:
    """Send SIGINT to this process once per condition, each when it holds (like Ctrl-C)."""

    def go() -> None:
        for cond in conditions:
            deadline = time.monotonic() + 120
            while not cond():
                if time.monotonic() > deadline:
                    return  # the test's assertions report what did not happen
                time.sleep(0.01)
            os.kill(os.getpid(), signal.SIGINT)

    thread = threading.Thread(target=go, daemon=True)
    thread.start()
    return thread


def test_ctrl_c_cancels_queued_runs_and_stops_running_ones(tmp_path):
    from sprlcli.launch import LaunchInterrupted, launch_local

    tasks = _tasks(tmp_path, ["r0", "r1", "r2"])
    stopping = []
    _sigint_self_when(lambda: (tmp_path / "r0" / "started").exists())
    with pytest.raises(LaunchInterrupted) as exc:
        launch_local(tasks, jobs=1, on_stopping=stopping.append, run=_blocking_run)
    assert not exc.value.at_once and len(stopping) == 1
    # r0 stopped on the flag; r1 and r2 never started and are not reported at all.
    assert stopping[0].results["r0"].status == "interrupted"
    assert set(stopping[0].results) == {"r0"}
    assert not (tmp_path / "r1").exists() and not (tmp_path / "r2").exists()


def test_second_ctrl_c_stops_running_runs_at_once(tmp_path):
    from sprlcli.launch import LaunchInterrupted, launch_local

    tasks = _tasks(tmp_path, ["r0", "r1"], ignore_stop=True)
    stopping = threading.Event()
    _sigint_self_when(lambda: (tmp_path / "r0" / "started").exists(), stopping.is_set)
    with pytest.raises(LaunchInterrupted) as exc:
        launch_local(tasks, jobs=1, on_stopping=lambda state: stopping.set(), run=_blocking_run)
    assert exc.value.at_once
    pid = int((tmp_path / "r0" / "started").read_text())
    assert not Path(f"/proc/{pid}").exists() or "zombie" in Path(f"/proc/{pid}/status").read_text()
    assert not (tmp_path / "r1").exists()


def test_a_killed_worker_fails_its_run_alone(tmp_path):
    from sprlcli.launch import launch_local

    tasks = _tasks(tmp_path, ["boom", "survivor", "queued"])
    results = launch_local(tasks, jobs=2, run=_crash_or_finish)
    assert results["boom"].status == "failed" and "SIGKILL" in results["boom"].error
    log = Path(results["boom"].log)
    assert log.exists() and "killed by SIGKILL" in log.read_text()
    assert results["survivor"].status == "complete"
    assert results["queued"].status == "complete"  # ran on a fresh worker


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_ctrl_c_on_reproduce_stops_at_a_checkpoint_and_exits_130(tmp_path, sig):
    """The real thing: `sprl reproduce --jobs 1` with queued runs gets SIGINT or SIGTERM,
    sent to its whole process group as a terminal or a batch scheduler does."""
    spec = tmp_path / "tiny.yaml"
    spec.write_text(yaml.safe_dump(TINY_SPEC, sort_keys=False))
    exp = tmp_path / "exp"
    runs = exp / "runs" / "mu1" / "default"
    stderr = (tmp_path / "stderr.txt").open("w")
    cmd = [sys.executable, "-m", "sprlcli", "reproduce", str(spec), "--out", str(exp)]
    proc = subprocess.Popen(
        [*cmd, "--jobs", "1", "--no-plots"],
        stdout=subprocess.DEVNULL,
        stderr=stderr,
        env=dict(os.environ, OMP_NUM_THREADS="1"),
        start_new_session=True,  # its own process group, to signal launcher and workers
    )
    try:
        deadline = time.monotonic() + 240
        while not (runs / "seed0" / "checkpoints" / "LATEST").exists():
            assert proc.poll() is None and time.monotonic() < deadline, "no checkpoint written"
            time.sleep(0.05)
        os.killpg(proc.pid, sig)
        rc = proc.wait(timeout=240)
    finally:
        if proc.poll() is None:
            proc.kill()
        stderr.close()
    err = (tmp_path / "stderr.txt").read_text()
    assert rc == 130, err[-2000:]
    assert "Traceback" not in err and "stopping:" in err and "interrupted: queued runs" in err
    assert not (runs / "seed0" / "COMPLETE").exists()
    assert "stopped at iteration" in (runs / "seed0" / "log.txt").read_text()
    assert RunDir(runs / "seed0").latest_checkpoint() is not None
    assert not (runs / "seed1").exists() and not (runs / "seed2").exists()


# --------------------------------------------------------------------------- bounded errors

BOMB = "\n".join(
    ["a0: &a0 [1, 1, 1, 1, 1, 1, 1, 1, 1, 1]"]
    + [f"a{i}: &a{i} [{', '.join([f'*a{i - 1}'] * 10)}]" for i in range(1, 9)]
)


@pytest.mark.timeout(30)  # a guard against the old hang, not a timing assertion
def test_yaml_alias_bomb_is_refused_with_a_bounded_message(tmp_path):
    from sprlcli.config import load_yaml
    from sprlcli.errors import ConfigError

    path = tmp_path / "bomb.yaml"
    path.write_text(
        "anchors:\n"
        + "\n".join("  " + line for line in BOMB.splitlines())
        + "\ntrain:\n  seed: *a8\n"
    )
    with pytest.raises(ConfigError) as exc:
        load_yaml(path)
    assert "bomb.yaml" in exc.value.message and len(exc.value.message) < 400


@pytest.mark.timeout(30)
def test_a_huge_bad_value_is_quoted_as_a_short_excerpt():
    from sprlcli import config as cfgmod
    from sprlcli.errors import ConfigError

    wide = [1] * 10
    for _ in range(4):  # 10^5 values, under the alias limit, far too many to quote
        wide = [wide] * 10
    with pytest.raises(ConfigError) as exc:
        cfgmod.validate({"train": {"seed": wide}}, "test")
    assert "train.seed" in exc.value.message and len(exc.value.message) < 400


@pytest.mark.timeout(30)
def test_seed_ranges_are_linear_and_bounded():
    from sprlcli.errors import ConfigError
    from sprlcli.specs import MAX_SEEDS, parse_seeds

    assert parse_seeds("3,0-2,2") == [3, 0, 1, 2]
    assert len(parse_seeds(f"0-{MAX_SEEDS - 1},0-{MAX_SEEDS - 1}")) == MAX_SEEDS
    with pytest.raises(ConfigError, match="more than"):
        parse_seeds("0-100000000")


def test_duplicate_yaml_keys_and_boolean_ints_are_refused(tmp_path):
    from sprlcli import config as cfgmod
    from sprlcli.errors import ConfigError

    dup = tmp_path / "dup.yaml"
    dup.write_text("train:\n  seed: 1\n  seed: 2\n")
    with pytest.raises(ConfigError, match=r"duplicate key 'seed' in .*dup\.yaml at line 3"):
        cfgmod.load_yaml(dup)
    merged = tmp_path / "merge.yaml"  # a YAML merge key may be overridden: not a duplicate
    merged.write_text("base: &b {seed: 1}\ntrain:\n  <<: *b\n  seed: 2\n")
    assert cfgmod.load_yaml(merged)["train"] == {"seed": 2}
    with pytest.raises(ConfigError, match="train.iterations: expected an integer"):
        cfgmod.validate({"train": {"iterations": True}}, "test")
    assert cfgmod.validate({"train": {"iterations": 1e3}}, "test").train.iterations == 1000


# --------------------------------------------------------------------------- resume edge cases


def test_a_run_started_on_a_gpu_resumes_on_this_cpu_with_device(run_copy, sprl, monkeypatch):
    """A run whose config names a CUDA device this machine lacks: the resume says to add
    --device (one this machine has), and with it the run continues here; config.yaml keeps
    the device it was started on, meta.json records the one used."""
    import torch
    import yaml

    from sprlcli.errors import ConfigError
    from sprlcli.experiment import comparable
    from sprlcli.resume import prepare_resume

    cfg_path = run_copy / "config.yaml"
    data = yaml.safe_load(cfg_path.read_text())
    data["train"]["device"] = "cuda:999"
    cfg_path.write_text(yaml.safe_dump(data, sort_keys=False))
    _unfinish(run_copy)
    before = _tree(run_copy)
    with pytest.raises(ConfigError) as refused:
        prepare_resume(run_copy, None, ["test"])
    assert f"sprl train --resume {run_copy} --device cpu" in refused.value.message
    assert _tree(run_copy) == before  # nothing written
    with monkeypatch.context() as gpu_here:  # a machine with one GPU: the hint says cuda
        gpu_here.setattr(torch.cuda, "is_available", lambda: True)
        gpu_here.setattr(torch.cuda, "device_count", lambda: 1)
        with pytest.raises(ConfigError) as on_gpu:
            prepare_resume(run_copy, None, ["test"])
    assert f"sprl train --resume {run_copy} --device cuda`" in on_gpu.value.message
    assert "cuda:0 .. cuda:0" in on_gpu.value.message

    res = sprl("train", "--resume", str(run_copy), "--device", "cpu", "--iterations", "3")
    assert res.returncode == 0, res.stderr
    assert (run_copy / "COMPLETE").exists()
    saved = yaml.safe_load(cfg_path.read_text())
    assert saved["train"]["device"] == "cuda:999" and saved["train"]["iterations"] == 3
    resume = json.loads((run_copy / "meta.json").read_text())["resumes"][-1]
    assert resume["device"] == "cpu" and resume["from_iteration"] == 2

    # Other flags stay refused with --resume.
    bad = sprl("train", "--resume", str(run_copy), "--seed", "3")
    assert bad.returncode == 2 and "--device" in bad.stderr
    # sprl reproduce treats the device like the loggers: not part of "the same experiment".
    cpu = _tiny_cfg()
    gpu = cpu.model_copy(update={"train": cpu.train.model_copy(update={"device": "cuda"})})
    assert comparable(gpu) == comparable(cpu)
    assert comparable(cpu) != comparable(_tiny_cfg(3))


def test_a_cut_short_or_edited_config_is_not_resumed_with_defaults(run_copy, capsys, monkeypatch):
    """config.yaml cut short (a full disk, a bad copy) would fill the lost keys with defaults:
    another run on the same weights (16x the steps per iteration). It is refused, naming the
    keys; so is an edit that changes what the checkpoint was trained with. Editing where
    metrics are mirrored is not such a change."""
    import yaml

    from sprlcli.errors import ConfigError
    from sprlcli.resume import prepare_resume

    cfg_path = run_copy / "config.yaml"
    whole = cfg_path.read_text()
    _unfinish(run_copy)
    cut = whole[: whole.index("train:") + len("train:\n  seed: 0\n")]
    cfg_path.write_text(cut)
    before = _tree(run_copy)
    code, err = _main(capsys, monkeypatch, "train", "--resume", str(run_copy))
    assert code == 3 and "does not set train.steps_per_iteration" in err and "cut short" in err
    assert _tree(run_copy) == before
    code, err = _main(capsys, monkeypatch, "evaluate", str(run_copy))  # not "unexpected"
    assert code == 3 and "does not set train.steps_per_iteration" in err, err

    data = yaml.safe_load(whole)
    data["train"]["steps_per_iteration"] = 4096
    data["agent"]["params"]["n_epochs"] = 3
    cfg_path.write_text(yaml.safe_dump(data, sort_keys=False))
    with pytest.raises(ConfigError) as edited:
        prepare_resume(run_copy, None, ["test"])
    msg = edited.value.message
    assert "is not the config this run's checkpoint iter_00002 was trained with" in msg
    assert "train.steps_per_iteration: 512 -> 4096" in msg and "n_epochs" in msg, msg
    data = yaml.safe_load(whole)  # another env: named, not "delete the checkpoint"
    data["env"].update(name="maze", target="uniform")
    cfg_path.write_text(yaml.safe_dump(data, sort_keys=False))
    for command in (["train", "--resume"], ["evaluate"]):
        code, err = _main(capsys, monkeypatch, *command, str(run_copy))
        assert code == 3 and "env.name: 'point_mass' -> 'maze'" in err, err
        assert "Delete" not in err

    data = yaml.safe_load(whole)
    data["train"]["loggers"] = ["csv", "tensorboard"]
    cfg_path.write_text(yaml.safe_dump(data, sort_keys=False))
    run, cfg, session = prepare_resume(run_copy, 3, ["test"])
    run.unlock()
    assert session is not None and cfg.train.loggers == ["csv", "tensorboard"]


def test_settings_drift_sections_and_discard_keep_what_they_must(tmp_path):
    """The edges of the checks above: a plugin parameter added since a run was trained is no
    edit; a Mapping section (a Hydra DictConfig) is a section; only a run this process
    created is ever discarded (a reproduce run, or one resumed without a checkpoint, stays)."""
    from types import MappingProxyType

    from sprlcli import config as cfgmod

    trained = {"agent": {"params": {"n_epochs": 4, "added": 1}}, "train": {"seed": 0}}
    stored = {"agent": {"params": {"n_epochs": 4}}, "train": {"seed": 0}}
    (drift,) = cfgmod.settings_drift(trained, stored)
    assert drift.startswith("agent.params.added: ") and drift.endswith("(missing)")
    assert cfgmod.settings_drift(trained, stored, missing_ok=True) == []
    assert cfgmod.settings_drift(stored, trained) == []  # a field added since: not drift
    assert cfgmod.settings_drift(stored, {**stored, "train": {"seed": 1}}, missing_ok=True)

    raw = cfgmod.build_raw({"train": MappingProxyType({"seed": 1})}, {"train.iterations": 2}, [])
    assert raw["train"] == {"seed": 1, "iterations": 2}

    run = RunDir.create(tmp_path / "new", _tiny_cfg(), ["test"])
    RunDir.open(run.path).discard()  # not created here: left as it is
    assert (run.path / "config.yaml").exists()
    run.discard()
    assert not run.path.exists()


def test_a_resume_names_the_parameters_added_since_the_run_was_trained(run_copy, monkeypatch):
    """A plugin that gained a parameter (PLR's score) resumes an older run with its default:
    not an edit of the config, but the resume says so, naming the parameter and its value."""
    from sprlcli.resume import prepare_resume

    load = RunDir.load_state

    def older(self, path):  # the checkpoint of an sprl whose PPO had no n_epochs yet
        state = load(self, path)
        del state["settings"]["agent"]["params"]["n_epochs"]
        return state

    monkeypatch.setattr(RunDir, "load_state", older)
    _unfinish(run_copy)
    run, cfg, session = prepare_resume(run_copy, 3, ["test"])
    run.unlock()
    assert session is not None
    (note,) = [n for n in run.notes if "was trained with settings that lack" in n]
    assert f"agent.params.n_epochs={cfg.agent.params['n_epochs']}" in note


def test_dangling_latest_falls_back_to_the_newest_whole_checkpoint(run_copy):
    from sprlcli.resume import prepare_resume

    _unfinish(run_copy)
    (run_copy / "checkpoints" / "LATEST").write_text("iter_00009")
    run, _, session = prepare_resume(run_copy, None, ["test"])
    try:
        assert session is not None and session.iteration == 2
        assert any("iter_00009" in n and "iter_00002" in n for n in run.notes)
    finally:
        run.unlock()
        session.vec.close()


def test_latest_cannot_point_outside_its_run(run_copy, tmp_path):
    other = tmp_path / "other"
    shutil.copytree(run_copy, other)
    shutil.rmtree(run_copy / "checkpoints" / "iter_00002")
    (run_copy / "checkpoints" / "LATEST").write_text("../../other/checkpoints/iter_00002")
    run = RunDir(run_copy)
    assert run.latest_checkpoint() == run_copy / "checkpoints" / "iter_00001"
    assert "not a checkpoint name" in run.notes[0]


def test_only_a_run_folder_itself_may_be_a_symlink_out_of_its_experiment(tmp_path):
    """`reproduce --with` links base runs in; a linked folder above a run still escapes."""
    from sprlcli.errors import ConfigError
    from sprlcli.experiment import confined_run_path

    exp, other = tmp_path / "exp", tmp_path / "other"
    (exp / "runs").mkdir(parents=True)
    (other / "seed0").mkdir(parents=True)
    (exp / "runs" / "seed0").symlink_to(other / "seed0")
    (exp / "up").symlink_to(other)
    meta = exp / "experiment.json"
    assert confined_run_path(exp, "runs/seed0", meta) == exp / "runs" / "seed0"
    with pytest.raises(ConfigError, match="not inside"):
        confined_run_path(exp, "up/seed0", meta)


def test_resume_with_zero_iterations_is_refused_and_changes_nothing(run_copy):
    from sprlcli.errors import ConfigError
    from sprlcli.resume import prepare_resume

    shutil.rmtree(run_copy / "checkpoints")  # killed before its first checkpoint
    _unfinish(run_copy)
    before = _tree(run_copy)
    with pytest.raises(ConfigError, match="train.iterations"):
        prepare_resume(run_copy, 0, ["test"])
    assert _tree(run_copy) == before and not (run_copy / "COMPLETE").exists()


def test_a_locked_run_cannot_be_resumed_twice(run_copy):
    from sprlcli.errors import ConfigError
    from sprlcli.resume import prepare_resume

    _unfinish(run_copy)
    holder = RunDir(run_copy).lock()  # another `sprl train --resume` is running it
    try:
        with pytest.raises(ConfigError, match="in use by another sprl process"):
            prepare_resume(run_copy, None, ["test"])
    finally:
        holder.unlock()
    run, _, session = prepare_resume(run_copy, None, ["test"])  # free again
    run.unlock()
    session.vec.close()


def test_stray_checkpoint_temporaries_are_removed(run_copy):
    from sprlcli.resume import prepare_resume

    _unfinish(run_copy)
    stray = run_copy / "checkpoints" / ".iter_00003.abc123"
    stray.mkdir()
    (stray / "agent.zip").write_bytes(b"half")
    (run_copy / ".metrics.csv.x1.tmp").write_text("half")
    run, _, session = prepare_resume(run_copy, None, ["test"])
    run.unlock()
    session.vec.close()
    assert not stray.exists() and not (run_copy / ".metrics.csv.x1.tmp").exists()


def test_reproduce_records_its_resumes_in_meta_json(run_copy):
    import json

    from sprlcli.launch import run_one

    _unfinish(run_copy)
    cfg = yaml.safe_load((run_copy / "config.yaml").read_text())
    (run_copy / "checkpoints" / "LATEST").write_text("iter_00001")  # one iteration left
    task = {"run_id": "r", "path": str(run_copy), "config": cfg, "argv": ["sprl", "reproduce"]}
    res = run_one(task)
    assert res["status"] == "complete" and res["resumed"], res
    resumes = json.loads((run_copy / "meta.json").read_text())["resumes"]
    assert [(r["command"], r["from_iteration"]) for r in resumes] == [(["sprl", "reproduce"], 1)]
    assert resumes[-1]["device"] == "cpu"


def test_point_mass_noise_generator_is_checkpointed(run_copy):
    from sprlcli.training import Session

    run = RunDir(run_copy)
    saved = run.load_state(run.latest_checkpoint())["env_rng"]
    session = Session.build(run.read_config())
    fresh = session.vec.batch.rng_state()
    session.restore(run)
    assert saved is not None and saved != fresh
    assert session.vec.batch.rng_state() == saved
    session.vec.close()


# --------------------------------------------------------------------------- bad input table
#
# Every case: exit code 3 (2 for a usage error), one paragraph naming the field or file, no
# traceback, and nothing written anywhere under the test's folder. In-process, so the whole
# table costs a few seconds; each case fails before any training starts.


def _train(tmp: Path, *extra: str) -> list[str]:
    return [*TINY, "--out", str(tmp / "out"), *extra]


def _write(path: Path, data: bytes | str) -> Path:
    path.write_bytes(data if isinstance(data, bytes) else data.encode())
    return path


def _unfinished(run: Path) -> Path:
    _unfinish(run)
    return run


def _with_meta(run: Path, text: str) -> Path:
    (run / "meta.json").write_text(text)
    return run


def _npy_header_only(path: Path, shape: tuple[int, ...]) -> Path:
    import numpy as np

    with path.open("wb") as fh:
        np.lib.format.write_array_header_1_0(
            fh, {"descr": "<f8", "fortran_order": False, "shape": shape}
        )
        fh.write(b"\0" * 64)
    return path


def _npz(path: Path, **arrays) -> Path:
    import numpy as np

    np.savez(path, **arrays)
    return path


def _barycenter(tmp: Path, bad: Path, *extra: str) -> list[str]:
    import numpy as np

    good = tmp / "good.npy"
    np.save(good, np.random.default_rng(0).normal(size=(4, 2)))
    out = [a for a in extra if a.startswith("--out")] or ["--out", str(tmp / "bary.npz")]
    rest = [a for a in extra if not a.startswith("--out")]
    return ["barycenter", str(bad), str(good), *out, *rest]


def _valid_npy(tmp: Path) -> Path:
    import numpy as np

    path = tmp / "other.npy"
    np.save(path, np.random.default_rng(1).normal(size=(4, 2)))
    return path


def _truncated_npy(tmp: Path) -> Path:
    import numpy as np

    path = tmp / "cut.npy"
    np.save(path, np.ones((100, 2)))
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    return path


def _experiment(
    tmp: Path, metrics: bytes, run_path: str = "runs/mu1/default/seed0", **record: Any
) -> Path:
    import json

    exp = tmp / "exp"
    (exp / "runs" / "mu1" / "default" / "seed0").mkdir(parents=True)
    (exp / "spec.yaml").write_text(yaml.safe_dump(TINY_SPEC, sort_keys=False))
    entry = {"run_id": "mu1/default/seed0", "target": "mu1", "curriculum": "default", "seed": 0}
    meta = {"spec": "tiny", "profile": "paper", "runs": [{**entry, "path": run_path}], **record}
    (exp / "experiment.json").write_text(json.dumps(meta))
    (exp / "runs" / "mu1" / "default" / "seed0" / "metrics.csv").write_bytes(metrics)
    return exp


def test_a_complete_run_without_its_metric_is_named_not_dropped(
    tmp_path, capsys, monkeypatch, run_copy
):
    """A complete run whose metrics.csv was emptied or deleted: the report names the file
    (dropping the run would change the seed count and could flip a claim), and the run's
    resume writes the file again from its last checkpoint, touching nothing when it is whole."""
    exp = _experiment(tmp_path, b"iteration,eval_discounted_return\n1,\n2,\n")
    (exp / "runs" / "mu1" / "default" / "seed0" / "COMPLETE").write_text("")
    code, err = _main(capsys, monkeypatch, "report", str(exp), "--no-plots")
    assert code == 3, err
    assert "metrics.csv has no eval_discounted_return value, but the run is complete" in err
    assert "sprl train --resume" in err and "Traceback" not in err

    metrics = run_copy / "metrics.csv"
    whole = metrics.read_bytes()
    for damage in (lambda: metrics.write_bytes(b""), metrics.unlink):
        damage()
        code, err = _main(capsys, monkeypatch, "train", "--resume", str(run_copy))
        assert code == 0 and "written again from the last checkpoint" in err, err
        assert metrics.read_bytes() == whole
    before = _tree(run_copy)
    code, err = _main(capsys, monkeypatch, "train", "--resume", str(run_copy))
    assert code == 0 and "already complete" in err and "written again" not in err
    assert _tree(run_copy) == before


def _users_folder(tmp: Path) -> Path:
    """A folder with the user's own results.csv and notes: not sprl's to write into."""
    folder = tmp / "mine"
    folder.mkdir()
    (folder / "results.csv").write_text("MINE\n")
    (folder / "report.md").write_text("notes\n")
    return folder


def _spec(tmp: Path) -> str:
    path = tmp / "tiny.yaml"
    path.write_text(yaml.safe_dump(TINY_SPEC, sort_keys=False))
    return str(path)


# (id, argv(tmp, run copy), exit code, what the message must name)
def _config_yaml_folder(tmp: Path) -> Path:
    (tmp / "odd" / "config.yaml").mkdir(parents=True)
    return tmp / "odd"


BAD_INPUTS = [
    ("n_epochs=0", lambda t, r: _train(t, "--set", "agent.n_epochs=0"), 3, "n_epochs"),
    ("lr=inf", lambda t, r: _train(t, "--set", "agent.learning_rate=inf"), 3, "learning_rate"),
    ("lr=-1", lambda t, r: _train(t, "--set", "agent.learning_rate=-1"), 3, "learning_rate"),
    ("lr=nan", lambda t, r: _train(t, "--set", "agent.learning_rate=nan"), 3, "learning_rate"),
    ("batch_size=0", lambda t, r: _train(t, "--set", "agent.batch_size=0"), 3, "batch_size"),
    ("gamma=2", lambda t, r: _train(t, "--set", "agent.gamma=2"), 3, "gamma"),
    ("clip=-0.2", lambda t, r: _train(t, "--set", "agent.clip_range=-0.2"), 3, "clip_range"),
    (
        "net_arch=[-1]",
        lambda t, r: _train(t, "--set", "agent.policy_kwargs.net_arch=[-1]"),
        3,
        "net_arch",
    ),
    (
        "policy_kwargs.foo",
        lambda t, r: _train(t, "--set", "agent.policy_kwargs.foo=1"),
        3,
        "policy_kwargs.foo: unknown key for ActorCriticPolicy",
    ),
    (
        "rollout_buffer_kwargs.gamma",
        lambda t, r: _train(t, "--set", "agent.rollout_buffer_kwargs.gamma=0.5"),
        3,
        "rollout_buffer_kwargs.gamma: SB3 sets it itself",
    ),
    (
        "tensorboard_log",
        lambda t, r: _train(t, "--set", f"agent.tensorboard_log={_write(t / 'afile', 'x')}/tb"),
        3,
        "tensorboard_log",
    ),
    ("device=banana", lambda t, r: _train(t, "--set", "train.device=banana"), 3, "train.device"),
    ("seed=-1", lambda t, r: _train(t, "--seed", "-1"), 3, "train.seed"),
    (
        "steps=1e20",
        lambda t, r: [*_train(t), "--steps-per-iteration", str(10**20)],
        3,
        "train.steps_per_iteration",
    ),
    (
        "iterations=1e20",
        lambda t, r: [*_train(t), "--iterations", str(10**20)],
        3,
        "train.iterations",
    ),
    (
        "resume iterations=1e20",
        lambda t, r: ["train", "--resume", str(_unfinished(r)), "--iterations", str(10**20)],
        3,
        "train.iterations",
    ),
    # A resume appends to meta.json: one it cannot read must not be replaced (the run's
    # command, versions and host) nor a complete run reopened before the error.
    (
        "resume, meta.json cut short",
        lambda t, r: [
            "train",
            "--resume",
            str(_with_meta(r, '{"command": [')),
            "--iterations",
            "3",
        ],
        3,
        "meta.json is not valid JSON",
    ),
    (
        "resume, meta.json a list",
        lambda t, r: ["train", "--resume", str(_with_meta(r, "[1, 2]")), "--iterations", "3"],
        3,
        "not a JSON object",
    ),
    (
        "--out under a file",
        lambda t, r: [*TINY, "--out", f"{_write(t / 'afile', 'x')}/run"],
        3,
        "cannot create the run directory",
    ),
    (
        "eval_episodes=1e11",
        lambda t, r: _train(t, "--set", f"train.eval_episodes={10**11}"),
        3,
        "train.eval_episodes",
    ),
    ("threads=1e5", lambda t, r: _train(t, "--set", "train.threads=100000"), 3, "train.threads"),
    (
        "enjoy --episodes 1e11",
        lambda t, r: ["enjoy", str(r), "--video", str(t / "e.gif"), "--episodes", str(10**11)],
        2,
        "--episodes",
    ),
    (
        "alp_gmm k_min > k_max",
        lambda t, r: _train(
            t,
            "--curriculum",
            "alp_gmm",
            "--set",
            "curriculum.k_min=5",
            "--set",
            "curriculum.k_max=2",
        ),
        3,
        "k_min (5) must not exceed k_max (2)",
    ),
    (
        "vds hidden=[0]",
        lambda t, r: _train(t, "--curriculum", "vds", "--set", "curriculum.hidden=[0]"),
        3,
        "curriculum.params.hidden[0]",
    ),
    (
        "render --context nan",
        lambda t, r: (
            ["render", "point_mass", "--out", str(t / "r.png"), *("--context", "nan")]
            + ["--context", "1"]
        ),
        3,
        "every number must be finite",
    ),
    (
        "render --context and --contexts",
        lambda t, r: (
            ["render", "point_mass", "--out", str(t / "r.png"), "--context", "1"]
            + ["--context", "1", "--contexts", str(_valid_npy(t))]
        ),
        2,
        "not both",
    ),
    ("--out ''", lambda t, r: ["train", "--out", ""], 2, "--out"),
    ("--resume ''", lambda t, r: ["train", "--resume", ""], 2, "--resume"),
    ("evaluate ''", lambda t, r: ["evaluate", ""], 2, "is empty"),
    (
        "evaluate a folder whose config.yaml is a folder",
        lambda t, r: ["evaluate", str(_config_yaml_folder(t))],
        3,
        "its config.yaml is not a file",
    ),
    (
        "n_envs=1e9",
        lambda t, r: [*_train(t), "--steps-per-iteration", str(10**9), "--n-envs", str(10**9)],
        3,
        "train.n_envs",
    ),
    (
        "config file empty",
        lambda t, r: _train(t, "--config", str(_write(t / "c.yaml", "# nothing yet\n"))),
        3,
        "sets nothing",
    ),
    (
        "config not utf-8",
        lambda t, r: _train(t, "--config", str(_write(t / "c.yaml", b"train:\n  seed: \xff\n"))),
        3,
        "c.yaml is not UTF-8",
    ),
    ("config is a dir", lambda t, r: _train(t, "--config", str(t)), 3, "is a directory"),
    (
        "duplicate key",
        lambda t, r: _train(
            t, "--config", str(_write(t / "d.yaml", "train:\n  seed: 1\n  seed: 2\n"))
        ),
        3,
        "duplicate key 'seed'",
    ),
    (
        "iterations: true",
        lambda t, r: [
            "train",
            "--out",
            str(t / "out"),
            "--config",
            str(_write(t / "b.yaml", "train:\n  iterations: true\n")),
        ],
        3,
        "train.iterations",
    ),
    (
        "alias bomb",
        lambda t, r: _train(t, "--config", str(_write(t / "bomb.yaml", BOMB + "\n"))),
        3,
        "bomb.yaml expands",
    ),
    (
        "truncated agent.zip",
        lambda t, r: (
            _write(r / "checkpoints" / "iter_00002" / "agent.zip", b"PK\x03\x04 cut"),
            ["train", "--resume", str(_unfinished(r))],
        )[1],
        3,
        "agent.zip",
    ),
    (
        "foreign state.pkl",
        lambda t, r: (
            _write(r / "checkpoints" / "iter_00002" / "state.pkl", __import__("pickle").dumps([1])),
            ["train", "--resume", str(_unfinished(r))],
        )[1],
        3,
        "state.pkl",
    ),
    (
        "garbage LATEST, no checkpoint left",
        lambda t, r: (
            [shutil.rmtree(p) for p in (r / "checkpoints").glob("iter_*")],
            _write(r / "checkpoints" / "LATEST", b"\xff\x00garbage"),
            ["train", "--resume", str(_unfinished(r))],
        )[2],
        3,
        "LATEST",
    ),
    (
        "empty config.yaml",
        lambda t, r: (_write(r / "config.yaml", ""), ["train", "--resume", str(r)])[1],
        3,
        "config.yaml is empty",
    ),
    (
        "--iterations 0",
        lambda t, r: ["train", "--resume", str(_unfinished(r)), "--iterations", "0"],
        3,
        "train.iterations",
    ),
    (
        "corrupt final model",
        lambda t, r: (_write(r / "final" / "model.zip", b"not a zip"), ["evaluate", str(r)])[1],
        3,
        "model.zip",
    ),
    (
        "reproduce --out a file",
        lambda t, r: ["reproduce", _spec(t), "--out", str(_write(t / "afile", "x"))],
        3,
        "is not a folder",
    ),
    (
        "--seeds 0-100000000",
        lambda t, r: ["reproduce", _spec(t), "--seeds", "0-100000000", "--dry-run"],
        3,
        "--seeds",
    ),
    ("--only ,", lambda t, r: ["reproduce", _spec(t), "--only", ",", "--dry-run"], 3, "--only"),
    # An unset shell variable: "" must not mean "every curriculum / seed".
    ("--only ''", lambda t, r: ["reproduce", _spec(t), "--only", "", "--dry-run"], 3, "--only"),
    (
        "--seeds with a non-ASCII digit",
        lambda t, r: ["reproduce", _spec(t), "--seeds", "\u0663", "--dry-run"],
        3,
        "is not a seed or a range",
    ),
    (
        "--seeds ''",
        lambda t, r: ["reproduce", _spec(t), "--seeds", "", "--dry-run"],
        3,
        "names no seed",
    ),
    (
        "reproduce --out a folder of the user's",
        lambda t, r: ["reproduce", _spec(t), "--out", str(_users_folder(t))],
        3,
        "is not a sprl reproduce folder",
    ),
    (
        "reproduce --out a train run",
        lambda t, r: ["reproduce", _spec(t), "--out", str(r), "--dry-run"],
        3,
        "no experiment.json; it holds e.g. 'COMPLETE'",
    ),
    ("evaluate --seed -1", lambda t, r: ["evaluate", str(r), "--seed", "-1"], 2, "--seed"),
    (
        "config file 'train: 5' beside a flag",  # the file's error, not the flag's
        lambda t, r: _train(t, "--config", str(_write(t / "c.yaml", "train: 5\n"))),
        3,
        "c.yaml: train: expected a section of keys",
    ),
    (
        "barycenter --blur inf",
        lambda t, r: _barycenter(t, _valid_npy(t), "--blur", "inf"),
        2,
        "--blur",
    ),
    (
        "barycenter --threads 100000",
        lambda t, r: _barycenter(t, _valid_npy(t), "--threads", "100000"),
        2,
        "--threads",
    ),
    (
        "evaluate --episodes 1e11",
        lambda t, r: ["evaluate", str(r), "--episodes", "100000000000"],
        2,
        "--episodes",
    ),
    (
        "curriculum delta=nan",
        lambda t, r: _train(t, "--curriculum", "wb_sprl", "--set", "curriculum.delta=nan"),
        3,
        "finite number",
    ),
    (
        "binary metrics.csv",
        lambda t, r: ["report", str(_experiment(t, b"\x00\xff\x00binary")), "--no-plots"],
        3,
        "metrics.csv",
    ),
    (
        "experiment record of a newer sprl",
        lambda t, r: ["report", str(_experiment(t, b"iteration\n1\n", format=99))],
        3,
        "record format 99 by a newer sprl",
    ),
    (
        "experiment record format not a number",
        lambda t, r: ["report", str(_experiment(t, b"iteration\n1\n", format="2"))],
        3,
        "not a positive integer",
    ),
    (
        "run path outside the experiment",
        lambda t, r: ["report", str(_experiment(t, b"iteration\n1\n", "../../elsewhere"))],
        3,
        "not inside",
    ),
    (
        ".npy named .npz",
        lambda t, r: _barycenter(t, _npy_as_npz(t)),
        3,
        "rename it to .npy",
    ),
    (
        "header claims 1e11 x 2",
        lambda t, r: _barycenter(t, _npy_header_only(t / "huge.npy", (10**11, 2))),
        3,
        "truncated or damaged",
    ),
    (
        "--n 1e11",
        lambda t, r: _barycenter(
            t, _npz(t / "ok.npz", particles=[[0.0, 1.0], [1.0, 0.0]]), "--n", "100000000000"
        ),
        3,
        "--n",
    ),
    (
        "values near 1e308",
        lambda t, r: _barycenter(t, _npz(t / "big.npz", particles=[[1e308, 0.0], [0.0, 1.0]])),
        3,
        "as large as",
    ),
    (
        "weights (2, 2) for 4 particles",
        lambda t, r: _barycenter(
            t, _npz(t / "w.npz", particles=[[0.0, 0.0]] * 4, weights=[[0.25, 0.25]] * 2)
        ),
        3,
        "weights of shape (2, 2)",
    ),
    ("truncated .npy", lambda t, r: _barycenter(t, _truncated_npy(t)), 3, "truncated"),
    (
        "--out onto a directory",
        lambda t, r: _barycenter(
            t,
            _npz(t / "ok.npz", particles=[[0.0, 1.0], [1.0, 0.0]]),
            f"--out={(t / 'adir.npz').mkdir() or t / 'adir.npz'}",
            "--overwrite",
        ),
        3,
        "is a directory",
    ),
]


def _npy_as_npz(tmp: Path) -> Path:
    import numpy as np

    path = tmp / "single.npz"
    with path.open("wb") as fh:
        np.save(fh, np.ones((4, 2)))
    return path


@pytest.mark.parametrize(
    ("argv", "code", "names"),
    [pytest.param(a, c, n, id=i) for i, a, c, n in BAD_INPUTS],
)
def test_bad_input_exits_with_its_code_names_it_and_writes_nothing(
    argv, code, names, run_copy, tmp_path, capsys, monkeypatch
):
    monkeypatch.chdir(tmp_path)
    args = argv(tmp_path, run_copy)
    before = _tree(tmp_path)
    rc, err = _main(capsys, monkeypatch, *args)
    assert rc == code, err
    assert names in err and "Traceback" not in err and "unexpected failure" not in err, err
    assert _tree(tmp_path) == before


def _read_only(monkeypatch, folder: Path) -> None:
    """Make ``folder`` look read-only to sprl's checks (chmod means nothing to root)."""
    real = os.access

    def access(path, mode, *args, **kwargs):
        if Path(path) == folder and mode & os.W_OK:
            return False
        return real(path, mode, *args, **kwargs)

    monkeypatch.setattr(os, "access", access)


def test_particle_output_into_a_read_only_folder_fails_before_computing(
    tmp_path, capsys, monkeypatch
):
    ro = tmp_path / "ro"
    ro.mkdir()
    args = _barycenter(
        tmp_path,
        _npz(tmp_path / "ok.npz", particles=[[0.0, 1.0], [1.0, 0.0]]),
        f"--out={ro / 'b.npz'}",
    )
    _read_only(monkeypatch, ro)
    before = _tree(tmp_path)
    rc, err = _main(capsys, monkeypatch, *args)
    assert rc == 3 and "is not writable" in err and "Traceback" not in err
    assert _tree(tmp_path) == before


# --------------------------------------------------------------------------- confinement, SIGINT


@pytest.mark.parametrize("how", ["read-only", "--no-write"])
def test_report_of_a_read_only_experiment_prints_and_writes_nothing(
    how, tmp_path, capsys, monkeypatch
):
    metrics = b"iteration,env_steps,eval_discounted_return\n1,512,0.25\n2,1024,0.5\n"
    exp = _experiment(tmp_path, metrics)
    (exp / "runs" / "mu1" / "default" / "seed0" / "COMPLETE").write_text("done")
    flags = []
    if how == "read-only":
        _read_only(monkeypatch, exp)
    else:
        flags = ["--no-write"]
    before = _tree(tmp_path)
    rc, out = _main(capsys, monkeypatch, "report", str(exp), *flags)
    assert rc == 0, out
    assert "default" in out and "0.5" in out  # the table, rendered to the terminal
    assert ("read-only" in out) == (how == "read-only")
    assert _tree(tmp_path) == before


def test_a_read_only_run_is_not_resumed_and_not_changed(run_copy, tmp_path, capsys, monkeypatch):
    _unfinish(run_copy)
    _read_only(monkeypatch, run_copy)
    before = _tree(tmp_path)
    rc, err = _main(capsys, monkeypatch, "train", "--resume", str(run_copy), "--iterations", "3")
    assert rc == 3 and "is read-only" in err and "Traceback" not in err, err
    assert _tree(tmp_path) == before


def test_report_no_write_with_the_digest_write_and_aggregate(tmp_path, capsys, monkeypatch):
    """--no-write leaves no digest behind (the next report writes); --write contradicts it."""
    metrics = b"iteration,env_steps,eval_discounted_return\n1,512,0.25\n2,1024,0.5\n"
    exp = _experiment(tmp_path, metrics)
    rc, out = _main(capsys, monkeypatch, "report", str(exp), "--no-write", "--aggregate", "iqm")
    assert rc == 0 and "no run changed" not in out and not (exp / "report.json").exists(), out
    rc, out = _main(capsys, monkeypatch, "report", str(exp), "--no-write", "--write")
    assert rc == 2 and "--no-write" in out, out
    assert _main(capsys, monkeypatch, "report", str(exp), "--no-plots")[0] == 0
    assert "inputs_digest" in json.loads((exp / "report.json").read_text())
    _read_only(monkeypatch, exp)
    rc, out = _main(capsys, monkeypatch, "report", str(exp), "--write", "--no-plots")
    assert rc == 3 and "read-only" in out and "Traceback" not in out, out


def test_a_report_cut_short_is_written_again_by_the_next(tmp_path, capsys, monkeypatch):
    """report.json's digest says the files are current, so it is written last: a report that
    failed half-way (here report.md cannot be replaced) is not mistaken for a current one."""
    metrics = b"iteration,env_steps,eval_discounted_return\n1,512,0.25\n2,1024,0.5\n"
    exp = _experiment(tmp_path, metrics)
    (exp / "report.md").mkdir()
    rc, err = _main(capsys, monkeypatch, "report", str(exp), "--no-plots")
    assert rc == 3 and "report.md is a folder" in err and not (exp / "report.json").exists()
    (exp / "report.md").rmdir()
    (exp / "plots").write_text("not a folder")
    rc, err = _main(capsys, monkeypatch, "report", str(exp))
    assert rc == 3 and "plots is not a folder" in err and "read-only" not in err, err
    assert not (exp / "report.json").exists() and not (exp / "results.csv").exists()
    (exp / "plots").unlink()
    rc, out = _main(capsys, monkeypatch, "report", str(exp), "--no-plots")
    assert rc == 0 and "no run changed" not in out, out
    assert "0.5" in (exp / "report.md").read_text()
    assert "inputs_digest" in json.loads((exp / "report.json").read_text())


def test_runs_of_a_curriculum_the_spec_copy_lost_are_named_not_counted(
    tmp_path, capsys, monkeypatch
):
    """experiment.json keeps every run an earlier command made; after the spec was edited
    (curriculum 'old' removed) the report says which runs it leaves out, and their state no
    longer decides whether the experiment is complete."""
    metrics = b"iteration,env_steps,eval_discounted_return\n1,512,0.25\n2,1024,0.5\n"
    exp = _experiment(tmp_path, metrics)
    (exp / "runs" / "mu1" / "default" / "seed0" / "COMPLETE").write_text("done")
    record = json.loads((exp / "experiment.json").read_text())
    old = {"run_id": "mu1/old/seed0", "target": "mu1", "curriculum": "old", "seed": 0}
    record["runs"].append({**old, "path": "runs/mu1/old/seed0"})
    (exp / "runs" / "mu1" / "old" / "seed0").mkdir(parents=True)
    (exp / "runs" / "mu1" / "old" / "seed0" / "metrics.csv").write_bytes(metrics)
    (exp / "experiment.json").write_text(json.dumps(record))
    rc, out = _main(capsys, monkeypatch, "report", str(exp), "--no-plots")
    assert rc == 0, out
    assert "1 run(s) of this folder are not reported (mu1/old/seed0)" in " ".join(out.split())
    assert "runs complete" not in out  # the one reported run is complete
    report = json.loads((exp / "report.json").read_text())
    assert report["unreported"] == ["mu1/old/seed0"]
    assert (report["runs"], report["runs_complete"], report["complete"]) == (1, 1, True)
    assert [r["curriculum"] for r in report["rows"]] == ["default"]
    assert "not reported (mu1/old/seed0)" in (exp / "report.md").read_text()


def _sprl_interrupted_at(tmp_path: Path, setup: str, *argv: str) -> subprocess.CompletedProcess:
    """Run ``sprl ARGV`` in a fresh interpreter whose ``setup`` sends it SIGINT at one point.

    The signal is real (delivered to the process's own handler) and lands exactly where the
    setup says, which no wall-clock delay could promise.
    """
    code = "\n".join(
        [
            "import os, signal, sys, time",
            setup,
            f"sys.argv = ['sprl', *{list(argv)!r}]",
            "from sprlcli.__main__ import main",
            "main()",
        ]
    )
    env = {k: v for k, v in os.environ.items() if k != "SPRL_DEBUG"}
    return subprocess.run(
        [sys.executable, "-c", code],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=300,
        env=env,
    )


def test_sigint_while_importing_prints_one_line_and_exits_130(tmp_path):
    setup = """
class InterruptAtTyper:
    def find_spec(self, name, path=None, target=None):
        if name == "typer":
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(5)  # the KeyboardInterrupt is raised in here
        return None
sys.meta_path.insert(0, InterruptAtTyper())
"""
    res = _sprl_interrupted_at(tmp_path, setup, "plugins", "list")
    assert res.returncode == 130 and res.stderr == "interrupted.\n", res.stderr


def test_sigint_while_building_the_config_prints_one_line_and_exits_130(tmp_path):
    setup = """
from sprlcli import config
def resolve(*args, **kwargs):
    os.kill(os.getpid(), signal.SIGINT)
    time.sleep(5)
config.resolve = resolve
"""
    res = _sprl_interrupted_at(tmp_path, setup, *TINY, "--out", "run")
    assert res.returncode == 130 and res.stderr.strip() == "interrupted.", res.stderr
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize("sig", ["SIGINT", "SIGTERM"])
def test_sigint_while_training_keeps_the_last_checkpoint_and_exits_130(tmp_path, sig):
    """Ctrl-C, and SIGTERM (`kill PID`, a batch scheduler) alike."""
    setup = f"""
from sprlcli import training
real = training.Session.run_iteration
def run_iteration(self, *args, **kwargs):
    if self.iteration == 1:  # iteration 1 is checkpointed; the signal in the middle of the next
        os.kill(os.getpid(), signal.{sig})
        time.sleep(5)
    return real(self, *args, **kwargs)
training.Session.run_iteration = run_iteration
"""
    res = _sprl_interrupted_at(tmp_path, setup, *TINY, "--iterations", "3", "--out", "run")
    assert res.returncode == 130 and "Traceback" not in res.stderr, res.stderr
    assert "keeps its last checkpoint (iteration 1 of 3)" in res.stderr
    assert RunDir(tmp_path / "run").latest_checkpoint().name == "iter_00001"


def test_the_interrupt_message_names_the_checkpoint_kept_not_the_last_row(tmp_path):
    """Iterations 1 to 3 have rows, but with --checkpoint-every 2 only iteration 2 is kept."""
    setup = """
from sprlcli import training
real = training.Session.run_iteration
def run_iteration(self, *args, **kwargs):
    if self.iteration == 3:
        os.kill(os.getpid(), signal.SIGINT)
        time.sleep(5)
    return real(self, *args, **kwargs)
training.Session.run_iteration = run_iteration
"""
    argv = [*TINY, "--iterations", "4", "--checkpoint-every", "2", "--out", "run"]
    res = _sprl_interrupted_at(tmp_path, setup, *argv)
    assert res.returncode == 130, res.stderr
    assert "keeps its last checkpoint (iteration 2 of 4)" in res.stderr, res.stderr
    assert RunDir(tmp_path / "run").latest_checkpoint().name == "iter_00002"


def test_reproduce_does_not_retrain_a_run_whose_latest_names_no_checkpoint(run_copy):
    """As `sprl train --resume` refuses it: retraining from 0 would replace the run's history."""
    from sprlcli.launch import run_one

    _unfinish(run_copy)
    for ckpt in (run_copy / "checkpoints").glob("iter_*"):
        shutil.rmtree(ckpt)
    (run_copy / "checkpoints" / "LATEST").write_text("garbage")
    metrics = (run_copy / "metrics.csv").read_bytes()
    cfg = yaml.safe_load((run_copy / "config.yaml").read_text())
    res = run_one({"run_id": "r", "path": str(run_copy), "config": cfg, "argv": ["sprl"]})
    assert res["status"] == "failed" and "Nothing was changed" in res["error"], res
    assert (run_copy / "metrics.csv").read_bytes() == metrics


def test_a_kill_while_a_run_folder_is_created_or_replaced_leaves_a_usable_folder(
    trained, tmp_path, capsys, monkeypatch
):
    """A folder holding only a temporary of config.yaml is started again by the same command;
    an --overwrite cut short no longer says COMPLETE (it goes first)."""
    from sprlcli import runs

    fresh = tmp_path / "fresh"
    fresh.mkdir()
    (fresh / ".config.yaml.k1ll3d.tmp").write_text("half")
    rc, err = _main(capsys, monkeypatch, *TINY, "--out", str(fresh))
    assert rc == 0 and (fresh / "COMPLETE").exists(), err
    assert not (fresh / ".config.yaml.k1ll3d.tmp").exists()

    run = tmp_path / "run"
    shutil.copytree(trained, run)
    real_rmtree = shutil.rmtree

    def killed_at_checkpoints(path, *args, **kwargs):
        if Path(path).name == "checkpoints":
            raise KeyboardInterrupt  # stands for the SIGKILL: nothing after it runs
        return real_rmtree(path, *args, **kwargs)

    monkeypatch.setattr(runs.shutil, "rmtree", killed_at_checkpoints)
    with pytest.raises(KeyboardInterrupt):
        RunDir(run).reset(_tiny_cfg(), ["test"])  # what --overwrite does to the folder
    assert not (run / "COMPLETE").exists() and not (run / "checkpoints" / "LATEST").exists()


def test_one_reproduce_per_experiment_folder(tmp_path, capsys, monkeypatch):
    import fcntl

    spec = _spec(tmp_path)
    exp = tmp_path / "exp"
    exp.mkdir()
    with (exp / ".lock").open("w") as held:  # another `sprl reproduce` holds the folder
        fcntl.flock(held, fcntl.LOCK_EX)
        before = _tree(tmp_path)
        rc, err = _main(capsys, monkeypatch, "reproduce", spec, "--out", str(exp))
    assert rc == 3 and "another `sprl reproduce` is running" in err
    assert _tree(tmp_path) == before
