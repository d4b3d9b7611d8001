"""Checkpoint a replay buffer in segments, writing only what changed since the last checkpoint.

A run checkpoints every iteration, and SB3's ``save_replay_buffer`` pickles the whole buffer
each time: stump tracks' 2M-transition buffer is ~460 MB, so a 1000-iteration run would write
~460 GB. Between two checkpoints SAC adds one iteration's transitions (20,000 of them there),
so almost all of the buffer is unchanged.

Here the buffer's rows (axis 0 of every array: one vectorised step of ``n_envs`` transitions)
are cut into segments of ``segment_rows`` rows, each kept as one ``.npz`` file in a *store*
folder that outlives single checkpoints. A checkpoint writes the segments that its iteration
touched, under new names, and a small JSON manifest next to the agent file naming the file of
every segment, ``pos`` and ``full``. Files are never rewritten in place, so each manifest's
files stay valid while it is kept; a save deletes the files that no manifest beside its own
(the run's other checkpoints) and none of the last ``KEEP_MANIFESTS`` it wrote names.

What changed is found from SB3's counters: every env step adds one row (also SAC's random
warm-up), so ``(num_timesteps - saved) // n_envs`` rows were written from the saved ``pos`` on;
any disagreement with the buffer's own ``pos`` marks everything changed. The row at ``pos``
counts as changed too: with ``optimize_memory_usage`` SB3 writes the next observation there.

Only SB3's plain :class:`~stable_baselines3.common.buffers.ReplayBuffer` and
:class:`~stable_baselines3.common.buffers.DictReplayBuffer` are segmented; other buffers (HER's
keeps per-episode bookkeeping outside its arrays) are pickled whole by the caller.
"""

from __future__ import annotations

import copy
import json
import os
import secrets
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from stable_baselines3.common.buffers import DictReplayBuffer, ReplayBuffer

FORMAT = 1
MANIFEST_SUFFIX = ".replay.json"
SEGMENT_BYTES = 4 << 20  # ~4 MiB per segment file: an iteration rewrites one or a few
# A checkpoint being written, the one before it and the one before that (the run keeps two
# whole checkpoints and deletes the oldest only after writing the newest).
KEEP_MANIFESTS = 3


def supports(buffer: object) -> bool:
    """Whether ``buffer`` is one of the types whose whole state is its arrays, pos and full."""
    return type(buffer) in (ReplayBuffer, DictReplayBuffer)


def buffer_arrays(buffer: ReplayBuffer | DictReplayBuffer) -> dict[str, np.ndarray]:
    """The buffer's per-row arrays by name (a dict observation's keys as ``observations.key``)."""
    arrays: dict[str, np.ndarray] = {}
    for name, value in vars(buffer).items():
        if isinstance(value, np.ndarray) and value.shape[:1] == (buffer.buffer_size,):
            arrays[name] = value
        elif isinstance(value, Mapping):
            for key, sub in value.items():
                if isinstance(sub, np.ndarray) and sub.shape[:1] == (buffer.buffer_size,):
                    arrays[f"{name}.{key}"] = sub
    return arrays


def segment_rows(arrays: Mapping[str, np.ndarray]) -> int:
    """Rows per segment so that one segment holds about ``SEGMENT_BYTES``."""
    row_bytes = sum(a.nbytes // max(1, len(a)) for a in arrays.values())
    return max(1, SEGMENT_BYTES // max(1, row_bytes))


def changed_segments(
    saved_pos: int, rows_added: int, pos: int, n_rows: int, seg_rows: int
) -> set[int] | None:
    """Segments touched by ``rows_added`` rows written from ``saved_pos`` on (None: all).

    ``pos`` is the buffer's position now; a count that does not lead from ``saved_pos`` to
    ``pos`` means the counters cannot be trusted, and every segment is rewritten.
    """
    if rows_added < 0 or (saved_pos + rows_added) % n_rows != pos:
        return None
    if rows_added + 1 >= n_rows:
        return None
    rows = (saved_pos + np.arange(rows_added + 1)) % n_rows  # + 1: the row at pos
    return {int(s) for s in np.unique(rows // seg_rows)}


@dataclass
class _Saved:
    """What the last save or load left in the store: where new rows start."""

    num_timesteps: int
    pos: int
    seg_rows: int
    files: list[str]


@dataclass
class SegmentedReplayStore:
    """Writes and reads one agent's replay-buffer segments in ``store`` (a folder).

    A save keeps every file that a manifest in a sibling folder of its own manifest names (the
    run's other checkpoints, ``checkpoints/iter_*/``), and those of the last
    ``KEEP_MANIFESTS`` manifests it wrote or read; it deletes the store's other segments.
    """

    store: Path
    _saved: _Saved | None = None
    _recent: deque[set[str]] = field(default_factory=lambda: deque(maxlen=KEEP_MANIFESTS - 1))

    def save(
        self, buffer: ReplayBuffer | DictReplayBuffer, manifest: Path, num_timesteps: int
    ) -> None:
        """Write the changed segments into the store and the manifest to ``manifest``."""
        arrays = buffer_arrays(buffer)
        n_rows = buffer.buffer_size
        seg_rows = segment_rows(arrays)
        n_segments = -(-n_rows // seg_rows)
        changed: set[int] | None = None
        files: list[str] = [""] * n_segments
        last = self._saved
        if last is not None and (last.seg_rows, len(last.files)) == (seg_rows, n_segments):
            files = list(last.files)
            rows_added = (num_timesteps - last.num_timesteps) // buffer.n_envs
            changed = changed_segments(last.pos, rows_added, buffer.pos, n_rows, seg_rows)
        if changed is None:
            changed = set(range(n_segments))
        self.store.mkdir(parents=True, exist_ok=True)
        token = secrets.token_hex(4)
        for k in sorted(changed):
            name = f"seg{k:06d}-{token}.npz"
            rows = slice(k * seg_rows, min(n_rows, (k + 1) * seg_rows))
            _write_npz(self.store / name, {key: a[rows] for key, a in arrays.items()})
            files[k] = name
        record = {
            "format": FORMAT,
            # Both resolved: a run reached through a symlink must find its store again.
            "store": os.path.relpath(self.store.resolve(), manifest.parent.resolve()),
            "buffer_size": n_rows,
            "segment_rows": seg_rows,
            "pos": int(buffer.pos),
            "full": bool(buffer.full),
            "arrays": {k: [str(a.dtype), list(a.shape)] for k, a in arrays.items()},
            "segments": files,
        }
        tmp = manifest.with_name(f".{manifest.name}.tmp")
        tmp.write_text(json.dumps(record))
        os.replace(tmp, manifest)
        keep = set(files).union(*self._recent)
        for sibling in manifest.parent.parent.glob(f"*/{manifest.name}"):
            keep.update(_named_segments(sibling))
        for path in self.store.glob("seg*.npz"):
            if path.name not in keep:
                path.unlink(missing_ok=True)
        self._remember(_Saved(num_timesteps, int(buffer.pos), seg_rows, files))

    def _remember(self, saved: _Saved) -> None:
        self._recent.append(set(saved.files))
        self._saved = saved

    def load(
        self, buffer: ReplayBuffer | DictReplayBuffer, manifest: Path, num_timesteps: int
    ) -> ReplayBuffer | DictReplayBuffer:
        """The buffer of ``manifest``: ``buffer`` (built by SB3 for the same spaces) filled
        from its segments.

        A manifest of the same transitions in another layout (``n_envs``, ``buffer_size``:
        ``sprl watch`` and ``sprl evaluate`` build a one-env agent) fills a copy of ``buffer``
        in the saved layout instead, as SB3's ``load_replay_buffer`` would replace it. Raises
        ``ValueError`` naming the file when a segment is missing or the transitions differ.
        """
        record = json.loads(manifest.read_text())
        if record.get("format") != FORMAT:
            raise ValueError(f"{manifest} has replay-store format {record.get('format')!r}")
        arrays = buffer_arrays(buffer)
        saved = {k: (dtype, tuple(shape)) for k, (dtype, shape) in record["arrays"].items()}
        ours = {k: (str(a.dtype), a.shape) for k, a in arrays.items()}
        if saved != ours:
            per_transition = {k: (d, sh[2:]) for k, (d, sh) in saved.items()}
            if per_transition != {k: (d, sh[2:]) for k, (d, sh) in ours.items()}:
                raise ValueError(
                    f"{manifest} describes replay arrays {record['arrays']}, but this agent's "
                    f"buffer holds other transitions: {ours} (another env?)"
                )
            buffer = _relaid(buffer, saved)
            arrays = buffer_arrays(buffer)
        self.store = (manifest.parent.resolve() / record["store"]).resolve()
        seg_rows = int(record["segment_rows"])
        for k, name in enumerate(record["segments"]):
            path = self.store / name
            if not path.is_file():
                raise ValueError(f"replay segment {path} named by {manifest} is missing")
            rows = slice(k * seg_rows, min(buffer.buffer_size, (k + 1) * seg_rows))
            with np.load(path) as seg:
                for key, a in arrays.items():
                    a[rows] = seg[key]
        buffer.pos = int(record["pos"])
        buffer.full = bool(record["full"])
        self._recent.clear()
        self._remember(_Saved(num_timesteps, buffer.pos, seg_rows, list(record["segments"])))
        return buffer


def _relaid(
    buffer: ReplayBuffer | DictReplayBuffer, layout: Mapping[str, tuple[str, tuple[int, ...]]]
) -> ReplayBuffer | DictReplayBuffer:
    """A shallow copy of ``buffer`` with zeroed arrays of ``layout``'s shapes."""
    new = copy.copy(buffer)
    for name, (dtype, shape) in layout.items():
        attr, _, key = name.partition(".")
        array = np.zeros(shape, dtype=dtype)
        if key:
            setattr(new, attr, {**getattr(new, attr), key: array})
        else:
            setattr(new, attr, array)
    rows, n_envs = next(iter(layout.values()))[1][:2]
    new.buffer_size, new.n_envs = rows, n_envs
    return new


def _named_segments(manifest: Path) -> list[str]:
    """The segment files a manifest names (none if it cannot be read: a kill mid-write)."""
    try:
        return list(json.loads(manifest.read_text())["segments"])
    except (OSError, ValueError, KeyError, TypeError):
        return []


def _write_npz(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """An uncompressed ``.npz`` written under a temporary name and renamed into place."""
    tmp = path.with_name(f".{path.name}.tmp")
    with tmp.open("wb") as fh:
        np.savez(fh, allow_pickle=False, **arrays)
    os.replace(tmp, path)
