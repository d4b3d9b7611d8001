"""What ``sprl train`` and ``sprl reproduce`` show while they run, all on stderr (stdout is
for data and ``--json``).

* :func:`budget_line`: the first line, with the resolved budget (iterations x env steps), so
  a default never runs silently (``--steps-per-iteration 1000`` alone still means 200
  iterations);
* :class:`TrainProgress`: on a terminal, a rich bar that names what the loop is doing
  (learning / updating curriculum / evaluating / checkpointing), with labelled columns and an
  ETA that counts every part of an iteration;
* :class:`LineLog`: anywhere else (stderr redirected, a reproduction's ``log.txt``), one line
  per finished iteration.

Both receive the events of :func:`sprlcli.training.train` (``start``, ``steps``, ``phase``,
``iteration``, ``done``). :class:`ExperimentProgress` is ``sprl reproduce``'s one line for the
whole experiment, updated from the launcher's polling state.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any, Self, TextIO

from rich.console import Console
from rich.progress import (
    BarColumn,
    Progress,
    ProgressColumn,
    TaskID,
    TextColumn,
    TimeElapsedColumn,
)
from rich.text import Text

if TYPE_CHECKING:
    from sprlcli.launch import LaunchState


def budget_line(cfg: Any, done: int = 0) -> str:
    """The resolved budget of a run config, e.g. '200 iterations x 4,096 env steps = ...'."""
    t = cfg.train
    total = t.iterations * t.steps_per_iteration
    when = f"every {t.eval_every} iterations and at the end" if t.eval_every else "at the end"
    text = (
        f"{t.iterations} iteration{'s' if t.iterations != 1 else ''} x "
        f"{t.steps_per_iteration:,} env steps = {total:,} env steps"
        f" ({cfg.env.name} {cfg.env.target}, {cfg.agent.name}, {cfg.curriculum.name}, "
        f"{t.n_envs} envs, seed {t.seed}, device {t.device}; evaluation {when} on "
        f"{t.eval_episodes} episodes; curriculum updates from iteration {t.n_offset + 1})"
    )
    if done:
        text = f"resuming after iteration {done}: {text}"
    return text


def format_duration(seconds: float | None) -> str:
    """H:MM:SS, or '?' when unknown."""
    if seconds is None or not math.isfinite(seconds):
        return "?"
    s = int(round(max(0.0, seconds)))
    return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}"


class Eta:
    """Time left, counting every part of an iteration (learning, update, evaluation, saving).

    Once an iteration of this process has finished, the estimate is the mean wall time per
    finished iteration times the iterations left, less the time already spent in the current
    one; during the first iteration only the env-step rate is known, so it extrapolates that.
    """

    def __init__(
        self,
        iterations: int,
        steps_per_iteration: int,
        done: int = 0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.iterations = iterations
        self.steps_per_iteration = steps_per_iteration
        self.done = done
        self.clock = clock
        self.started = self.iteration_started = clock()
        self.finished_here = 0
        self.steps_here = 0

    def add_steps(self, n: int) -> None:
        self.steps_here += n

    def iteration_finished(self, iteration: int) -> None:
        self.done = iteration
        self.finished_here += 1
        self.iteration_started = self.clock()

    def remaining(self) -> float | None:
        now = self.clock()
        left = self.iterations - self.done
        if left <= 0:
            return 0.0
        if self.finished_here:
            per_iteration = (self.iteration_started - self.started) / self.finished_here
            return max(0.0, per_iteration * left - (now - self.iteration_started))
        if self.steps_here and now > self.started:
            rate = self.steps_here / (now - self.started)
            return (left * self.steps_per_iteration - self.steps_here) / rate
        return None


def _num(value: Any, spec: str = ".3g") -> str:
    if isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value):
        return format(value, spec)
    return "-"


def iteration_line(data: dict[str, Any], iterations: int, total_steps: int, eta: str) -> str:
    """One finished iteration (an 'iteration' event) as a plain line."""
    stamp = time.strftime("%Y-%m-%dT%H:%M:%S")
    seconds = " ".join(
        f"{label} {_num(data.get(key), '.2f')}s"
        for label, key in (
            ("learn", "learn_s"),
            ("update", "update_s"),
            ("eval", "eval_s"),
            ("ckpt", "checkpoint_s"),
        )
    )
    return (
        f"[{stamp}] it {data['iteration']}/{iterations}"
        f" | env steps {data['env_steps']:,}/{total_steps:,}"
        f" | J train {_num(data.get('train_discounted_return'))}"
        f" eval {_num(data.get('eval_discounted_return'))}"
        f" | success train {_num(data.get('train_success_rate'), '.2f')}"
        f" eval {_num(data.get('eval_success_rate'), '.2f')}"
        f" | curriculum {data.get('curriculum_phase') or '-'}"
        f" | {seconds} | ETA {eta}"
    )


class LineLog:
    """One line per finished iteration on ``stream`` (default: stderr), flushed at once."""

    def __init__(self, stream: TextIO | None = None) -> None:
        self.stream = stream
        self.eta: Eta | None = None
        self.total_steps = 0
        self.iterations = 0

    def __enter__(self) -> LineLog:
        return self

    def __exit__(self, *exc: Any) -> None:
        pass

    def event(self, kind: str, data: dict[str, Any]) -> None:
        if kind == "start":
            self.iterations = data["iterations"]
            self.total_steps = data["iterations"] * data["steps_per_iteration"]
            self.eta = Eta(data["iterations"], data["steps_per_iteration"], data["iteration"])
        elif kind == "steps" and self.eta is not None:
            self.eta.add_steps(data["n"])
        elif kind == "iteration" and self.eta is not None:
            self.eta.iteration_finished(data["iteration"])
            line = iteration_line(
                data, self.iterations, self.total_steps, format_duration(self.eta.remaining())
            )
            stream = self.stream or sys.stderr  # looked up late: the launcher swaps stderr
            print(line, file=stream, flush=True)


class _EtaColumn(ProgressColumn):
    """'ETA H:MM:SS' from an :class:`Eta`, recomputed at every refresh."""

    def __init__(self, holder: TrainProgress) -> None:
        super().__init__()
        self.holder = holder

    def render(self, task: Any) -> Text:
        eta = self.holder.eta
        return Text(f"ETA {format_duration(eta.remaining() if eta else None)}")


class _Bar:
    """A rich ``Progress`` of ``columns`` on ``console``, shown while used as a context manager
    (``enabled`` False: shows nothing)."""

    def __init__(self, console: Console, enabled: bool, *columns: str | ProgressColumn) -> None:
        self.enabled = enabled
        self.progress = Progress(*columns, console=console, disable=not enabled)
        self.task: TaskID | None = None

    def __enter__(self) -> Self:
        self.progress.__enter__()
        return self

    def __exit__(self, *exc: Any) -> None:
        self.progress.__exit__(*exc)


class TrainProgress(_Bar):
    """A rich bar on a terminal: phase, env steps, iteration, last J, elapsed and ETA."""

    def __init__(self, console: Console, enabled: bool = True) -> None:
        self.eta: Eta | None = None
        super().__init__(
            console,
            enabled,
            TextColumn("[bold]{task.description:<19}"),
            BarColumn(),
            TextColumn("it {task.fields[it]}"),
            TextColumn("env steps {task.completed:,.0f}/{task.total:,.0f}"),
            TextColumn("{task.fields[info]}"),
            TextColumn("elapsed"),
            TimeElapsedColumn(),
            _EtaColumn(self),
        )

    def event(self, kind: str, data: dict[str, Any]) -> None:
        if not self.enabled:
            return
        if kind == "start":
            spi = data["steps_per_iteration"]
            self.iterations = data["iterations"]
            self.eta = Eta(data["iterations"], spi, data["iteration"])
            self.task = self.progress.add_task(
                "starting",
                total=data["iterations"] * spi,
                completed=data.get("env_steps", data["iteration"] * spi),
                it=f"{data['iteration']}/{self.iterations}",
                info="J -",
            )
        elif self.task is None or self.eta is None:  # set together by "start"
            return
        elif kind == "steps":
            self.eta.add_steps(data["n"])
            self.progress.advance(self.task, data["n"])
        elif kind == "phase":
            self.progress.update(self.task, description=data["phase"])
        elif kind == "iteration":
            self.eta.iteration_finished(data["iteration"])
            ret = data.get("eval_discounted_return", data.get("train_discounted_return"))
            which = "eval" if "eval_discounted_return" in data else "train"
            self.progress.update(
                self.task,
                completed=data["env_steps"],
                it=f"{data['iteration']}/{self.iterations}",
                info=f"J {which} {_num(ret)}",
            )
        elif kind == "done":
            self.progress.update(self.task, description="done")


def make_display(console: Console, bar: bool) -> TrainProgress | LineLog:
    """The bar on a terminal (``bar``), else one line per iteration on stderr."""
    return TrainProgress(console) if bar else LineLog()


class ExperimentProgress(_Bar):
    """``sprl reproduce``'s line: env steps, runs done / running / failed, speed and ETA.

    :meth:`update` takes the launcher's :class:`sprlcli.launch.LaunchState` at every poll.
    """

    def __init__(self, console: Console, enabled: bool) -> None:
        super().__init__(
            console,
            enabled,
            TextColumn("[bold]{task.description}"),
            BarColumn(),
            TextColumn("{task.fields[runs]}"),
            TextColumn("{task.fields[speed]}"),
            TimeElapsedColumn(),
            TextColumn("ETA {task.fields[eta]}"),
        )

    def update(self, state: LaunchState) -> None:
        if not self.enabled:
            return
        if self.task is None:
            self.task = self.progress.add_task(
                "experiment", total=state.total_steps, runs="", speed="", eta="?"
            )
        c = state.counts()
        sps = state.steps_per_second()
        remaining = state.total_steps - state.completed_steps
        eta = time.strftime("%H:%M:%S", time.gmtime(remaining / sps)) if sps > 0 else "?"
        self.progress.update(
            self.task,
            completed=state.completed_steps,
            runs=f"runs {c['done']}/{c['total']} done, {c['running']} running, "
            f"{c['failed']} failed",
            speed=f"{sps:,.0f} steps/s",
            eta=eta,
        )
