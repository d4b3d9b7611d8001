"""`sprl enjoy` watches a run's policy: a GIF and an MP4 for point-mass and the maze."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import sprl
from sprlcli.cli import main

pytest.importorskip("imageio_ffmpeg", reason="MP4 videos need imageio-ffmpeg (sprl[video])")
iio = pytest.importorskip("imageio.v3")

TINY = {
    "iterations": 1,
    "steps_per_iteration": 512,
    "n_envs": 4,
    "n_offset": 0,
    "eval_episodes": 4,
    "agent_params": {"n_epochs": 1, "batch_size": 128},
}


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> dict[str, Path]:
    """A one-iteration run of each 2-D env, trained through the Python API."""
    root = tmp_path_factory.mktemp("enjoy")
    return {
        env: sprl.train(env=env, curriculum="random", out=root / env, **TINY).path
        for env in ("point_mass", "maze")
    }


def sprl_main(capfd, *args: str) -> tuple[int, str, str]:
    """The real CLI in-process (the agent libraries are imported once for all tests)."""
    with pytest.raises(SystemExit) as exit_:
        main([*map(str, args)])
    captured = capfd.readouterr()
    return exit_.value.code, captured.out, captured.err


def read_frames(path: Path) -> np.ndarray:
    plugin = "FFMPEG" if path.suffix == ".mp4" else None
    return iio.imread(path, index=None, plugin=plugin)


@pytest.mark.parametrize("env", ["point_mass", "maze"])
@pytest.mark.parametrize("suffix", [".gif", ".mp4"])
def test_enjoy_writes_a_video_and_prints_each_episode(runs, env, suffix, tmp_path, capfd):
    video = tmp_path / f"{env}{suffix}"
    skip = 25  # a few frames keep the test quick; every step is simulated all the same
    code, out, err = sprl_main(
        capfd, "enjoy", runs[env], "--video", video, "--episodes", "2", "--frame-skip", skip
    )
    assert code == 0, err
    lines = out.splitlines()
    assert [line.split(":")[0] for line in lines] == ["episode 1", "episode 2"]
    assert all("return" in line and "success" in line for line in lines)
    lengths = [int(line.rsplit(" ", 2)[-2]) for line in lines]
    frames = read_frames(video)
    assert frames.shape[1:] == (480, 480, 3)
    # per episode: the reset, every 25th step, and the last step
    assert len(frames) == sum(1 + -(-n // skip) for n in lengths)
    assert np.any(frames[0] != frames[-1])
    assert f"wrote {video}" in err


def test_enjoy_context_checkpoint_json_and_errors(runs, tmp_path, capfd):
    video = tmp_path / "gate.gif"
    code, out, err = sprl_main(
        capfd, "enjoy", runs["point_mass"], "--video", video, "--checkpoint", "1",
        "--context", "-3", "--context", "0.5", "--json", "--frame-skip", "50",
    )  # fmt: skip
    assert code == 0, err
    result = json.loads(out)
    assert result["model"] == "checkpoint 1"
    assert result["episodes"][0]["context"] == {"gate_position": -3.0, "gate_width": 0.5}
    assert {"return", "discounted_return", "success", "length"} <= set(result["episodes"][0])

    bad = [
        (["--context", "9", "--context", "1"], 3, "outside the context space"),
        (["--context", "1"], 3, "2-D contexts"),
        (["--target", "mu9"], 3, "Allowed: mu1, mu2"),
        (["--checkpoint", "7"], 3, "kept: 1"),
    ]
    for extra, exit_code, message in bad:
        code, _, err = sprl_main(
            capfd, "enjoy", runs["point_mass"], "--video", video, "--overwrite", *extra
        )
        assert code == exit_code and message in err, err
    # The video written above is not replaced without --overwrite; a folder is no file name.
    written = video.read_bytes()
    code, _, err = sprl_main(capfd, "enjoy", runs["point_mass"], "--video", video)
    assert code == 3 and "already exists; pass --overwrite" in err, err
    assert video.read_bytes() == written
    (tmp_path / "dir.gif").mkdir()
    code, _, err = sprl_main(capfd, "enjoy", runs["point_mass"], "--video", tmp_path / "dir.gif")
    assert code == 3 and "is a directory" in err, err
    (tmp_path / "dir.gif").rmdir()
    code, _, err = sprl_main(capfd, "enjoy", runs["point_mass"], "--video", tmp_path / "a.avi")
    assert code == 3 and ".gif or .mp4" in err
    assert not (tmp_path / "a.avi").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["gate.gif"]  # no temporary files left
