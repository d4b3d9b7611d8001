"""Every built-in curriculum trains point-mass through the CLI and its update is logged."""

from __future__ import annotations

import json

import numpy as np
import pytest

CURRICULA = ["g_sprl", "np_sprl", "wb_sprl", "currot", "alp_gmm", "goal_gan", "acl", "plr", "vds"]


@pytest.mark.parametrize("name", CURRICULA)
def test_curriculum_trains_point_mass(sprl, tmp_path, name):
    run = tmp_path / name
    res = sprl(
        "train", "--curriculum", name, "--target", "mu2", "--iterations", "2", "--out", str(run),
        "--steps-per-iteration", "1024", "--n-envs", "4",
        "--set", "train.n_offset=0", "--set", "train.eval_episodes=4",
    )  # fmt: skip
    assert res.returncode == 0, res.stderr
    updates = [json.loads(line) for line in (run / "updates.jsonl").read_text().splitlines()]
    assert [u["iteration"] for u in updates] == [1, 2]
    for k in (1, 2):
        with np.load(run / "snapshots" / f"iter_{k:05d}.npz", allow_pickle=False) as z:
            particles = z["particles"]
            assert particles.ndim == 2 and particles.shape[1] == 2
            assert np.all(particles >= [-4.0, 0.5]) and np.all(particles <= [4.0, 8.0])
            assert np.isfinite(particles).all()
    assert (run / "COMPLETE").exists()
