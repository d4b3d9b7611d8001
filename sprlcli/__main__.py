"""``python -m sprlcli`` is the ``sprl`` command, and :func:`main` its console-script entry.

The entry point lives here, not in ``sprlcli.cli``, so that a Ctrl-C while ``sprlcli.cli``
and its dependencies are still being imported (about a second) is caught too: it prints the
same one-line message as any other interruption and exits 130, without a traceback. SIGTERM
is handled as Ctrl-C is (:func:`stop_gracefully_on_sigterm`).
"""

from __future__ import annotations

import os
import signal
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
    for sig in (signal.SIGINT, signal.SIGTERM):  # a second signal must not interrupt the exit
        signal.signal(sig, signal.SIG_IGN)
    if "logging" in sys.modules:
        sys.modules["logging"].shutdown()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except Exception:  # a closed or broken pipe must not turn 130 into a traceback
            pass
    os._exit(EXIT_INTERRUPTED)


def _terminate_as_interrupt(signum: int, frame: object) -> None:
    raise KeyboardInterrupt


def stop_gracefully_on_sigterm() -> None:
    """Make SIGTERM stop ``sprl`` as Ctrl-C does: ``sprl train`` keeps its last checkpoint,
    ``sprl reproduce``'s runs checkpoint the iteration they are in, and a second signal stops
    at once.

    ``kill PID`` and batch schedulers (SLURM before its SIGKILL, Kubernetes) send SIGTERM, and
    a job started in the background by a script (``nohup sprl reproduce ... &``) has SIGINT
    ignored, so without this the only way to stop it would kill it outright, with its workers
    mid-iteration and no "interrupted" line. A SIGTERM that was set to be ignored stays
    ignored.
    """
    if signal.getsignal(signal.SIGTERM) is signal.SIG_DFL:
        signal.signal(signal.SIGTERM, _terminate_as_interrupt)


def main() -> None:
    stop_gracefully_on_sigterm()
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
