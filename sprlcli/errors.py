"""Errors that the CLI turns into one paragraph and a documented exit code.

Exit codes: 0 ok, 1 runtime failure, 2 usage, 3 config / input, 4 plugin, 5 a claim failed,
130 interrupted (after writing a checkpoint).
"""

from __future__ import annotations

import difflib
import reprlib
from collections.abc import Iterable
from typing import Any

EXCERPT_CHARS = 80


class SprlError(Exception):
    """Base of the errors users see; ``exit_code`` is what ``sprl`` exits with."""

    exit_code: int = 1

    def __init__(self, message: str) -> None:
        super().__init__(message)
        self.message = message


class TrainingDiverged(SprlError):
    """The agent produced NaN or inf (exit 1); the run's last checkpoint stands."""


class OutOfMemory(SprlError):
    """The machine (host or GPU memory) could not hold what a plugin builds (exit 1)."""


class UsageError(SprlError):
    """Wrong command-line usage (exit 2)."""

    exit_code = 2


class ConfigError(SprlError):
    """A malformed config, spec or input file, or a bad parameter value (exit 3)."""

    exit_code = 3


class PluginError(SprlError):
    """A plugin that is unknown, broken or violates its contract (exit 4)."""

    exit_code = 4


EXIT_OK = 0
EXIT_RUNTIME = 1
EXIT_USAGE = 2
EXIT_CONFIG = 3
EXIT_PLUGIN = 4
EXIT_CLAIM_FAILED = 5
EXIT_INTERRUPTED = 130


class Interrupted(SprlError):
    """Ctrl-C / SIGINT: the last checkpoint stands (exit 130)."""

    exit_code = 130


# Bounded in depth and width, so even a YAML alias bomb shows in constant time and space.
_REPR = reprlib.Repr()
_REPR.maxlevel = 3
_REPR.maxlist = _REPR.maxtuple = _REPR.maxset = _REPR.maxdict = 4
_REPR.maxstring = _REPR.maxother = _REPR.maxlong = 40


def excerpt(value: Any, limit: int = EXCERPT_CHARS) -> str:
    """A repr of ``value`` of at most ``limit`` characters, for error messages.

    Error messages quote the bad value; a full ``repr`` of a huge (or alias-expanded) input
    would make the error path itself hang, so nested containers are cut at a few items and
    levels, and the text at ``limit`` characters.
    """
    try:
        text = _REPR.repr(value)
    except Exception:  # a value whose __repr__ fails must not turn one error into another
        text = f"<{type(value).__name__}>"
    return text if len(text) <= limit else text[: limit - 3] + "..."


def reason(exc: BaseException, limit: int = 200) -> str:
    """What an exception says, as one line of at most ``limit`` characters (its type's name
    when it says nothing), for the "because" part of an error message.

    Unlike :func:`excerpt` (a repr, cut to a few dozen characters, for a bad value), it keeps
    the library's own words readable.
    """
    try:  # a message that fails to render must not replace the error it explains
        said = str(exc)[: limit * 4]  # bounded before splitting: messages can be huge
    except Exception:
        said = ""
    text = " ".join(said.split()) or type(exc).__name__
    return text if len(text) <= limit else text[: limit - 3] + "..."


def did_you_mean(name: object, choices: Iterable[object], clause: bool = False) -> str:
    """The hint for a misspelt ``name``: " Did you mean 'x'?" after a sentence, or with
    ``clause`` "; did you mean 'x'?" inside one; "" when no choice is close.

    Every "unknown name" message of sprl (plugins, parameters, keys, targets, specs) suggests
    through this, so they all suggest alike.
    """
    close = difflib.get_close_matches(str(name), [str(c) for c in choices], n=1)
    if not close:
        return ""
    return f"; did you mean '{close[0]}'?" if clause else f" Did you mean '{close[0]}'?"
