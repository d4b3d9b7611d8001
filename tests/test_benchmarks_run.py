"""Every benchmark still runs, at its smallest settings.

The benchmarks run on demand, not in CI, so a change to the code they drive can break them
unnoticed (curricula_baselines.py passed a CurriculumContext field that no longer existed).
This runs each as a user would, on a few steps; what they measure is benchmarks/RESULTS.md's.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"

SMALLEST = {
    "curricula_baselines.py": ["--iterations", "2", "--no-ppo"],
    "curricula_particles.py": ["--updates", "2", "--episodes", "40"],
    "curricula_sprl.py": ["--updates", "2"],
    "envs_maze.py": ["--steps", "200", "--n-envs", "2"],
    "envs_pick_and_place.py": ["--runs", "1", "--steps", "100"],
    "envs_stump_tracks.py": ["--steps", "200"],
    "ot_toolkit.py": ["--sizes", "200", "--repeats", "1", "--backends", "sinkhorn/tensorized"],
    "replay_checkpoint.py": ["--buffer-size", "1000", "--steps", "100", "--checkpoints", "2"],
    "run_cost.py": [
        *("--curricula", "default", "--iterations", "2", "--results", "{tmp}"),
        *("--set", "train.eval_episodes=4"),
    ],
    "throughput.py": ["--steps", "4096", "--repeats", "1", "--n-envs", "4"],
}


def test_every_benchmark_is_listed():
    assert {p.name for p in BENCHMARKS.glob("*.py")} == set(SMALLEST)


@pytest.mark.parametrize("script", sorted(SMALLEST))
def test_the_benchmark_runs_at_its_smallest_settings(script, tmp_path):
    args = [a.replace("{tmp}", str(tmp_path / "results")) for a in SMALLEST[script]]
    done = subprocess.run(
        [sys.executable, str(BENCHMARKS / script), *args],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    assert done.stdout.strip(), f"{script} printed nothing"
    if script == "run_cost.py":  # the runs took the --set, and the table says so
        assert "Settings changed from the spec's: train.eval_episodes=4." in done.stdout
        record = (tmp_path / "results" / "default.json").read_text()
        assert '"train.eval_episodes=4"' in record
