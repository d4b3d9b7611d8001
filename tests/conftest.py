"""Shared test fixtures: run the real CLI in a subprocess (as a user would)."""

from __future__ import annotations

import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from cli_runner import run_sprl

REPO = Path(__file__).resolve().parents[1]

# A suite started as a background job of a non-interactive shell (`bash .ci/run &`, nohup) inherits
# SIGINT ignored, and so would every sprl it starts: the Ctrl-C tests need it delivered, as on a
# terminal. A handler (unlike SIG_IGN) is not inherited through exec, so children get the default.
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)


@pytest.fixture
def sprl():
    return run_sprl


@pytest.fixture
def w2_every_update(monkeypatch):
    """WB-SPRL and CURROT log W2 to mu at every update (runs: every w2_every-th), for the
    tests that follow it."""
    from sprl_curricula.particles import ParticleCurriculum

    monkeypatch.setattr(ParticleCurriculum, "w2_every", 1)


PLUGIN_PKG = Path(__file__).parent / "plugin_pkg"


@pytest.fixture(scope="module")
def installed_plugin(tmp_path_factory):
    """tests/plugin_pkg (a third-party curriculum, fixed_context) pip-installed for a module.

    Built from a copy: a build in place leaves ``sprl_example_plugin.egg-info`` in
    tests/plugin_pkg, which pytest puts on sys.path (the package has a conftest.py), so every
    later session would still find the plugin's entry points after the uninstall and collect
    tests for it that a fresh checkout does not.
    """
    source = tmp_path_factory.mktemp("plugin") / "plugin_pkg"
    ignore = shutil.ignore_patterns("build", "*.egg-info", "__pycache__", ".pytest_cache")
    shutil.copytree(PLUGIN_PKG, source, ignore=ignore)
    pip = [sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--no-build-isolation"]
    subprocess.run([*pip, str(source)], check=True)
    yield
    subprocess.run(
        [sys.executable, "-m", "pip", "uninstall", "--yes", "--quiet", "sprl-example-plugin"],
        check=False,
    )
