"""Reading and writing weighted particle sets: ``.npy``, ``.npz`` and ``.csv`` files.

One format is shared with the curriculum snapshots ``sprl train`` writes
(``snapshots/iter_XXXXX.npz`` with key ``particles`` (N, d) and optional ``weights`` (N,)),
so those files are valid inputs as they are. Any other key in an ``.npz`` is ignored.

- ``.npy``: one (N, d) numeric array (a 1-D array is read as N one-dimensional particles).
- ``.npz``: key ``particles``, optional key ``weights``.
- ``.csv``: comma-separated numbers, one particle a row, with or without a header row; a
  header column named ``weight`` or ``weights`` holds the particle masses.

Pickles are never loaded (``allow_pickle=False``). An array's header is read first, so an
object array (a pickle), a file of the other format, or a header that announces more data
than the file holds (truncated, or hostile: (1e11, 2) in a few bytes) is refused before
anything is allocated. Every problem raises :class:`sprlcli.errors.ConfigError` (exit code 3)
with one paragraph naming the file. Output paths are checked (extension, folder exists and is
writable, not a directory) before any work. Writes are atomic: a temporary file in the target
directory, then ``os.replace``.
"""

from __future__ import annotations

import csv
import io
import math
import os
import zipfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import numpy as np

from sprlcli.atomic import AtomicPath
from sprlcli.errors import ConfigError, excerpt, reason

FORMATS = (".npy", ".npz", ".csv")
WEIGHT_COLUMNS = ("weight", "weights")
# Masses written as float64 and normalised may be off by rounding; more is a real mistake.
WEIGHT_SUM_TOL = 1e-6
# W2 squares distances: beyond ~1e154 they overflow float64 (inf), so larger values are refused.
MAX_ABS_VALUE = 1e150
NPY_MAGIC = b"\x93NUMPY"
ZIP_MAGIC = b"PK\x03\x04"


@dataclass(frozen=True)
class ParticleSet:
    """Particles (N, d) float64 with optional masses (N,) summing to one, and their source."""

    particles: np.ndarray
    weights: np.ndarray | None
    path: Path

    @property
    def n(self) -> int:
        return int(self.particles.shape[0])

    @property
    def dim(self) -> int:
        return int(self.particles.shape[1])


def _fail(path: Path, problem: str) -> ConfigError:
    return ConfigError(f"Particle file '{path}': {problem}")


def _suffix(path: Path) -> str:
    return path.suffix.lower()


def _numeric(arr: np.ndarray, path: Path, what: str) -> np.ndarray:
    if arr.dtype.kind not in "biuf":
        raise _fail(
            path,
            f"{what} has dtype {arr.dtype}, not a numeric array; save plain float arrays "
            "(object arrays and pickles are never loaded).",
        )
    return np.asarray(arr, dtype=np.float64)


def _magic(path: Path) -> bytes:
    try:
        with path.open("rb") as fh:
            return fh.read(6)
    except OSError as exc:
        raise _fail(path, f"cannot be read ({exc.strerror or exc}).") from None


def _check_header(fh: IO[bytes], size: int, path: Path, what: str) -> None:
    """Refuse an array before numpy allocates it: a pickle, or more data than there is.

    ``fh`` is at the start of a .npy stream of ``size`` bytes (a file, or an .npz member).
    """
    fmt = np.lib.format
    try:
        version = fmt.read_magic(fh)
        if version == (1, 0):
            shape, _, dtype = fmt.read_array_header_1_0(fh)
        elif version == (2, 0):
            shape, _, dtype = fmt.read_array_header_2_0(fh)
        else:
            return  # a newer format: numpy's own checks apply
    except (ValueError, EOFError, OSError) as exc:
        raise _fail(path, f"{what} is not a readable .npy array ({reason(exc)}).") from None
    if dtype.hasobject:
        raise _fail(
            path,
            f"{what} holds Python objects (dtype {dtype}), which only unpickling could read; "
            "pickles are refused for safety, save a plain numeric (N, d) array instead.",
        )
    need = math.prod(shape) * dtype.itemsize
    have = size - fh.tell()
    if need > have:
        raise _fail(
            path,
            f"{what} is truncated or damaged: its header announces a {dtype} array of shape "
            f"{excerpt(shape)} ({need:,} bytes) but only {max(have, 0):,} bytes follow.",
        )


def _load_npy(path: Path) -> tuple[np.ndarray, np.ndarray | None]:
    magic = _magic(path)
    if magic.startswith(ZIP_MAGIC):
        raise _fail(path, "is an .npz archive with a .npy name; rename it to .npz.")
    if not magic.startswith(NPY_MAGIC):
        raise _fail(path, "is not a .npy file (it does not start with numpy's header).")
    try:
        with path.open("rb") as fh:
            _check_header(fh, path.stat().st_size, path, "the array")
        arr = np.load(path, allow_pickle=False)
    except (ValueError, OSError, EOFError) as exc:
        raise _fail(path, f"is not a readable .npy file ({reason(exc)}).") from None
    return _numeric(arr, path, "the array"), None


def _load_npz(path: Path) -> tuple[np.ndarray, np.ndarray | None]:
    magic = _magic(path)
    if magic.startswith(NPY_MAGIC):
        raise _fail(path, "is a single .npy array with an .npz name; rename it to .npy.")
    if not magic.startswith(ZIP_MAGIC):
        raise _fail(path, "is not an .npz archive (it is not a zip file).")
    try:
        with zipfile.ZipFile(path) as zf:
            members = {info.filename: info for info in zf.infolist()}
            for key in ("particles", "weights"):
                info = members.get(f"{key}.npy")
                if info is not None:
                    with zf.open(info) as fh:
                        _check_header(fh, info.file_size, path, f"'{key}'")
        with np.load(path, allow_pickle=False) as data:
            if "particles" not in data.files:
                keys = ", ".join(data.files) or "none"
                raise _fail(
                    path,
                    f"has no array named 'particles' (keys: {excerpt(keys)}); save it with "
                    "np.savez(path, particles=..., weights=...).",
                )
            particles = _numeric(data["particles"], path, "'particles'")
            weights = None
            if "weights" in data.files:
                weights = _numeric(data["weights"], path, "'weights'")
    except (ValueError, OSError, EOFError, zipfile.BadZipFile) as exc:
        raise _fail(path, f"is not a readable .npz archive ({reason(exc)}).") from None
    return particles, weights


def _is_number(s: str) -> bool:
    try:
        float(s)
    except ValueError:
        return False
    return True


def _load_csv(path: Path) -> tuple[np.ndarray, np.ndarray | None]:
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise _fail(path, f"cannot be read as UTF-8 text ({exc}).") from None
    rows = [
        (i + 1, [c.strip() for c in row])
        for i, row in enumerate(csv.reader(io.StringIO(text)))
        if any(c.strip() for c in row)
    ]
    header: list[str] | None = None
    if rows and not all(_is_number(c) for c in rows[0][1]):
        header = [c.lower() for c in rows.pop(0)[1]]
    if not rows:
        raise _fail(path, "contains no particles (no data rows).")
    width = len(header) if header is not None else len(rows[0][1])
    values = np.empty((len(rows), width))
    for r, (line, cells) in enumerate(rows):
        if len(cells) != width:
            raise _fail(path, f"line {line} has {len(cells)} columns where {width} were expected.")
        for c, cell in enumerate(cells):
            try:
                values[r, c] = float(cell)
            except ValueError:
                raise _fail(
                    path,
                    f"line {line}, column {c + 1} holds the non-numeric value {cell!r}; every "
                    "row after an optional header must be comma-separated numbers.",
                ) from None
    weight_cols = [i for i, h in enumerate(header or []) if h in WEIGHT_COLUMNS]
    if len(weight_cols) > 1:
        raise _fail(path, "has more than one weight column.")
    if weight_cols:
        keep = [i for i in range(width) if i != weight_cols[0]]
        return values[:, keep], values[:, weight_cols[0]]
    return values, None


def _validate(path: Path, particles: np.ndarray, weights: np.ndarray | None) -> ParticleSet:
    if particles.ndim == 1:
        particles = particles[:, None]
    if particles.ndim != 2:
        raise _fail(path, f"holds an array of shape {particles.shape}; expected (N, d).")
    if particles.shape[0] == 0 or particles.shape[1] == 0:
        raise _fail(path, f"contains no particles (shape {particles.shape}).")
    bad = ~np.isfinite(particles)
    if bad.any():
        row = int(np.argwhere(bad)[0][0])
        raise _fail(
            path,
            f"contains NaN or infinite values ({int(bad.sum())} of them, the first in row "
            f"{row + 1}); remove or fix them.",
        )
    biggest = float(np.abs(particles).max())
    if biggest > MAX_ABS_VALUE:
        raise _fail(
            path,
            f"holds values as large as {biggest:.3g}; squared distances between such "
            f"particles overflow float64, so values beyond {MAX_ABS_VALUE:g} are refused. "
            "Rescale the contexts.",
        )
    if weights is not None:
        weights = np.asarray(weights, dtype=np.float64)
        n = particles.shape[0]
        if weights.ndim != 1:
            raise _fail(
                path,
                f"has weights of shape {weights.shape}; expected one weight per particle, ({n},).",
            )
        if weights.shape[0] != n:
            raise _fail(path, f"has {weights.shape[0]} weights for {n} particles.")
        if not np.all(np.isfinite(weights)):
            raise _fail(path, "has NaN or infinite weights.")
        if np.any(weights < 0):
            raise _fail(path, f"has negative weights (smallest {weights.min():.6g}).")
        total = float(weights.sum())
        if abs(total - 1.0) > WEIGHT_SUM_TOL:
            raise _fail(path, f"has weights that sum to {total:.9g}, not 1.")
        weights = weights / total
    return ParticleSet(np.ascontiguousarray(particles), weights, path)


def read_particles(path: str | os.PathLike[str]) -> ParticleSet:
    """Load and validate one particle file (see the module docstring for the formats)."""
    path = Path(path)
    if not path.exists():
        raise _fail(path, "does not exist.")
    if not path.is_file():
        raise _fail(path, "is not a regular file.")
    if path.stat().st_size == 0:
        raise _fail(path, "is empty (0 bytes).")
    loaders = {".npy": _load_npy, ".npz": _load_npz, ".csv": _load_csv}
    loader = loaders.get(_suffix(path))
    if loader is None:
        raise _fail(path, f"has an unknown extension; use one of {', '.join(FORMATS)}.")
    particles, weights = loader(path)
    return _validate(path, particles, weights)


def check_same_dimension(sets: Sequence[ParticleSet]) -> int:
    """The common dimension d of ``sets``; a ConfigError naming each file's d otherwise."""
    dims = {s.dim for s in sets}
    if len(dims) != 1:
        listing = "; ".join(f"'{s.path}' is {s.dim}-D" for s in sets)
        raise ConfigError(f"Particle files have different dimensions: {listing}.")
    return dims.pop()


def check_output_path(
    path: str | os.PathLike[str], *, overwrite: bool, weights: bool = False
) -> Path:
    """Refuse an output path before any work: bad extension, missing folder, or existing file.

    ``weights=True`` says masses will be written, which ``.npy`` cannot hold.
    """
    path = Path(path)
    suffix = _suffix(path)
    if suffix not in FORMATS:
        raise ConfigError(
            f"Output file '{path}': unknown extension {path.suffix!r}; use one of "
            f"{', '.join(FORMATS)}."
        )
    if weights and suffix == ".npy":
        raise ConfigError(
            f"Output file '{path}': the result has non-uniform particle weights, which .npy "
            "cannot store; write .npz or .csv instead."
        )
    check_writable(path, "Output file", overwrite)
    return path


def check_writable(path: Path, what: str, overwrite: bool) -> None:
    """Refuse, before any work, an output that could not be written (or would replace one)."""
    path = Path(path)
    if not path.parent.is_dir():
        raise ConfigError(f"{what} '{path}': the folder '{path.parent}' does not exist.")
    if path.is_dir():
        raise ConfigError(f"{what} '{path}' is a directory; give a file name.")
    if not os.access(path.parent, os.W_OK | os.X_OK):
        raise ConfigError(f"{what} '{path}': the folder '{path.parent}' is not writable.")
    if path.exists() and not overwrite:
        raise ConfigError(f"{what} '{path}' already exists; pass --overwrite to replace it.")


def write_particles(
    path: str | os.PathLike[str],
    particles: np.ndarray,
    weights: np.ndarray | None = None,
    *,
    overwrite: bool = False,
) -> Path:
    """Write particles (and masses) in the format of ``path``'s extension, atomically."""
    path = check_output_path(path, overwrite=overwrite, weights=weights is not None)
    particles = np.asarray(particles, dtype=np.float64)
    with AtomicPath(path) as tmp, open(tmp, "wb") as fh:
        suffix = _suffix(path)
        if suffix == ".npy":
            np.save(fh, particles, allow_pickle=False)
        elif suffix == ".npz":
            arrays: dict[str, Any] = {"particles": particles}  # Any: savez's **kwds type
            if weights is not None:
                arrays["weights"] = np.asarray(weights, dtype=np.float64)
            np.savez(fh, **arrays)
        else:
            cols = [f"x{i}" for i in range(particles.shape[1])]
            table = particles
            if weights is not None:
                cols.append("weight")
                table = np.column_stack([particles, weights])
            np.savetxt(fh, table, delimiter=",", header=",".join(cols), comments="", fmt="%.17g")
    return path
