"""Shared test helpers: run the real CLI in a subprocess (as a user would)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def run_sprl(
    *args: str, cwd: Path | None = None, timeout: float = 600, **kw
) -> subprocess.CompletedProcess:
    env = dict(os.environ)
    env.pop("SPRL_DEBUG", None)
    env.setdefault("OMP_NUM_THREADS", "1")
    return subprocess.run(
        [sys.executable, "-m", "sprlcli", *args],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=timeout,
        env=env,
        **kw,
    )


@pytest.fixture
def sprl():
    return run_sprl


PLUGIN_PKG = Path(__file__).parent / "plugin_pkg"


@pytest.fixture(scope="module")
def installed_plugin():
    """tests/plugin_pkg (a third-party curriculum, fixed_context) pip-installed for a module."""
    pip = [sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--no-build-isolation"]
    subprocess.run([*pip, str(PLUGIN_PKG)], check=True)
    yield
    subprocess.run(
        [sys.executable, "-m", "pip", "uninstall", "--yes", "--quiet", "sprl-example-plugin"],
        check=False,
    )
