"""`sprl train` / `sprl evaluate` end to end through the CLI, as a user runs them."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

SMALL = ["--steps-per-iteration", "512", "--n-envs", "4", "--set", "train.eval_episodes=8"]
TIME_COLUMNS = {"learn_s", "update_s", "eval_s", "checkpoint_s", "time_s"}


def read_rows(run: Path) -> list[dict[str, str]]:
    with (run / "metrics.csv").open() as fh:
        return list(csv.DictReader(fh))


def test_train_writes_a_complete_run_dir(sprl, tmp_path):
    run = tmp_path / "run"
    res = sprl(
        "train",
        "--env",
        "point_mass",
        "--curriculum",
        "random",
        "--iterations",
        "2",
        "--eval-target",
        "mu2",
        "--out",
        str(run),
        *SMALL,
        "--json",
    )
    assert res.returncode == 0, res.stderr
    final = json.loads(res.stdout)["final"]
    assert final["iteration"] == 2 and final["env_steps"] == 1024
    cfg = yaml.safe_load((run / "config.yaml").read_text())
    assert cfg["curriculum"]["name"] == "random" and cfg["env"]["target"] == "mu1"
    assert cfg["agent"]["params"]["n_epochs"] == 4  # the paper's PPO setting, made explicit
    meta = json.loads((run / "meta.json").read_text())
    assert "stable-baselines3" in meta["versions"] and meta["command"]
    rows = read_rows(run)
    assert [r["iteration"] for r in rows] == ["1", "2"]
    assert "eval_discounted_return" in rows[-1] and rows[-1]["eval_discounted_return"] != ""
    assert cfg["train"]["eval_targets"] == ["mu2"] and rows[-1]["eval_mu2_episodes"] == "8"
    for k in range(3):  # p_0 and one snapshot per iteration, in the barycenter's format
        with np.load(run / "snapshots" / f"iter_{k:05d}.npz", allow_pickle=False) as z:
            assert z["particles"].shape == (500, 2)
    assert (run / "final" / "model.zip").exists() and (run / "COMPLETE").exists()
    assert (run / "checkpoints" / "LATEST").read_text().strip() == "iter_00002"

    ev = sprl("evaluate", str(run), "--episodes", "6")
    assert ev.returncode == 0, ev.stderr
    assert "discounted_return" in ev.stdout and "mu1" in ev.stdout
    ev_json = json.loads(sprl("evaluate", str(run), "--episodes", "6", "--json").stdout)
    assert ev_json["targets"]["mu1"]["episodes"] == 6.0
    assert list(ev_json["targets"]) == ["mu1", "mu2"]  # the run's eval_targets too
    # ... with the contexts `--target mu2` (and a run on mu2) draws
    only = json.loads(
        sprl("evaluate", str(run), "--episodes", "6", "--target", "mu2", "--json").stdout
    )
    assert ev_json["targets"]["mu2"] == only["targets"]["mu2"]


def test_same_seed_same_metrics(sprl, tmp_path):
    rows = []
    for name in ("a", "b"):
        res = sprl(
            "train",
            "--curriculum",
            "random",
            "--iterations",
            "2",
            "--seed",
            "7",
            "--out",
            str(tmp_path / name),
            *SMALL,
        )
        assert res.returncode == 0, res.stderr
        rows.append(
            [
                {k: v for k, v in r.items() if k not in TIME_COLUMNS}
                for r in read_rows(tmp_path / name)
            ]
        )
    assert rows[0] == rows[1]
    other = sprl(
        "train",
        "--curriculum",
        "random",
        "--iterations",
        "1",
        "--seed",
        "8",
        "--out",
        str(tmp_path / "c"),
        *SMALL,
    )
    assert other.returncode == 0
    assert read_rows(tmp_path / "c")[0]["train_return"] != rows[0][0]["train_return"]


def test_sigkill_then_resume_keeps_finished_iterations(tmp_path):
    run = tmp_path / "run"
    env = dict(os.environ, OMP_NUM_THREADS="1")
    cmd = [
        sys.executable,
        "-m",
        "sprlcli",
        "train",
        "--curriculum",
        "random",
        "--iterations",
        "6",
        "--out",
        str(run),
        "--steps-per-iteration",
        "2048",
        "--n-envs",
        "4",
        "--set",
        "train.eval_every=0",
    ]
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    metrics = run / "metrics.csv"
    deadline = time.time() + 240
    while time.time() < deadline:
        if metrics.exists() and len(read_rows(run)) >= 2:  # metrics.csv is replaced atomically
            break
        if proc.poll() is not None:
            pytest.fail("training finished before it could be killed")
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    before = read_rows(run)
    done = len(before)
    assert 2 <= done < 6, done
    assert not (run / "COMPLETE").exists()

    res = subprocess.run(
        [sys.executable, "-m", "sprlcli", "train", "--resume", str(run)],
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert res.returncode == 0, res.stderr
    after = read_rows(run)
    assert [int(r["iteration"]) for r in after] == list(range(1, 7))
    # Finished iterations are kept (a row's checkpoint_s reaches the files one write later,
    # so the timing columns may differ by the row the kill interrupted).
    for old, new in zip(before, after[:done], strict=True):
        assert {k: v for k, v in old.items() if v and k not in TIME_COLUMNS} == {
            k: v for k, v in new.items() if v and k in old and k not in TIME_COLUMNS
        }
    assert int(after[-1]["env_steps"]) == 6 * 2048
    assert (run / "COMPLETE").exists()
    again = subprocess.run(
        [sys.executable, "-m", "sprlcli", "train", "--resume", str(run)],
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert again.returncode == 0 and "already complete" in again.stderr


@pytest.mark.parametrize(
    ("args", "code", "needle"),
    [
        (["--env", "point_mas"], 4, "Did you mean 'point_mass'"),
        (["--agent", "ppp"], 4, "Did you mean 'ppo'"),
        (["--curriculum", "nope"], 4, "unknown curriculum 'nope'"),
        (["--target", "mu3"], 3, "Allowed: mu1, mu2"),
        (["--set", "agent.lerning_rate=1"], 3, "did you mean 'learning_rate'"),
        (["--set", "agent.learning_rate=abc"], 3, "learning_rate='abc'"),
        (["--set", "train.iterations=many"], 3, "train.iterations"),
        (["--set", "curriculum.params.delta=1"], 3, "unknown parameter"),
        (["--iterations", "0"], 3, "train.iterations"),
        (["--steps-per-iteration", "1000", "--n-envs", "7"], 3, "not a multiple of train.n_envs"),
        (
            ["--steps-per-iteration", "1024", "--n-envs", "4", "--set", "agent.n_steps=512"],
            3,
            "agent.n_steps=512",
        ),
        (["--set", "agent.policy_kwargs.activation_fn=sigmoid"], 3, "unknown activation_fn"),
        (["--bogus-flag"], 2, "No such option"),
    ],
)
def test_bad_input_is_one_paragraph_with_exit_code_and_writes_nothing(
    sprl, tmp_path, args, code, needle
):
    run = tmp_path / "never"
    res = sprl("train", "--out", str(run), *args)
    assert res.returncode == code, (res.returncode, res.stderr)
    assert needle in res.stderr
    assert "Traceback" not in res.stderr
    assert not run.exists()


def test_malformed_yaml_and_existing_run_dir(sprl, tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("train: {seed: 1\n")
    res = sprl("train", "--config", str(bad), "--out", str(tmp_path / "x"))
    assert res.returncode == 3 and str(bad) in res.stderr and not (tmp_path / "x").exists()
    missing = sprl("train", "--config", str(tmp_path / "nope.yaml"))
    assert missing.returncode == 3 and "does not exist" in missing.stderr

    existing = tmp_path / "existing"
    existing.mkdir()
    (existing / "keep.txt").write_text("precious")
    res = sprl("train", "--out", str(existing), "--iterations", "1")
    assert res.returncode == 3 and "not a sprl run directory" in res.stderr
    assert "--overwrite" not in res.stderr  # it must not suggest deleting a user's folder
    assert (existing / "keep.txt").read_text() == "precious"


def test_help_documents_exit_codes(sprl):
    res = sprl("--help")
    assert res.returncode == 0
    for code in ("0 ok", "2 usage", "3 config", "4", "130 interrupted"):
        assert code in " ".join(res.stdout.split())


def _typer_needs_click() -> bool:
    from importlib.metadata import requires

    return any(r.split()[0].lower().startswith("click") for r in requires("typer") or [])


@pytest.mark.skipif(_typer_needs_click(), reason="this typer depends on click")
def test_cli_works_without_click_installed():
    """typer >= 0.29 vendors click: a base install has no click unless ray or wandb bring it."""
    block_click = (
        "import sys; sys.modules['click'] = None; sys.argv = ['sprl', *sys.argv[1:]];"
        "from sprlcli.__main__ import main; main()"
    )
    ok = subprocess.run(
        [sys.executable, "-c", block_click, "--help"], capture_output=True, text=True
    )
    assert ok.returncode == 0, ok.stderr
    assert "Exit codes" in ok.stdout
    bad = subprocess.run(
        [sys.executable, "-c", block_click, "train", "--no-such-flag"],
        capture_output=True,
        text=True,
    )
    assert bad.returncode == 2, bad.stderr
    assert "Traceback" not in bad.stderr and "no-such-flag" in bad.stderr


def test_resume_checks_before_writing_and_json_is_valid(sprl, tmp_path):
    run = tmp_path / "run"
    res = sprl("train", "--iterations", "2", "--out", str(run), *SMALL)
    assert res.returncode == 0, res.stderr
    config_before = (run / "config.yaml").read_text()
    shorter = sprl("train", "--resume", str(run), "--iterations", "1")
    assert shorter.returncode == 3 and "would shorten it" in shorter.stderr
    assert (run / "config.yaml").read_text() == config_before and (run / "COMPLETE").exists()
    mixed = sprl("train", "--resume", str(run), "--seed", "3")
    assert mixed.returncode == 2
    longer = sprl("train", "--resume", str(run), "--iterations", "3", "--json")
    assert longer.returncode == 0, longer.stderr
    final = json.loads(longer.stdout)["final"]  # NaN would make this invalid JSON
    assert final["iteration"] == 3 and final["eval_success_length"] is None
    meta = json.loads((run / "meta.json").read_text())
    assert meta["resumes"][0]["from_iteration"] == 2
    assert [r["iteration"] for r in read_rows(run)] == ["1", "2", "3"]


def test_render_draws_a_run_snapshot(sprl, tmp_path):
    run = tmp_path / "run"
    assert sprl("train", "--iterations", "1", "--out", str(run), *SMALL).returncode == 0
    png = tmp_path / "contexts.png"
    res = sprl(
        "render",
        "point_mass",
        "--out",
        str(png),
        "--contexts",
        str(run / "snapshots" / "iter_00001.npz"),
    )
    assert res.returncode == 0, res.stderr
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    drawn = png.read_bytes()
    again = sprl("render", "point_mass", "--out", str(png))  # not replaced without --overwrite
    assert again.returncode == 3 and "already exists; pass --overwrite" in again.stderr
    assert png.read_bytes() == drawn
    assert sprl("render", "point_mass", "--out", str(png), "--overwrite").returncode == 0
    assert png.read_bytes() != drawn  # no contexts drawn this time
    wrong = sprl("render", "point_mass", "--out", str(tmp_path / "w.png"), "--context", "1")
    assert wrong.returncode == 3 and "2-D contexts" in wrong.stderr
    assert not (tmp_path / "w.png").exists()


def test_render_set_keeps_the_whole_parameter_path(sprl, tmp_path):
    """--set a.b=1 names env parameter a.b, not b (it kept only the last segment)."""
    res = sprl("render", "point_mass", "--out", str(tmp_path / "r.png"), "--set", "gates.b=1")
    assert res.returncode == 3 and "env.params.gates: unknown parameter" in res.stderr
    assert not (tmp_path / "r.png").exists()
