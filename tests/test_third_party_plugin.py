"""A separately packaged plugin is installed, listed, checked and trained with via the CLI."""

from __future__ import annotations

import csv
import json
import re
from pathlib import Path

import numpy as np
import yaml

from sprlcli.api import SNAPSHOT_SAMPLES

# installed_plugin (tests/conftest.py) pip-installs tests/plugin_pkg for this module.
REPO = Path(__file__).resolve().parents[1]
PLUGIN_PKG = REPO / "tests" / "plugin_pkg"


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
        "train", "--curriculum", "fixed_context", "--iterations", "2", "--out", str(run),
        "--steps-per-iteration", "512", "--n-envs", "4",
        "--set", "curriculum.context=[2.0, 1.0]", "--set", "train.n_offset=0",
        "--set", "train.eval_episodes=4",
    )  # fmt: skip
    assert res.returncode == 0, res.stderr
    cfg = yaml.safe_load((run / "config.yaml").read_text())
    assert cfg["curriculum"] == {"name": "fixed_context", "params": {"context": [2.0, 1.0]}}
    updates = [json.loads(line) for line in (run / "updates.jsonl").read_text().splitlines()]
    assert len(updates) == 2 and updates[0]["episodes_seen"] > 0  # it saw the episodes
    # its state field counts every episode; the metrics rows carry update()'s scalars
    assert updates[1]["episodes"] == updates[0]["episodes_seen"] + updates[1]["episodes_seen"]
    rows = list(csv.DictReader((run / "metrics.csv").open()))
    assert [int(r["cur_episodes"]) for r in rows] == [u["episodes"] for u in updates]
    with np.load(run / "snapshots" / "iter_00002.npz") as z:  # the base class's snapshot
        assert len(z["particles"]) == SNAPSHOT_SAMPLES
        np.testing.assert_allclose(np.unique(z["particles"], axis=0), [[2.0, 1.0]])


def test_the_example_curriculum_is_under_50_lines_with_its_pyproject():
    """The issue's bar for the contract: a new curriculum in its own package, pyproject
    included, in under 50 lines (tests/plugin_pkg is docs/plugins.md's example, verbatim)."""
    files = [
        PLUGIN_PKG / "pyproject.toml",
        *sorted((PLUGIN_PKG / "sprl_example_plugin").rglob("*.py")),
    ]
    lines = sum(len(f.read_text().splitlines()) for f in files)
    assert lines < 50, f"{lines} lines in {[f.name for f in files]}"


def test_the_docs_show_the_example_package_verbatim():
    """docs/plugins.md's curriculum and pyproject are tests/plugin_pkg's files, so the example
    that meets the kit and trains above is the one a reader copies."""
    doc = (REPO / "docs" / "plugins.md").read_text().split("### A curriculum")[1]
    doc = doc.split("\n### ")[0]
    blocks = dict(re.findall(r"```(python|toml)\n(.*?)```", doc, flags=re.DOTALL))
    assert blocks["python"] == (PLUGIN_PKG / "sprl_example_plugin" / "__init__.py").read_text()
    assert blocks["toml"] == (PLUGIN_PKG / "pyproject.toml").read_text()
