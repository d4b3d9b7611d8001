"""Keeping stdout for data: with ``--json`` it carries one JSON document and nothing else.

Libraries print where they like: KeOps' notices and compiler messages, W&B, a plugin's
``print``; some write to file descriptor 1 from C or from a child process. Redirecting
``sys.stdout`` alone would miss those, so :func:`stdout_reserved` points descriptor 1 itself
at stderr while a command works, and :func:`emit` writes data to the real stdout.
:func:`json_guard` wraps a command so that its ``--json`` (``json_out``) turns this on.
"""

from __future__ import annotations

import contextlib
import functools
import os
import sys
from collections.abc import Callable, Iterator
from typing import ParamSpec, TypeVar

P = ParamSpec("P")
R = TypeVar("R")
_real_stdout: list[int] = []  # descriptors of the real stdout while reserved (innermost last)


@contextlib.contextmanager
def stdout_reserved() -> Iterator[None]:
    """Send everything written to stdout (Python or C level) to stderr while active;
    :func:`emit` still reaches the real stdout."""
    sys.stdout.flush()
    sys.stderr.flush()
    try:
        saved = os.dup(1)
    except OSError:  # no descriptor 1 (closed by the caller): nothing to protect
        yield
        return
    old_stdout = sys.stdout
    os.dup2(2, 1)
    sys.stdout = sys.stderr
    _real_stdout.append(saved)
    try:
        yield
    finally:
        _real_stdout.pop()
        sys.stderr.flush()
        os.dup2(saved, 1)
        os.close(saved)
        sys.stdout = old_stdout


def emit(text: str) -> None:
    """Write ``text`` (plus a newline) to the real stdout, reserved or not."""
    if not text.endswith("\n"):
        text += "\n"
    if not _real_stdout:
        sys.stdout.write(text)
        sys.stdout.flush()
        return
    data = text.encode()
    while data:  # os.write may write less than asked (pipes)
        data = data[os.write(_real_stdout[-1], data) :]


def json_guard(command: Callable[P, R]) -> Callable[P, R]:
    """Run ``command`` under :func:`stdout_reserved` when it is called with ``json_out=True``.

    The wrapper keeps the command's signature (``functools.wraps``), which is what typer reads.
    """

    @functools.wraps(command)
    def run(*args: P.args, **kwargs: P.kwargs) -> R:
        if not kwargs.get("json_out"):
            return command(*args, **kwargs)
        with stdout_reserved():
            return command(*args, **kwargs)

    return run
