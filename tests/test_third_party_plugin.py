"""A separately packaged plugin is installed, listed, checked and trained with via the CLI."""

from __future__ import annotations

import json

import yaml

# installed_plugin (tests/conftest.py) pip-installs tests/plugin_pkg for this module.


def test_listed_checked_and_trained(installed_plugin, sprl, tmp_path):
    listed = sprl("plugins", "list", "--json")
    assert listed.returncode == 0, listed.stderr
    rows = {(r["kind"], r["name"]): r for r in json.loads(listed.stdout)}
    mine = rows[("curriculum", "fixed_context")]
    assert mine["distribution"] == "sprl-example-plugin" and mine["version"] == "0.0.1"
    assert rows[("env", "point_mass")]["distribution"] == "sprl"  # built-ins: the same path

    checked = sprl("plugins", "check", "fixed_context", "--json")
    assert checked.returncode == 0, checked.stderr
    assert json.loads(checked.stdout) == [
        {
            "kind": "curriculum",
            "name": "fixed_context",
            "distribution": "sprl-example-plugin",
            "version": "0.0.1",
            "ok": True,
            "error": None,
        }
    ]

    run = tmp_path / "run"
    res = sprl(
        "train", "--curriculum", "fixed_context", "--iterations", "1", "--out", str(run),
        "--steps-per-iteration", "512", "--n-envs", "4",
        "--set", "curriculum.context=[2.0, 1.0]", "--set", "train.n_offset=0",
        "--set", "train.eval_episodes=4",
    )  # fmt: skip
    assert res.returncode == 0, res.stderr
    cfg = yaml.safe_load((run / "config.yaml").read_text())
    assert cfg["curriculum"] == {"name": "fixed_context", "params": {"context": [2.0, 1.0]}}
    updates = [json.loads(line) for line in (run / "updates.jsonl").read_text().splitlines()]
    assert updates[0]["episodes_seen"] > 0  # its update saw the iteration's episodes
    import numpy as np

    with np.load(run / "snapshots" / "iter_00001.npz") as z:
        np.testing.assert_allclose(z["particles"], [[2.0, 1.0]])
