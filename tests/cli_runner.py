"""Run the real CLI in a subprocess, as a user would.

A module of its own rather than part of conftest.py: tests/plugin_pkg has a conftest.py too, and
``from conftest import ...`` would get whichever of the two pytest imported last.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path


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


def planned_states(*args: str | Path) -> dict[str, str]:
    """``sprl reproduce ARGS --dry-run --json``: each planned run's id and state."""
    dry = run_sprl(*(str(a) for a in args), "--dry-run", "--json")
    assert dry.returncode == 0, dry.stderr[-3000:]
    return {r["run_id"]: r["state"] for r in json.loads(dry.stdout)["runs"]}
