"""Atomic writes: a file is replaced whole or not at all, with the user's umask.

Everything sprl writes for the user (run files, reports, plots, particle files, renders,
videos) goes through :class:`AtomicPath`: the data is written to a temporary file in the
target's folder (named ``.<name>.<random><suffix>``) and renamed over the target, so a kill at
any moment leaves the old file or the new one, never a torn one. ``mkstemp`` creates its file
private (0600); the temporary is given the mode a plain ``open()`` would have given
(:func:`umask_mode`) before the rename, so results on a shared filesystem stay readable by the
group as the umask says.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path


def umask_mode(base: int = 0o666) -> int:
    """``base`` under the process's umask: what a plain ``open()`` (0o666) or ``mkdir()``
    (0o777) would give."""
    mask = os.umask(0)  # the only portable way to read the umask is to set it
    os.umask(mask)
    return base & ~mask


class AtomicPath:
    """A temporary file beside ``path`` that becomes ``path`` on :meth:`commit`.

    As a context manager it yields the temporary's path and commits when the block succeeds,
    else removes the temporary::

        with AtomicPath(out, suffix=".png") as tmp:
            fig.savefig(tmp)  # writers that pick the format by extension need its suffix

    ``suffix`` is the temporary's (default ``.tmp``, which a run's clean-up recognises).
    """

    def __init__(self, path: str | os.PathLike[str], suffix: str = ".tmp") -> None:
        self.path = Path(path)
        folder, prefix = self.path.parent, f".{self.path.name}."
        fd, tmp = tempfile.mkstemp(dir=folder, prefix=prefix, suffix=suffix)
        os.close(fd)
        self.tmp = Path(tmp)

    def commit(self) -> Path:
        """Give the temporary the umask's mode and rename it over ``path``."""
        try:
            os.chmod(self.tmp, umask_mode())
            os.replace(self.tmp, self.path)
        except BaseException:
            self.discard()
            raise
        return self.path

    def discard(self) -> None:
        self.tmp.unlink(missing_ok=True)

    def __enter__(self) -> Path:
        return self.tmp

    def __exit__(self, exc_type: type[BaseException] | None, *_: object) -> None:
        if exc_type is None:
            self.commit()
        else:
            self.discard()


def atomic_write(path: str | os.PathLike[str], data: bytes | str, durable: bool = True) -> None:
    """Write ``data`` (text as UTF-8) to ``path`` whole or not at all, creating its folders.

    ``durable`` also fsyncs the data before the rename (4 ms on the benchmark machine). The
    files a run rewrites every iteration skip it: the rename alone already means a killed
    process leaves the old or the new file, never a torn one, and the metrics files are
    rebuilt from the checkpoint on resume.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    raw = data.encode() if isinstance(data, str) else data
    with AtomicPath(path) as tmp, open(tmp, "wb") as fh:
        fh.write(raw)
        if durable:
            fh.flush()
            os.fsync(fh.fileno())
