"""The progress bar of ``sprl train`` (rich, on stderr, off when not a terminal)."""

from __future__ import annotations

from typing import Any

from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)


class TrainProgress:
    """Receives :func:`sprlcli.training.train` events and draws iterations and env steps."""

    def __init__(self, console: Console, enabled: bool = True) -> None:
        self.enabled = enabled
        self.progress = Progress(
            TextColumn("[bold]{task.description}"),
            BarColumn(),
            MofNCompleteColumn(),
            TextColumn("{task.fields[info]}"),
            TimeElapsedColumn(),
            TimeRemainingColumn(),
            console=console,
            disable=not enabled,
        )
        self.task = None

    def __enter__(self) -> TrainProgress:
        self.progress.__enter__()
        return self

    def __exit__(self, *exc: Any) -> None:
        self.progress.__exit__(*exc)

    def event(self, kind: str, data: dict[str, Any]) -> None:
        if not self.enabled:
            return
        if kind == "start":
            total = data["iterations"] * data["steps_per_iteration"]
            done = data["iteration"] * data["steps_per_iteration"]
            self.task = self.progress.add_task("env steps", total=total, completed=done, info="")
        elif kind == "steps" and self.task is not None:
            self.progress.advance(self.task, data["n"])
        elif kind == "iteration" and self.task is not None:
            ret = data.get("eval_discounted_return", data.get("train_discounted_return"))
            info = f"it {data['iteration']}"
            if isinstance(ret, float):
                info += f" J={ret:.3g}"
            self.progress.update(self.task, info=info)
