"""``python -m sprlcli`` is the ``sprl`` command, and :func:`main` its console-script entry.

The entry point lives here, not in ``sprlcli.cli``, so that a Ctrl-C while ``sprlcli.cli``
and its dependencies are still being imported (about a second) is caught too: it prints the
same one-line message as any other interruption and exits 130, without a traceback.
"""

from __future__ import annotations

import os
import sys

EXIT_INTERRUPTED = 130  # sprlcli.errors.EXIT_INTERRUPTED, which may not be imported yet
INTERRUPTED_MESSAGE = "interrupted."


def _exit_interrupted() -> None:
    """Exit 130 now, after flushing what was printed.

    Not ``sys.exit``: when the Ctrl-C landed in code that a C extension ran through
    ``PyRun_*`` (pybind11 does, while torch imports), CPython remembers an "unhandled"
    KeyboardInterrupt and, after a normal exit, kills itself with SIGINT instead of exiting
    130. Every file sprl writes is atomic or flushed by then, and workers exit with their
    launcher, so skipping the interpreter's finalisation loses nothing.
    """
    if "logging" in sys.modules:
        sys.modules["logging"].shutdown()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except Exception:  # a closed or broken pipe must not turn 130 into a traceback
            pass
    os._exit(EXIT_INTERRUPTED)


def main() -> None:
    try:
        from sprlcli.cli import main as cli_main
    except KeyboardInterrupt:
        sys.stderr.write(INTERRUPTED_MESSAGE + "\n")
        _exit_interrupted()
    try:
        cli_main()
    except SystemExit as exc:
        if exc.code == EXIT_INTERRUPTED:
            _exit_interrupted()
        raise
    except KeyboardInterrupt:  # between cli_main's own handlers and its exit
        sys.stderr.write(INTERRUPTED_MESSAGE + "\n")
        _exit_interrupted()


if __name__ == "__main__":
    main()
