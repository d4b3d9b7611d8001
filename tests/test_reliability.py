"""What sprl guarantees about a user's files and results (docs/guarantees.md)."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest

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
