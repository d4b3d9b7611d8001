"""Parsers of command-line values shared by the commands."""

from __future__ import annotations

from pathlib import Path

import typer


def path(text: str) -> Path:
    """A path that refuses the empty string: pathlib reads "" as ".", so ``--out ""`` (an unset
    shell variable) would otherwise write into, or read from, the working directory."""
    if text == "":
        raise typer.BadParameter("is empty; give a path (. for the working directory)")
    return Path(text)
