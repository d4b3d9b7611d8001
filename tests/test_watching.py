"""Watching a run (issue 17): log lines, loggers, help that tells, clean output."""

from __future__ import annotations

import csv
import json
import os
import re
import shutil
import stat
import sys
from pathlib import Path

import pytest
import yaml
from cli_runner import run_sprl

TINY = ["--env", "point_mass", "--steps-per-iteration", "512", "--n-envs", "4"]
TINY += ["--set", "train.eval_episodes=4"]


def read_rows(run: Path) -> list[dict[str, str]]:
    with (run / "metrics.csv").open() as fh:
        return list(csv.DictReader(fh))


def scalars(folder: Path, tag: str) -> list[tuple[int, float]]:
    """(step, value) of a TensorBoard scalar, read back as TensorBoard itself reads it."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(folder))
    acc.Reload()
    return [(e.step, e.value) for e in acc.Scalars(tag)]


def cli(capfd, *args: str) -> tuple[int, str, str]:
    """``sprl ARGS`` in this process (no interpreter start-up): exit code, stdout, stderr."""
    from sprlcli.cli import main

    with pytest.raises(SystemExit) as exc:
        main(list(args))
    got = capfd.readouterr()
    return exc.value.code, got.out, got.err


def with_umask(mask: int):
    return lambda: os.umask(mask)


@pytest.fixture(scope="module")
def tb_run(tmp_path_factory) -> tuple[Path, object]:
    """3 iterations with TensorBoard, --json, stderr captured (not a terminal), umask 022."""
    run = tmp_path_factory.mktemp("watch") / "run"
    res = run_sprl(
        "train", *TINY, "--iterations", "3", "--eval-every", "2", "--logger", "tensorboard",
        "--out", str(run), "--json", preexec_fn=with_umask(0o022),
    )  # fmt: skip
    assert res.returncode == 0, res.stderr
    return run, res


# --------------------------------------------------------------------------- log lines


def test_lines_per_iteration_budget_columns_and_umask(tb_run):
    run, res = tb_run
    final = json.loads(res.stdout)["final"]  # stdout is the JSON document alone
    assert final["iteration"] == 3 and final["env_steps"] == 1536
    assert isinstance(final["episodes"], int) and isinstance(final["eval_episodes"], int)
    lines = res.stderr.splitlines()
    assert "3 iterations x 512 env steps = 1,536 env steps" in lines[0]
    its = [line for line in lines if re.search(r"\] it \d/3 \| env steps", line)]
    assert len(its) == 3, res.stderr
    for part in ("J train", "eval", "success train", "curriculum offset", "learn", "update"):
        assert part in its[1]
    assert "ckpt" in its[1] and "ETA" in its[1] and "eval -" in its[0]  # evaluated at 2 and 3
    rows = read_rows(run)
    assert {"eval_s", "checkpoint_s", "learn_s", "update_s"} <= set(rows[0])
    assert float(rows[1]["eval_s"]) > 0 and float(rows[0]["eval_s"]) == 0
    for path in [run, *run.rglob("*")]:
        mode = stat.S_IMODE(path.stat().st_mode)
        assert mode == (0o755 if path.is_dir() else 0o644), (path, oct(mode))


# --------------------------------------------------------------------------- loggers


def test_tensorboard_mirrors_rows_and_sb3_and_a_resume_adds_no_duplicates(tb_run, tmp_path, capfd):
    run = tmp_path / "run"
    shutil.copytree(tb_run[0], run)
    tb = run / "tensorboard"
    assert scalars(tb, "sprl/iteration") == [(512, 1.0), (1024, 2.0), (1536, 3.0)]
    assert [s for s, _ in scalars(tb, "sprl/eval_discounted_return")] == [1024, 1536]
    assert [s for s, _ in scalars(tb, "train/value_loss")] == [512, 1024, 1536]  # SB3's losses
    assert len(scalars(tb, "rollout/ep_rew_mean")) == 3  # info["episode"] reaches SB3
    # A kill after iteration 3 was logged but before its checkpoint: resume redoes it.
    (run / "checkpoints" / "LATEST").write_text("iter_00002")
    (run / "COMPLETE").unlink()
    res = run_sprl("train", "--resume", str(run))
    assert res.returncode == 0, res.stderr
    assert "resuming after iteration 2" in res.stderr.splitlines()[0]
    assert len(list(tb.glob("events.out.tfevents.*"))) == 2  # one folder, a file per process
    steps = [s for s, _ in scalars(tb, "sprl/iteration")]
    assert steps == [512, 1024, 1536]  # the killed process's iteration 3 is purged
    assert [s for s, _ in scalars(tb, "train/value_loss")] == [512, 1024, 1536]
    code, out, err = cli(capfd, "train", "--resume", str(run), "--json")
    assert code == 0 and "already complete" in err
    final = json.loads(out)["final"]  # read back from metrics.csv, integers kept
    assert final["iteration"] == 3 and isinstance(final["env_steps"], int)


def test_wandb_offline_run_dir(tmp_path, monkeypatch):
    for var in ("WANDB_DIR", "WANDB_CACHE_DIR", "WANDB_CONFIG_DIR", "WANDB_DATA_DIR"):
        monkeypatch.setenv(var, str(tmp_path / var.lower()))
    monkeypatch.setenv("WANDB_MODE", "offline")
    run = tmp_path / "run"
    res = run_sprl("train", *TINY, "--iterations", "1", "--logger", "wandb", "--out", str(run))
    assert res.returncode == 0, res.stderr
    run_id = (run / "wandb" / "sprl_run_id").read_text().strip()
    (offline,) = (run / "wandb").glob(f"offline-run-*-{run_id}")
    data = (offline / f"run-{run_id}.wandb").read_bytes()
    # The W&B run's config is the resolved config; rows and SB3's losses are logged.
    assert b'"steps_per_iteration":512' in data and b'"n_offset":5' in data
    assert b"sprl/eval_discounted_return" in data and b"train/value_loss" in data
    cfg = yaml.safe_load((run / "config.yaml").read_text())
    assert cfg["train"]["loggers"] == ["csv", "wandb"]


def test_missing_logger_package_is_exit_3_before_anything_is_written(tmp_path, capfd, monkeypatch):
    monkeypatch.setitem(sys.modules, "tensorboard", None)  # find_spec: not installed
    run = tmp_path / "run"
    code, _, err = cli(capfd, "train", "--logger", "csv,tensorboard", "--out", str(run))
    assert code == 3, err
    assert "pip install 'sprl[tensorboard]'" in err and "Traceback" not in err
    assert not run.exists()


def test_wandb_that_cannot_start_leaves_no_folder_and_the_same_command_works(
    tmp_path, capfd, monkeypatch
):
    """W&B failing to start (not logged in, no network) is found only once the run folder
    exists: the folder goes again, so the user's retry is the same command, not --overwrite."""
    wandb = pytest.importorskip("wandb")
    for var in ("WANDB_DIR", "WANDB_CACHE_DIR", "WANDB_CONFIG_DIR", "WANDB_DATA_DIR"):
        monkeypatch.setenv(var, str(tmp_path / var.lower()))

    def not_logged_in(**kwargs):
        raise wandb.errors.UsageError("api_key not configured (no-tty)")

    monkeypatch.setattr(wandb, "init", not_logged_in)
    run = tmp_path / "run"
    args = ["train", *TINY, "--iterations", "1", "--logger", "wandb", "--out", str(run)]
    code, _, err = cli(capfd, *args)
    assert code == 3 and "W&B could not start a run" in err and "api_key" in err, err
    assert "run the same command again" in err and "Traceback" not in err
    assert not run.exists()
    kept = tmp_path / "kept"  # an empty folder the user made stays, emptied
    kept.mkdir()
    code, _, err = cli(capfd, *args[:-1], str(kept))
    assert code == 3 and kept.is_dir() and not any(kept.iterdir())

    monkeypatch.undo()  # W&B works again (offline): the same command now trains
    monkeypatch.setenv("WANDB_MODE", "offline")
    for var in ("WANDB_DIR", "WANDB_CACHE_DIR", "WANDB_CONFIG_DIR", "WANDB_DATA_DIR"):
        monkeypatch.setenv(var, str(tmp_path / var.lower()))
    code, _, err = cli(capfd, *args)
    assert code == 0, err
    assert (run / "COMPLETE").exists()


def run_sprl_python(code: str):
    import subprocess

    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)


@pytest.mark.parametrize(
    "args, needle",
    [
        (["--set", "agent.tensorboard_log=tb"], "use --logger tensorboard"),
        (["--logger", "csv,tensorbord"], "unknown logger 'tensorbord'"),
        (["--device", "cuda"], "sees no CUDA device"),
    ],
)
def test_bad_logger_and_device_choices_are_exit_3(capfd, tmp_path, args, needle):
    if args[0] == "--device":
        import torch

        if torch.cuda.is_available():
            pytest.skip("this machine has CUDA")
    run = tmp_path / "run"
    code, _, err = cli(capfd, "train", "--out", str(run), *args)
    assert code == 3, err
    assert needle in " ".join(err.split()) and not run.exists()


# --------------------------------------------------------------------------- help that tells


def test_help_shows_defaults_and_choices(capfd, monkeypatch):
    from sprlcli.cli import HELP_DEFAULTS
    from sprlcli.config import TrainSection

    for key, value in HELP_DEFAULTS.items():
        assert TrainSection.model_fields[key].default == value
    monkeypatch.setenv("COLUMNS", "250")  # one line per option, so phrases are not wrapped

    def help_of(*command: str) -> str:
        code, out, _ = cli(capfd, *command, "--help")
        assert code == 0
        return " ".join(out.split())

    text = help_of("train")
    for needle in (
        "[default: 200]",
        "[default: point_mass]",
        "point_mass, stump_tracks",
        "ppo, sac",
        "wb_sprl",
        "--eval-every",
        "--n-offset",
        "--checkpoint-every",
        "--device",
        "--logger",
        "--print-config",
    ):
        assert needle in text, needle
    reproduce = help_of("reproduce")
    assert "local|ray" in reproduce and "smoke" in reproduce and "[default: paper]" in reproduce
    report = help_of("report")
    assert "table|md|csv" in report and "[default: table]" in report and "--write" in report


def test_print_config_prints_the_resolved_budget_and_writes_nothing(capfd, tmp_path):
    run = tmp_path / "run"
    code, out, err = cli(capfd, "train", "--steps-per-iteration", "1000", "--n-envs", "8",
                         "--out", str(run), "--print-config")  # fmt: skip
    assert code == 0, err
    cfg = yaml.safe_load(out)
    assert cfg["train"]["iterations"] == 200 and cfg["train"]["steps_per_iteration"] == 1000
    assert cfg["agent"]["params"]["n_epochs"] == 4 and cfg["train"]["loggers"] == ["csv"]
    assert not run.exists()


def test_plugins_show_parameters_targets_and_paper_defaults(capfd):
    code, out, err = cli(capfd, "plugins", "show", "point_mass", "--json")
    assert code == 0, err
    (d,) = json.loads(out)
    assert set(d["targets"]) == {"mu1", "mu2"} and d["targets"]["mu2"]["type"] == "Atoms"
    assert d["curriculum_defaults"]["wb_sprl"]["delta"] == 4.0
    assert d["defaults"]["steps_per_iteration"] == 4096 and d["defaults"]["n_offset"] == 5
    cur = json.loads(cli(capfd, "plugins", "show", "wb_sprl", "--json")[1])[0]
    params = {p["name"]: p for p in cur["parameters"]}
    assert params["delta"]["default"] == 4.0 and params["delta"]["description"]
    assert "Literal" in params["estimator.kind"]["type"]  # nested models, dotted like --set
    assert cur["uses_target"] is True
    code, out, _ = cli(capfd, "plugins", "show", "vds")
    assert code == 0 and "target: never read" in " ".join(out.split())
    # Shown as text, not read as rich markup ("[int]" a style tag); constraints as the base type.
    assert re.search(r"hidden\s*│\s*list\[int\]", out), out
    code, out, _ = cli(capfd, "plugins", "show", "ppo")
    assert "learning_rate" in out and "--set agent.NAME=VALUE" in out
    code, _, err = cli(capfd, "plugins", "show", "wb_sprll")
    assert code == 4 and "Did you mean 'wb_sprl'" in err


# --------------------------------------------------------------------------- clean output


def test_json_stdout_stays_json_while_libraries_print(tmp_path):
    """KeOps is imported mid-run (POT imports it at WB-SPRL's first update); a Python print and
    a C-level write to descriptor 1 happen in every iteration."""
    import importlib.util

    if importlib.util.find_spec("pykeops") is None:
        pytest.skip("needs pykeops (the keops extra)")
    run = tmp_path / "run"
    args = [
        "train", *TINY[:2], "--steps-per-iteration", "600", "--n-envs", "4",
        "--set", "train.eval_episodes=4", "--curriculum", "wb_sprl", "--iterations", "2",
        "--n-offset", "1", "--out", str(run), "--json",
    ]  # fmt: skip
    code = (
        "import os, sys\n"
        "assert 'pykeops' not in sys.modules\n"
        "import sprlcli.training as t\n"
        "orig = t.Session.run_iteration\n"
        "def noisy(self, *a, **k):\n"
        "    print('python noise'); os.write(1, b'C noise\\n')\n"
        "    return orig(self, *a, **k)\n"
        "t.Session.run_iteration = noisy\n"
        "from sprlcli.cli import main\n"
        f"try:\n    main({args!r})\nfinally:\n"
        "    print('keops imported:', 'pykeops' in sys.modules, file=sys.stderr)\n"
    )
    res = run_sprl_python(code)
    assert res.returncode == 0, res.stderr
    assert json.loads(res.stdout)["final"]["iteration"] == 2
    assert "python noise" in res.stderr and "C noise" in res.stderr
    assert "keops imported: True" in res.stderr
    # Third-party noise filtered where sprl triggers it: KeOps' CPU notice, SB3's batch warning
    # (a 600-step rollout does not divide by the paper's batch size 512).
    assert "CUDA libraries not found" not in res.stderr and "mini-batch" not in res.stderr


def test_gymnasium_robotics_notice_is_filtered_at_import():
    res = run_sprl_python("import sprl_envs.pick_and_place")
    assert res.returncode == 0, res.stderr
    assert "Adroit" not in res.stderr


def test_evaluate_reports_spread_and_takes_target_and_stochastic(capfd, tb_run):
    run = tb_run[0]
    code, out, err = cli(capfd, "evaluate", str(run), "--episodes", "5", "--target", "mu2",
                         "--stochastic", "--json")  # fmt: skip
    assert code == 0, err
    data = json.loads(out)
    assert list(data["targets"]) == ["mu2"] and data["policy"] == "stochastic"
    mu2 = data["targets"]["mu2"]
    assert mu2["episodes"] == 5 and isinstance(mu2["episodes"], int)
    spread = mu2["spread"]["discounted_return"]
    assert spread["mean"] == pytest.approx(mu2["discounted_return"])
    assert spread["sem"] == pytest.approx(spread["std"] / 5**0.5)
    code, _, err = cli(capfd, "evaluate", str(run), "--target", "mu3")
    assert code == 3 and "Allowed: mu1, mu2" in err
    from sprlcli.cli import _metric_cell

    assert _metric_cell(mu2, "discounted_return").count(" ± ") == 1
    assert "(s.e. " in _metric_cell(mu2, "return") and _metric_cell(mu2, "episodes") == "5"


def test_reproduce_log_lines_and_report_writes_only_when_changed(sprl, capfd, tmp_path):
    from test_reproduce import tiny_spec, write_spec

    spec = tiny_spec(curricula=("default",), seeds=1, claims=[], loggers=["tensorboard"])
    path = write_spec(tmp_path, spec)
    exp = tmp_path / "exp"
    res = sprl("reproduce", str(path), "--out", str(exp), "--jobs", "1", "--no-plots")
    assert res.returncode == 0, res.stderr[-3000:]
    run = exp / "runs" / "mu1" / "default" / "seed0"
    log = (run / "log.txt").read_text()
    assert "1 iteration x 512 env steps" in log and re.search(r"\] it 1/1 \| env steps", log)
    assert list((run / "tensorboard").glob("events.*"))  # train.loggers from the spec

    report_json = exp / "report.json"
    before = report_json.stat().st_mtime_ns
    code, out, err = cli(capfd, "report", str(exp), "--no-plots", "--json")
    assert code == 0 and json.loads(out)["runs"] == 1  # an int, as in report.json
    assert report_json.stat().st_mtime_ns == before  # nothing changed, nothing rewritten
    assert cli(capfd, "report", str(exp), "--no-plots", "--write")[0] == 0
    assert report_json.stat().st_mtime_ns > before
    code, _, err = cli(capfd, "report", str(exp), "--json", "--format", "md")
    assert code == 2 and "--format" in err

    # Logger choice is not part of "the same experiment": the spec may drop it.
    del spec["train"]["loggers"]
    write_spec(tmp_path, spec)
    code, out, err = cli(capfd, "reproduce", str(path), "--out", str(exp), "--dry-run", "--json")
    assert code == 0, err
    assert [r["state"] for r in json.loads(out)["runs"]] == ["complete"]


# --------------------------------------------------------------------------- pure parts


def test_eta_counts_every_part_of_an_iteration():
    from sprlcli.progress import Eta, format_duration

    now = [0.0]
    eta = Eta(iterations=10, steps_per_iteration=100, clock=lambda: now[0])
    assert eta.remaining() is None
    now[0] = 1.0
    eta.add_steps(50)  # half an iteration's steps in 1 s: 19 s of steps left
    assert eta.remaining() == pytest.approx(19.0)
    now[0] = 4.0  # the update and evaluation took 2 s more: 4 s per iteration
    eta.add_steps(50)
    eta.iteration_finished(1)
    assert eta.remaining() == pytest.approx(36.0)
    now[0] = 5.0
    assert eta.remaining() == pytest.approx(35.0)
    assert format_duration(3723) == "1:02:03" and format_duration(None) == "?"


def test_logger_names_are_normalised():
    from sprlcli.loggers import normalize, row_values

    assert normalize("tensorboard, wandb") == ["csv", "tensorboard", "wandb"]
    assert normalize(["wandb", "csv", "wandb"]) == ["csv", "wandb"]
    with pytest.raises(ValueError, match="allowed: csv, tensorboard, wandb"):
        normalize(["tb"])
    assert row_values({"iteration": 3, "cur_moved": True, "x": "text"}) == {
        "sprl/iteration": 3.0,
        "sprl/cur_moved": 1.0,
    }


def test_vecenv_reports_monitor_style_episodes():
    """SB3's ep_info_buffer (rollout/ep_rew_mean, ep_len_mean) reads info["episode"]."""
    import numpy as np
    from test_throughput_equivalence import _CountdownBatch, _cycling_source

    from sprlcli.vecenv import CurriculumVecEnv

    horizon = 4
    vec = CurriculumVecEnv(_CountdownBatch(3), _cycling_source([2, 3, 6, 1, 5]), 0.9, horizon)
    vec.reset()
    seen = 0
    for _ in range(8):
        vec.step_async(np.zeros((3, 1), dtype=np.float32))
        _, _, done, infos = vec.step_wait()
        for i in np.flatnonzero(done):
            steps = int(min(infos[i]["terminal_observation"][1], horizon))
            episode = infos[i]["episode"]
            assert episode["l"] == steps and episode["r"] == sum(range(1, steps + 1))
            assert episode["t"] >= 0
            seen += 1
    assert seen == len(vec.pop_finished()) > 3
