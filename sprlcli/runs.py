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
      checkpoints/agent_store/   what the agent keeps across checkpoints (SAC: replay segments)
      final/model.zip            the final agent
      tensorboard/, wandb/       with train.loggers (sprlcli.loggers): mirrors of metrics.csv
      COMPLETE                   written last; a run with it is done

A checkpoint directory is built under a temporary name and renamed into place, and LATEST is
replaced atomically, so a run killed at any moment resumes from its last whole iteration.
Temporaries a kill left behind (``checkpoints/.iter_*``, ``.*.tmp``) are removed by the next
checkpoint or resume. LATEST must name a checkpoint of this run (``iter_NNNNN``); a missing,
garbage or dangling LATEST falls back to the newest whole checkpoint, with a note.
Checkpoints are pickles of this run's own state: load only run directories you trust.

One process writes a run at a time: ``sprl train``, ``--resume`` and ``sprl reproduce``'s
workers hold an exclusive ``flock`` on the run directory itself (:meth:`RunDir.lock`).
"""

from __future__ import annotations

import csv
import io
import json
import os
import pickle
import platform
import re
import shutil
import sys
import tempfile
import time
from collections.abc import Iterable
from dataclasses import dataclass
from enum import StrEnum
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

from sprlcli import state_pickle
from sprlcli.atomic import atomic_write, umask_mode
from sprlcli.config import RunConfig, load_yaml, to_yaml, validate
from sprlcli.errors import ConfigError, excerpt, reason

try:
    import fcntl
except ImportError:  # not POSIX: runs are not locked
    fcntl = None  # type: ignore[assignment]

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
CHECKPOINT_NAME = re.compile(r"iter_\d{5,}")
# What every checkpoint's state.pkl holds (Session.state); anything else is not a checkpoint.
STATE_KEYS = ("iteration", "curriculum", "rows", "updates", "torch_rng", "env_steps")


class RunState(StrEnum):
    """What a run directory needs next (:meth:`RunDir.state`), or what a plan decided for it.

    A folder on disk is ``complete`` (it has COMPLETE), ``resume`` (a config and a whole
    checkpoint: continue from it), ``restart`` (it exists, but holds nothing to continue from:
    killed before its first checkpoint) or ``new``. A plan of ``sprl reproduce``
    (:mod:`sprlcli.experiment`) may also say ``missing`` (a plugin it needs is not installed)
    or, in a dry run of ``--with``, ``reuse`` (a base experiment's complete run would be linked).
    """

    COMPLETE = "complete"
    RESUME = "resume"
    RESTART = "restart"
    NEW = "new"
    MISSING = "missing"
    REUSE = "reuse"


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
    arrays: dict[str, Any] = {"particles": np.asarray(particles, dtype=float)}  # savez's **kwds
    if weights is not None:
        arrays["weights"] = np.asarray(weights, dtype=float)
    arrays.update({k: np.asarray(v) for k, v in extra.items() if k not in arrays})
    np.savez(buf, **arrays)
    atomic_write(path, buf.getvalue(), durable=False)  # one per iteration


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


@dataclass(frozen=True)
class Wording:
    """How an error names the options of the command that made a run."""

    out: str
    overwrite: str
    resume: str  # with {path}


CLI_WORDS = Wording("--out", "--overwrite", "`sprl train --resume {path}`")
PYTHON_WORDS = Wording("out=", "overwrite=True", "`sprl.resume('{path}')`")


class RunDir:
    """A run directory on disk (see the module docstring for its layout)."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        # Things worth telling the user (e.g. a LATEST that had to be ignored), once each.
        self.notes: list[str] = []
        self._lock_fd: int | None = None
        # Set by create(): a new run this process started (discard() may remove it), and
        # whether create() made the folder itself.
        self.fresh = False
        self._made_folder = False
        self._metrics_lines = LineCache()
        self._update_lines = LineCache()

    # -- creation -------------------------------------------------------------------------------

    @staticmethod
    def check_free(path: Path, overwrite: bool, words: Wording = CLI_WORDS) -> None:
        """Refuse an existing non-empty directory, unless ``overwrite`` and sprl made it.

        ``--overwrite`` deletes the folder, so it is honoured only for a folder that holds a
        run (``config.yaml`` and ``meta.json``) or an experiment (``experiment.json``), never
        for the working directory or one of its parents. ``words`` names the options as the
        caller knows them (the CLI's flags, or :data:`PYTHON_WORDS`).
        """
        path = Path(path)
        out, over = words.out, words.overwrite
        if path.is_symlink() and not path.exists():
            raise ConfigError(
                f"run directory {path} is a symlink to {os.readlink(path)}, which does not "
                f"exist. Create that folder, or choose another {out}."
            )
        if path.exists() and not path.is_dir():
            raise ConfigError(f"run directory {path} exists and is not a directory.")
        if not path.exists() or not any(path.iterdir()) or _cut_short_creation(path):
            return  # nothing to keep: a kill while creating a run leaves no checkpoint
        if not is_sprl_folder(path):
            raise ConfigError(
                f"{path} already exists and is not a sprl run directory (it has no config.yaml "
                f"and meta.json; it holds e.g. '{_first_entry(path)}'). sprl replaces only "
                f"folders it made, so nothing was changed. Choose another {out}."
            )
        if overwrite and _holds_cwd(path):
            raise ConfigError(
                f"{path} is the working directory or one of its parents; {over} will not "
                f"delete it. Choose another {out}."
            )
        if not overwrite:
            raise ConfigError(
                f"run directory {path} already exists. Use {words.resume.format(path=path)} to "
                f"continue it, or {over} to start it again from scratch."
            )

    @classmethod
    def create(
        cls,
        path: Path,
        cfg: RunConfig,
        argv: list[str],
        overwrite: bool = False,
        lock: bool = False,
        words: Wording = CLI_WORDS,
    ) -> RunDir:
        """A new run directory at ``path`` (``check_free`` says what ``overwrite`` replaces).

        With ``lock`` the directory is locked (:meth:`lock`) before anything in it changes and
        stays locked until :meth:`unlock` or the process ends.
        """
        path = Path(path)
        cls.check_free(path, overwrite, words)
        made = not path.exists()
        try:
            path.mkdir(parents=True, exist_ok=True)
        except OSError as exc:  # read-only, a file on the way, a dangling symlink
            raise ConfigError(
                f"cannot create the run directory {path}: {reason(exc)}. Nothing was "
                f"written; choose another {words.out}."
            ) from None
        run = cls(path)
        run.fresh, run._made_folder = True, made
        if lock:
            run.lock()
            cls.check_free(path, overwrite, words)  # again: another process may have got here
        try:
            return run.reset(cfg, argv)
        except OSError as exc:
            if made:
                shutil.rmtree(path, ignore_errors=True)
            raise ConfigError(
                f"cannot write into the run directory {path}: {reason(exc)}. Choose another --out."
            ) from None

    @classmethod
    def recreate(cls, path: Path, cfg: RunConfig, argv: list[str], lock: bool = False) -> RunDir:
        """Start a run of an experiment folder again from scratch.

        Only for ``sprl reproduce``, whose runs live at paths it derived itself inside its own
        experiment folder: a run killed while being created may lack ``meta.json`` there. The
        folder is emptied rather than replaced, so a lock held on it stays valid.
        """
        path = Path(path)
        path.mkdir(parents=True, exist_ok=True)
        run = cls(path)
        if lock:
            run.lock()
        return run.reset(cfg, argv)

    def reset(self, cfg: RunConfig, argv: list[str]) -> RunDir:
        """Empty the folder (keeping it, and a lock held on it) and start the run anew.

        COMPLETE and LATEST go first: a kill part-way must not leave a run that still calls
        itself complete, or points at a checkpoint, with its other files gone.
        """
        for marker in (self.complete_marker, self.latest_pointer):
            if marker.is_file() or marker.is_symlink():
                marker.unlink()
        _clear(self.path)
        return self._populate(cfg, argv)

    def _populate(self, cfg: RunConfig, argv: list[str]) -> RunDir:
        self.write_config(cfg)
        meta = {
            "command": argv,
            "cwd": os.getcwd(),
            "versions": package_versions(),
            "host": platform.node(),
            "platform": platform.platform(),
            "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
            "python": sys.executable,
        }
        atomic_write(self.meta_path, json.dumps(meta, indent=2))
        return self

    def discard(self) -> None:
        """Remove what a new run wrote before it trained anything (a logger that could not
        start), so that the same command can simply be run again: the folder's contents,
        and the folder itself if :meth:`create` made it. Only for a run :meth:`create`
        started in this process (:attr:`fresh`); any other run is left as it is."""
        if not self.fresh:
            return
        _clear(self.path)
        if self._made_folder:
            self.path.rmdir()

    @classmethod
    def open(cls, path: Path) -> RunDir:
        run = cls(Path(path))
        if not run.config_path.is_file():
            why = "its config.yaml is not a file" if run.config_path.exists() else "no config.yaml"
            raise ConfigError(f"{path} is not a sprl run directory ({why}).")
        return run

    def read_config(self) -> RunConfig:
        """The run's stored config; an empty or invalid config.yaml is a ConfigError naming it."""
        raw = load_yaml(self.config_path)
        if not raw:
            raise ConfigError(
                f"{self.config_path} is empty; a run's config.yaml holds the resolved config "
                "that `sprl train` wrote. Start the run again with --overwrite."
            )
        cfg = validate(raw, str(self.config_path))
        # sprl train writes the resolved config, which sets every field; one left to its
        # None default means the file was cut short or edited (it would train another run).
        unset = [
            f"{section}.{key}"
            for section in ("env", "agent", "curriculum", "train")
            for key, value in getattr(cfg, section)
            if value is None
        ]
        if unset:
            raise ConfigError(
                f"{self.config_path} does not set {', '.join(unset)}, which the config that "
                "`sprl train` writes always sets: the file was cut short or edited. Put the "
                "run's config back, or start the run again (`sprl train ... --overwrite`; in "
                "a `sprl reproduce` folder, delete the run's folder and reproduce again)."
            )
        return cfg

    def write_config(self, cfg: RunConfig) -> None:
        """Store the resolved config (a new run, or a resume that extends it)."""
        atomic_write(self.config_path, to_yaml(cfg))

    # -- locking --------------------------------------------------------------------------------

    def lock(self) -> RunDir:
        """Hold an exclusive lock on the run directory until :meth:`unlock` or process exit.

        ``flock`` on the directory itself (no lock file to clean up, and it survives the folder
        being emptied by ``--overwrite``). A second ``sprl train --resume`` of the same run, or
        a ``sprl reproduce`` worker on it, fails at once instead of writing the run twice.
        """
        if fcntl is None or self._lock_fd is not None:
            return self
        fd = os.open(self.path, os.O_RDONLY)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            raise ConfigError(
                f"{self.path} is in use by another sprl process (training, resuming or "
                "reproducing it); wait for it to finish."
            ) from None
        self._lock_fd = fd
        return self

    def unlock(self) -> None:
        if self._lock_fd is not None:
            os.close(self._lock_fd)  # closing the descriptor releases the flock
            self._lock_fd = None

    # -- paths ----------------------------------------------------------------------------------

    @property
    def config_path(self) -> Path:
        return self.path / "config.yaml"

    @property
    def checkpoints(self) -> Path:
        return self.path / "checkpoints"

    @property
    def latest_pointer(self) -> Path:
        """checkpoints/LATEST: the name of the checkpoint a resume continues from."""
        return self.checkpoints / "LATEST"

    @property
    def agent_store(self) -> Path:
        """The agent's folder for state shared between checkpoints (``Agent.save``'s store)."""
        return self.checkpoints / "agent_store"

    @property
    def meta_path(self) -> Path:
        return self.path / "meta.json"

    @property
    def final_model(self) -> Path:
        return self.path / "final" / "model.zip"

    @property
    def complete_marker(self) -> Path:
        return self.path / "COMPLETE"

    @property
    def is_complete(self) -> bool:
        return self.complete_marker.exists()

    # -- state ----------------------------------------------------------------------------------

    def iterations_done(self) -> int:
        """Finished iterations: those of the checkpoint a resume would continue from
        (:meth:`latest_checkpoint`, so a broken LATEST falls back as resume does); 0 without one.
        """
        ckpt = self.latest_checkpoint()
        return int(ckpt.name.removeprefix("iter_")) if ckpt is not None else 0

    def state(self) -> RunState:
        """``complete``, ``resume`` (a config and a checkpoint to continue from), ``restart``
        (the folder exists, with nothing to continue from) or ``new`` (no folder)."""
        if self.is_complete:
            return RunState.COMPLETE
        if self.config_path.exists() and self.latest_checkpoint() is not None:
            return RunState.RESUME
        return RunState.RESTART if self.path.exists() else RunState.NEW

    def reopen(self) -> None:
        """A run about to continue is not complete: drop COMPLETE and its (stale) final model."""
        self.complete_marker.unlink(missing_ok=True)
        shutil.rmtree(self.final_model.parent, ignore_errors=True)

    def read_meta(self) -> dict[str, Any]:
        """meta.json as a mapping ({} when there is none). A ConfigError naming it when it
        cannot be read or is not a JSON object: writing it again would lose the run's command,
        versions and host, so a resume refuses before it changes anything."""
        try:
            text = self.meta_path.read_text()
        except FileNotFoundError:
            return {}
        except (OSError, UnicodeDecodeError) as exc:
            problem = f"cannot be read ({reason(exc)})"
        else:
            try:
                meta = json.loads(text)
            except json.JSONDecodeError as exc:
                problem = f"is not valid JSON ({exc})"
            else:
                if isinstance(meta, dict):
                    return meta
                problem = f"holds {type(meta).__name__} {excerpt(meta)}, not a JSON object"
        raise ConfigError(
            f"{self.meta_path} {problem}. It records the run's command, package versions and "
            "host, and a resume appends to it. Nothing was changed. Restore the file, or move "
            "it aside to resume without that record."
        )

    def record_resume(self, argv: list[str], done: int, device: str | None = None) -> None:
        """Append this resume (command, iteration, package versions and changes, the torch
        device it trains on) to meta.json (:meth:`read_meta`)."""
        meta = self.read_meta()
        versions = package_versions()
        entry = {
            "command": argv,
            "from_iteration": done,
            "time": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
            "versions": versions,
        }
        if device is not None:
            entry["device"] = device
        changed = {k: (meta.get("versions", {}).get(k), v) for k, v in versions.items()}
        entry["versions_changed"] = {
            k: list(v) for k, v in changed.items() if v[0] not in (None, v[1])
        }
        meta.setdefault("resumes", []).append(entry)
        atomic_write(self.meta_path, json.dumps(meta, indent=2))

    def snapshot_path(self, iteration: int) -> Path:
        return self.path / "snapshots" / f"iter_{iteration:05d}.npz"

    def snapshots(self) -> list[tuple[int, Path]]:
        """The curriculum snapshots written so far as (iteration, file), oldest first."""
        found = []
        for f in (self.path / "snapshots").glob("iter_*.npz"):
            try:
                found.append((int(f.stem.removeprefix("iter_")), f))
            except ValueError:  # not a name this run writes
                continue
        return sorted(found)

    # -- metrics --------------------------------------------------------------------------------

    def write_metrics(self, rows: list[dict[str, Any]]) -> None:
        atomic_write(self.path / "metrics.csv", self._metrics_text(rows), durable=False)

    def repair_metrics(self, rows: list[dict[str, Any]]) -> bool:
        """Rewrite metrics.csv from ``rows`` (a checkpoint's) where it does not hold them,
        e.g. deleted or emptied after the run completed; True if it was rewritten. A file
        that holds them is left untouched (its modification time dates a report's inputs)."""
        return self._repair(self.path / "metrics.csv", self._metrics_text(rows))

    def repair_updates(self, updates: list[dict[str, Any]]) -> bool:
        """:meth:`repair_metrics` for updates.jsonl and a checkpoint's ``updates``."""
        text = "".join(_update_line(u) for u in updates)
        return self._repair(self.path / "updates.jsonl", text)

    @staticmethod
    def _repair(path: Path, text: str) -> bool:
        try:
            if path.read_bytes() == text.encode("utf-8"):  # bytes: csv writes \r\n
                return False
        except OSError:
            pass  # missing or unreadable: rewritten
        atomic_write(path, text, durable=False)
        return True

    def _metrics_text(self, rows: list[dict[str, Any]]) -> str:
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
        return header.getvalue() + "".join(lines)

    def read_metrics(self) -> list[dict[str, str]]:
        path = self.path / "metrics.csv"
        if not path.exists():
            return []
        try:
            with path.open(encoding="utf-8", newline="") as fh:
                rows = list(csv.DictReader(fh))
        except (UnicodeDecodeError, csv.Error, OSError) as exc:  # OSError: e.g. a folder
            why = f"{type(exc).__name__}: {reason(exc)}"
        else:
            # DictReader keeps the cells past the header as a list under the key None.
            long = next((i for i, row in enumerate(rows) if None in row), None)
            if long is None:
                return rows
            why = f"line {long + 2} has more cells than the header"
        raise ConfigError(
            f"{path} is not a metrics table ({why}); sprl writes it from the run's "
            "checkpoint, so `sprl train --resume` rewrites it."
        )

    def write_updates(self, updates: Iterable[dict[str, Any]]) -> None:
        lines = self._update_lines.lines(list(updates), _update_line)
        atomic_write(self.path / "updates.jsonl", "".join(lines), durable=False)

    # -- checkpoints ----------------------------------------------------------------------------

    def save_checkpoint(self, iteration: int, state: dict[str, Any], save_agent) -> None:
        """Write agent + loop state as checkpoint ``iteration``; then point LATEST at it."""
        self.checkpoints.mkdir(parents=True, exist_ok=True)
        name = f"iter_{iteration:05d}"
        tmp = Path(tempfile.mkdtemp(dir=self.checkpoints, prefix=f".{name}."))
        try:
            os.chmod(tmp, umask_mode(0o777))
            save_agent(str(tmp / "agent.zip"))
            with (tmp / "state.pkl").open("wb") as fh:
                state_pickle.dump(state, fh)
            final = self.checkpoints / name
            if final.exists():
                shutil.rmtree(final)
            os.replace(tmp, final)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        atomic_write(self.latest_pointer, name, durable=False)
        for old in self._checkpoint_dirs()[:-KEEP_CHECKPOINTS]:
            shutil.rmtree(old, ignore_errors=True)
        self.remove_temporaries()

    def remove_temporaries(self) -> None:
        """Remove what a kill mid-write left: ``checkpoints/.iter_*`` and ``.*.tmp`` files.

        Only the run's writer calls this (it holds the lock), so no temporary is in use.
        """
        for tmp in self.checkpoints.glob(".iter_*"):
            shutil.rmtree(tmp, ignore_errors=True)
        for folder in (self.path, self.checkpoints, self.agent_store, self.path / "snapshots"):
            for tmp in folder.glob(".*.tmp"):
                tmp.unlink(missing_ok=True)

    def _checkpoint_dirs(self) -> list[Path]:
        """This run's checkpoint folders, oldest first (names only this run could have made)."""
        if not self.checkpoints.is_dir():
            return []
        found = [p for p in self.checkpoints.iterdir() if CHECKPOINT_NAME.fullmatch(p.name)]
        return sorted(found, key=lambda p: int(p.name.removeprefix("iter_")))

    def _is_whole(self, checkpoint: Path) -> bool:
        """A checkpoint folder inside this run (not a link out of it) with both of its files."""
        try:
            inside = checkpoint.resolve().parent == self.checkpoints.resolve()
        except OSError:
            return False
        return (
            inside and (checkpoint / "state.pkl").is_file() and (checkpoint / "agent.zip").is_file()
        )

    def _latest_pointer(self) -> tuple[Path | None, str | None]:
        """LATEST's checkpoint, or (None, what is wrong with it); (None, None) without LATEST."""
        pointer = self.latest_pointer
        if not pointer.exists():
            return None, None
        try:
            name = pointer.read_bytes()[:100].decode("ascii").strip()
        except (OSError, UnicodeDecodeError):
            return None, f"{pointer} is not readable text"
        if not CHECKPOINT_NAME.fullmatch(name):
            # Also what keeps LATEST from pointing outside the run (../../other/checkpoints).
            return None, f"{pointer} holds {excerpt(name)}, not a checkpoint name (iter_NNNNN)"
        path = self.checkpoints / name
        if not self._is_whole(path):
            return None, f"{pointer} names {name}, which is missing or incomplete"
        return path, None

    def latest_checkpoint(self) -> Path | None:
        """The checkpoint to resume from (None: none yet).

        LATEST's, normally. A missing, garbage or dangling LATEST (a kill, a hand edit) falls
        back to the newest whole ``iter_*`` folder and adds a note saying so, rather than
        silently starting again from iteration 0.
        """
        path, problem = self._latest_pointer()
        if path is not None:
            return path
        whole = [p for p in self._checkpoint_dirs() if self._is_whole(p)]
        if not whole:
            if problem:
                self._note(f"{problem}, and no other checkpoint is whole.")
            return None
        if problem:
            self._note(f"{problem}; using the newest whole checkpoint, {whole[-1].name}.")
        return whole[-1]

    def _note(self, text: str) -> None:
        if text not in self.notes:
            self.notes.append(text)

    def older_checkpoint_hint(self, checkpoint: Path) -> str:
        return (
            f"Delete {checkpoint} and point {checkpoint.parent / 'LATEST'} at an older checkpoint, "
            "or start the run again with --overwrite."
        )

    def load_state(self, checkpoint: Path) -> dict[str, Any]:
        path = checkpoint / "state.pkl"
        try:
            with path.open("rb") as fh:
                state = pickle.load(fh)
        except Exception as exc:  # truncated or foreign file: name it instead of crashing
            raise ConfigError(
                f"checkpoint {path} cannot be read ({type(exc).__name__}: {reason(exc)}). "
                f"{self.older_checkpoint_hint(checkpoint)}"
            ) from None
        missing = [k for k in STATE_KEYS if not isinstance(state, dict) or k not in state]
        if missing or not isinstance(state["iteration"], int) or state["iteration"] < 0:
            raise ConfigError(
                f"checkpoint {path} is not a sprl checkpoint state (it lacks "
                f"{', '.join(missing) or 'a valid iteration'}). "
                f"{self.older_checkpoint_hint(checkpoint)}"
            )
        return state

    def mark_complete(self) -> None:
        atomic_write(self.complete_marker, time.strftime("%Y-%m-%dT%H:%M:%S%z"))


def _update_line(update: dict[str, Any]) -> str:
    """One line of updates.jsonl."""
    return json.dumps(update, default=_json_default) + "\n"


def is_sprl_folder(path: Path) -> bool:
    """A folder sprl made: a run (config.yaml + meta.json) or an experiment (experiment.json),
    or one a kill left while a run was being created (:func:`_cut_short_creation`)."""
    path = Path(path)
    run = (path / "config.yaml").is_file() and (path / "meta.json").is_file()
    return run or (path / "experiment.json").is_file() or _cut_short_creation(path)


def _cut_short_creation(path: Path) -> bool:
    """What RunDir._populate leaves when killed mid-write: a temporary of config.yaml or
    meta.json (names only sprl makes), perhaps beside config.yaml, and nothing else."""
    names = [p.name for p in path.iterdir()] if path.is_dir() else []
    temps = re.compile(r"\.(config\.yaml|meta\.json)\..+\.tmp")
    return any(temps.fullmatch(n) for n in names) and all(
        n == "config.yaml" or temps.fullmatch(n) for n in names
    )


def _clear(path: Path) -> None:
    """Remove everything inside ``path``, keeping the folder (and any lock held on it)."""
    for child in path.iterdir():
        if child.is_dir() and not child.is_symlink():
            shutil.rmtree(child)
        else:
            child.unlink()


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
