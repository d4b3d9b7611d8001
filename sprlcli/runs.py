"""The run directory: everything one training run writes, written atomically.

Layout::

    RUN/
      config.yaml        resolved config (every default explicit); resume reads it
      meta.json          command line, package versions, host, start time
      metrics.csv        one row per finished iteration (rewritten atomically from the checkpoint)
      updates.jsonl      one line per curriculum update: what decided it
      snapshots/iter_XXXXX.npz   the curriculum's distribution (particles, weights, extras)
      checkpoints/iter_XXXXX/    agent weights + loop state (curriculum, RNG, metrics rows)
      checkpoints/LATEST         name of the newest complete checkpoint
      final/model.zip            the final agent
      COMPLETE                   written last; a run with it is done

A checkpoint directory is built under a temporary name and renamed into place, and LATEST is
replaced atomically, so a run killed at any moment resumes from its last whole iteration.
Checkpoints are pickles of this run's own state: load only run directories you trust.
"""

from __future__ import annotations

import csv
import io
import json
import os
import pickle
import platform
import shutil
import sys
import tempfile
import time
from collections.abc import Iterable
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

from sprlcli.config import RunConfig, to_yaml
from sprlcli.errors import ConfigError

VERSIONED_PACKAGES = (
    "sprl",
    "numpy",
    "scipy",
    "torch",
    "stable-baselines3",
    "gymnasium",
    "gymnasium-robotics",
    "mujoco",
    "geomloss",
    "pot",
    "scikit-learn",
)
KEEP_CHECKPOINTS = 2


def atomic_write_bytes(path: Path, data: bytes, durable: bool = True) -> None:
    """Write ``path`` whole or not at all: a temporary file renamed over it.

    ``durable`` also fsyncs the data before the rename (4 ms on the benchmark machine). The
    files a run rewrites every iteration skip it: the rename alone already means a killed
    process leaves the old or the new file, never a torn one, and the metrics files are
    rebuilt from the checkpoint on resume.
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            if durable:
                fh.flush()
                os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write_text(path: Path, text: str, durable: bool = True) -> None:
    atomic_write_bytes(path, text.encode(), durable)


def package_versions() -> dict[str, str]:
    out = {"python": platform.python_version()}
    for name in VERSIONED_PACKAGES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


def save_snapshot_npz(
    path: Path, particles: np.ndarray, weights: np.ndarray | None, extra: dict
) -> None:
    """The one particle format of sprl: ``particles`` (n, d), optional ``weights`` (n,)."""
    buf = io.BytesIO()
    arrays = {"particles": np.asarray(particles, dtype=float)}
    if weights is not None:
        arrays["weights"] = np.asarray(weights, dtype=float)
    arrays.update({k: np.asarray(v) for k, v in extra.items() if k not in arrays})
    np.savez(buf, **arrays)
    atomic_write_bytes(path, buf.getvalue(), durable=False)  # one per iteration


class LineCache:
    """Formatted lines of dicts that, once written, only ever gain keys (metrics rows get
    ``checkpoint_s`` one write later; update records never change).

    The metrics files are rewritten whole every iteration; formatting all rows again made
    that O(iterations) per iteration (7 ms at 200 rows). A line is reformatted only for a
    dict it has not seen at that position, or one that has grown since.
    """

    def __init__(self) -> None:
        self._entries: list[tuple[dict[str, Any], int, str]] = []
        self._context: Any = None

    def lines(self, items: list[dict[str, Any]], fmt, context: Any = None) -> list[str]:
        """``fmt(item)`` for every item, reusing lines formatted under the same ``context``."""
        if context != self._context:
            self._entries, self._context = [], context
        out = []
        for i, item in enumerate(items):
            if i < len(self._entries):
                seen, size, line = self._entries[i]
                if seen is item and size == len(item):
                    out.append(line)
                    continue
            line = fmt(item)
            entry = (item, len(item), line)
            if i < len(self._entries):
                self._entries[i] = entry
            else:
                self._entries.append(entry)
            out.append(line)
        del self._entries[len(items) :]
        return out


class RunDir:
    """A run directory on disk (see the module docstring for its layout)."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self._metrics_lines = LineCache()
        self._update_lines = LineCache()

    # -- creation -------------------------------------------------------------------------------

    @staticmethod
    def check_free(path: Path, overwrite: bool) -> None:
        """Refuse an existing non-empty directory, unless ``overwrite`` and sprl made it.

        ``--overwrite`` deletes the folder, so it is honoured only for a folder that holds a
        run (``config.yaml`` and ``meta.json``) or an experiment (``experiment.json``), never
        for the working directory or one of its parents.
        """
        path = Path(path)
        if path.exists() and not path.is_dir():
            raise ConfigError(f"run directory {path} exists and is not a directory.")
        if not path.exists() or not any(path.iterdir()):
            return
        if not is_sprl_folder(path):
            raise ConfigError(
                f"{path} already exists and is not a sprl run directory (it has no config.yaml "
                f"and meta.json; it holds e.g. '{_first_entry(path)}'). sprl replaces only "
                "folders it made, so nothing was changed. Choose another --out."
            )
        if overwrite and _holds_cwd(path):
            raise ConfigError(
                f"{path} is the working directory or one of its parents; --overwrite will not "
                "delete it. Choose another --out."
            )
        if not overwrite:
            raise ConfigError(
                f"run directory {path} already exists. Use `sprl train --resume {path}` to "
                "continue it, or --overwrite to start it again from scratch."
            )

    @classmethod
    def create(cls, path: Path, cfg: RunConfig, argv: list[str], overwrite: bool = False) -> RunDir:
        """A new run directory at ``path`` (``check_free`` says what ``overwrite`` replaces)."""
        path = Path(path)
        cls.check_free(path, overwrite)
        if path.exists() and any(path.iterdir()):
            shutil.rmtree(path)
        return cls._populate(path, cfg, argv)

    @classmethod
    def recreate(cls, path: Path, cfg: RunConfig, argv: list[str]) -> RunDir:
        """Start a run of an experiment folder again from scratch.

        Only for ``sprl reproduce``, whose runs live at paths it derived itself inside its own
        experiment folder: a run killed while being created may lack ``meta.json`` there.
        """
        path = Path(path)
        if path.exists():
            shutil.rmtree(path)
        return cls._populate(path, cfg, argv)

    @classmethod
    def _populate(cls, path: Path, cfg: RunConfig, argv: list[str]) -> RunDir:
        run = cls(path)
        path.mkdir(parents=True, exist_ok=True)
        atomic_write_text(run.config_path, to_yaml(cfg))
        meta = {
            "command": argv,
            "cwd": os.getcwd(),
            "versions": package_versions(),
            "host": platform.node(),
            "platform": platform.platform(),
            "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
            "python": sys.executable,
        }
        atomic_write_text(run.path / "meta.json", json.dumps(meta, indent=2))
        return run

    @classmethod
    def open(cls, path: Path) -> RunDir:
        run = cls(Path(path))
        if not run.config_path.exists():
            raise ConfigError(f"{path} is not a sprl run directory (no config.yaml).")
        return run

    # -- paths ----------------------------------------------------------------------------------

    @property
    def config_path(self) -> Path:
        return self.path / "config.yaml"

    @property
    def checkpoints(self) -> Path:
        return self.path / "checkpoints"

    @property
    def final_model(self) -> Path:
        return self.path / "final" / "model.zip"

    @property
    def is_complete(self) -> bool:
        return (self.path / "COMPLETE").exists()

    def snapshot_path(self, iteration: int) -> Path:
        return self.path / "snapshots" / f"iter_{iteration:05d}.npz"

    # -- metrics --------------------------------------------------------------------------------

    def write_metrics(self, rows: list[dict[str, Any]]) -> None:
        fields: list[str] = []
        seen: set[str] = set()
        for row in rows:
            for k in row:
                if k not in seen:
                    seen.add(k)
                    fields.append(k)

        def fmt(row: dict[str, Any]) -> str:
            buf = io.StringIO()
            csv.writer(buf).writerow([row.get(k, "") for k in fields])
            return buf.getvalue()

        header = io.StringIO()
        csv.writer(header).writerow(fields)
        lines = self._metrics_lines.lines(rows, fmt, context=tuple(fields))
        text = header.getvalue() + "".join(lines)
        atomic_write_text(self.path / "metrics.csv", text, durable=False)

    def read_metrics(self) -> list[dict[str, str]]:
        path = self.path / "metrics.csv"
        if not path.exists():
            return []
        with path.open() as fh:
            return list(csv.DictReader(fh))

    def write_updates(self, updates: Iterable[dict[str, Any]]) -> None:
        lines = self._update_lines.lines(
            list(updates), lambda u: json.dumps(u, default=_json_default) + "\n"
        )
        atomic_write_text(self.path / "updates.jsonl", "".join(lines), durable=False)

    # -- checkpoints ----------------------------------------------------------------------------

    def save_checkpoint(self, iteration: int, state: dict[str, Any], save_agent) -> None:
        """Write agent + loop state as checkpoint ``iteration``; then point LATEST at it."""
        self.checkpoints.mkdir(parents=True, exist_ok=True)
        name = f"iter_{iteration:05d}"
        tmp = Path(tempfile.mkdtemp(dir=self.checkpoints, prefix=f".{name}."))
        try:
            save_agent(str(tmp / "agent.zip"))
            with (tmp / "state.pkl").open("wb") as fh:
                pickle.dump(state, fh, protocol=pickle.HIGHEST_PROTOCOL)
            final = self.checkpoints / name
            if final.exists():
                shutil.rmtree(final)
            os.replace(tmp, final)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        atomic_write_text(self.checkpoints / "LATEST", name, durable=False)
        for old in sorted(self.checkpoints.glob("iter_*"))[:-KEEP_CHECKPOINTS]:
            shutil.rmtree(old, ignore_errors=True)

    def latest_checkpoint(self) -> Path | None:
        pointer = self.checkpoints / "LATEST"
        if not pointer.exists():
            return None
        path = self.checkpoints / pointer.read_text().strip()
        return path if (path / "state.pkl").exists() else None

    @staticmethod
    def load_state(checkpoint: Path) -> dict[str, Any]:
        path = checkpoint / "state.pkl"
        try:
            with path.open("rb") as fh:
                return pickle.load(fh)
        except Exception as exc:  # truncated or foreign file: name it instead of crashing
            raise ConfigError(
                f"checkpoint {path} cannot be read ({type(exc).__name__}: {exc}). Delete "
                f"{checkpoint} and point {checkpoint.parent / 'LATEST'} at an older checkpoint, "
                "or start the run again with --overwrite."
            ) from None

    def mark_complete(self) -> None:
        atomic_write_text(self.path / "COMPLETE", time.strftime("%Y-%m-%dT%H:%M:%S%z"))


def is_sprl_folder(path: Path) -> bool:
    """A folder sprl made: a run (config.yaml + meta.json) or an experiment (experiment.json)."""
    path = Path(path)
    run = (path / "config.yaml").is_file() and (path / "meta.json").is_file()
    return run or (path / "experiment.json").is_file()


def _holds_cwd(path: Path) -> bool:
    here, target = Path.cwd().resolve(), path.resolve()
    return here == target or target in here.parents


def _first_entry(path: Path) -> str:
    names = sorted(p.name for p in path.iterdir())
    return names[0][:80] if names else ""


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    return str(obj)
