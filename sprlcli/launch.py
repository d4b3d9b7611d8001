"""Execute an experiment's runs: a local process pool or Ray tasks, one run per worker.

Both launchers call the same :func:`run_one` with a plain-dict task (run id, run directory,
resolved config), so a run is the same wherever it executes:

* a complete run directory (``COMPLETE``) is skipped;
* one with a checkpoint is resumed (``train(resume=True)``);
* one without a checkpoint (killed before its first iteration) is started again;
* the run's stdout / stderr go to ``RUN/log.txt``: its budget, one line per finished
  iteration (:class:`sprlcli.progress.LineLog`) and, on failure, the traceback; a failure is
  returned as a ``failed`` result, so one failure never stops the others.

Thread counts: every worker runs with OMP / MKL / OpenBLAS / torch threads = 1 (set in the
environment the workers inherit, before they import numpy or torch), so ``--jobs N`` uses N
cores.

Progress: the launcher polls each run directory about once a second (``checkpoints/LATEST``
names the last finished iteration) rather than receiving events from the workers. Polling
works unchanged for the process pool and for Ray tasks on a shared filesystem, costs one
small file read per running run, and needs no queue that could block a worker; its
resolution is one iteration (one checkpoint), which is what ETA needs.
"""

from __future__ import annotations

import contextlib
import os
import sys
import threading
import time
import traceback
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

THREAD_VARS = (
    "OMP_NUM_THREADS",
    "MKL_NUM_THREADS",
    "OPENBLAS_NUM_THREADS",
    "NUMEXPR_NUM_THREADS",
    "VECLIB_MAXIMUM_THREADS",
)
LOG_NAME = "log.txt"
POLL_S = 1.0


@dataclass
class Task:
    """What a worker needs to run (and resume) one run."""

    run_id: str
    path: str
    config: dict[str, Any]
    total_steps: int

    def as_dict(self) -> dict[str, Any]:
        return {"run_id": self.run_id, "path": self.path, "config": self.config}


@dataclass
class Result:
    run_id: str
    status: str  # complete | skipped | failed
    path: str
    log: str
    seconds: float = 0.0
    resumed: bool = False
    error: str = ""

    def as_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


# --------------------------------------------------------------------------- the worker


@contextlib.contextmanager
def _redirect_to(log_path: Path) -> Iterator[None]:
    """Send this process's stdout / stderr (Python and C level) to ``log_path``."""
    log_path.parent.mkdir(parents=True, exist_ok=True)
    fh = open(log_path, "a", buffering=1)  # noqa: SIM115
    sys.stdout.flush()
    sys.stderr.flush()
    saved = [os.dup(1), os.dup(2)]
    old_out, old_err = sys.stdout, sys.stderr
    os.dup2(fh.fileno(), 1)
    os.dup2(fh.fileno(), 2)
    sys.stdout = sys.stderr = fh
    try:
        yield
    finally:
        fh.flush()
        sys.stdout, sys.stderr = old_out, old_err
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        for fd in saved:
            os.close(fd)
        fh.close()


def _single_threaded() -> None:
    for var in THREAD_VARS:
        os.environ[var] = "1"
    import torch

    torch.set_num_threads(1)
    interop = getattr(torch, "set_interop_threads", None)  # absent from some builds
    if interop is not None:
        with contextlib.suppress(RuntimeError):  # only settable before any parallel work
            interop(1)


def run_one(task: dict[str, Any]) -> dict[str, Any]:
    """Run (or resume, or skip) one run; never raises for a failure of the run itself."""
    _single_threaded()
    from sprlcli import config as cfgmod
    from sprlcli.progress import LineLog, budget_line
    from sprlcli.runs import RunDir
    from sprlcli.training import train

    path = Path(task["path"])
    log = path / LOG_NAME
    start = time.perf_counter()
    run = RunDir(path)
    if run.is_complete:
        return Result(task["run_id"], "skipped", str(path), str(log)).as_dict()
    resumed = False
    try:
        cfg = cfgmod.RunConfig.model_validate(task["config"])
        resumed = run.config_path.exists() and run.latest_checkpoint() is not None
        if not resumed:
            # Nothing worth keeping: start from scratch (this also clears an old log).
            run = RunDir.recreate(path, cfg, ["sprl", "reproduce", task["run_id"]])
        with _redirect_to(log):
            print(
                f"[{time.strftime('%Y-%m-%dT%H:%M:%S')}] {'resume' if resumed else 'start'} "
                f"{task['run_id']} (pid {os.getpid()})",
                flush=True,
            )
            print(budget_line(cfg, iterations_done(path) if resumed else 0), flush=True)
            try:
                # One line per finished iteration, so `tail -f log.txt` follows a slow run.
                train(cfg, run, resume=resumed, on_event=LineLog().event)
            except Exception:
                traceback.print_exc()
                raise
            print(f"[{time.strftime('%Y-%m-%dT%H:%M:%S')}] complete", flush=True)
    except Exception as exc:
        return Result(
            task["run_id"],
            "failed",
            str(path),
            str(log),
            seconds=time.perf_counter() - start,
            resumed=resumed,
            error=f"{type(exc).__name__}: {exc}",
        ).as_dict()
    return Result(
        task["run_id"], "complete", str(path), str(log), time.perf_counter() - start, resumed
    ).as_dict()


def _watch_parent() -> None:
    """Pool initializer: exit when the launcher dies, instead of training on as an orphan."""
    parent = os.getppid()

    def watch() -> None:
        while True:
            time.sleep(1.0)
            if os.getppid() != parent:
                os._exit(1)

    threading.Thread(target=watch, daemon=True).start()


# --------------------------------------------------------------------------- progress state


def iterations_done(path: Path) -> int:
    """Finished iterations of a run, from its checkpoint pointer (0 when none)."""
    try:
        name = (path / "checkpoints" / "LATEST").read_text().strip()
        return int(name.rsplit("_", 1)[-1])
    except (OSError, ValueError):
        return 0


@dataclass
class LaunchState:
    """What the progress view shows; updated by the launcher's polling loop."""

    tasks: list[Task]
    steps_per_iteration: dict[str, int]
    started: float = field(default_factory=time.time)
    results: dict[str, Result] = field(default_factory=dict)
    running: set[str] = field(default_factory=set)
    steps_done: dict[str, int] = field(default_factory=dict)
    steps_at_start: dict[str, int] = field(default_factory=dict)

    @property
    def total_steps(self) -> int:
        return sum(t.total_steps for t in self.tasks)

    @property
    def completed_steps(self) -> int:
        return sum(self.steps_done.values())

    def counts(self) -> dict[str, int]:
        done = sum(r.status in ("complete", "skipped") for r in self.results.values())
        failed = sum(r.status == "failed" for r in self.results.values())
        return {
            "total": len(self.tasks),
            "done": done,
            "failed": failed,
            "running": len(self.running),
            "pending": len(self.tasks) - done - failed - len(self.running),
        }

    def steps_per_second(self) -> float:
        new = sum(
            self.steps_done.get(t.run_id, 0) - self.steps_at_start.get(t.run_id, 0)
            for t in self.tasks
        )
        elapsed = time.time() - self.started
        return new / elapsed if elapsed > 0 else 0.0

    def poll(self) -> None:
        for t in self.tasks:
            if t.run_id in self.results and self.results[t.run_id].status != "failed":
                self.steps_done[t.run_id] = t.total_steps
            else:
                it = iterations_done(Path(t.path))
                self.steps_done[t.run_id] = min(
                    t.total_steps, it * self.steps_per_iteration[t.run_id]
                )

    def mark_running(self, run_id: str, path: Path) -> None:
        """A run counts as running once its worker wrote to its log after the launch."""
        log = path / LOG_NAME
        try:
            if log.stat().st_mtime >= self.started - 1:
                self.running.add(run_id)
        except OSError:
            pass


Reporter = Callable[[LaunchState], None]


def _initial_state(tasks: list[Task]) -> LaunchState:
    spi = {t.run_id: int(t.config["train"]["steps_per_iteration"]) for t in tasks}
    state = LaunchState(tasks, spi)
    state.poll()
    state.steps_at_start = dict(state.steps_done)
    return state


@contextlib.contextmanager
def _worker_environment() -> Iterator[None]:
    """Workers inherit single-threaded BLAS / OpenMP settings (restored afterwards)."""
    saved = {v: os.environ.get(v) for v in THREAD_VARS}
    for v in THREAD_VARS:
        os.environ[v] = "1"
    try:
        yield
    finally:
        for v, old in saved.items():
            if old is None:
                os.environ.pop(v, None)
            else:
                os.environ[v] = old


# --------------------------------------------------------------------------- launchers


def launch_local(
    tasks: list[Task], jobs: int, on_update: Reporter | None = None
) -> dict[str, Result]:
    """Run ``tasks`` in a 'spawn' process pool of ``jobs`` workers."""
    import multiprocessing as mp
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
    from concurrent.futures.process import BrokenProcessPool

    state = _initial_state(tasks)
    if not tasks:
        return state.results
    ctx = mp.get_context("spawn")
    with _worker_environment():
        pool = ProcessPoolExecutor(
            max_workers=max(1, jobs), mp_context=ctx, initializer=_watch_parent
        )
    try:
        futures = {pool.submit(run_one, t.as_dict()): t for t in tasks}
        pending = set(futures)
        while pending:
            done, pending = wait(pending, timeout=POLL_S, return_when=FIRST_COMPLETED)
            for fut in done:
                t = futures[fut]
                try:
                    res = Result(**fut.result())
                except BrokenProcessPool as exc:
                    res = _crashed(t, f"the worker process died ({exc})")
                except Exception as exc:  # pickling or pool failures
                    res = _crashed(t, f"{type(exc).__name__}: {exc}")
                state.results[t.run_id] = res
                state.running.discard(t.run_id)
            for fut in pending:
                if fut.running():
                    state.mark_running(futures[fut].run_id, Path(futures[fut].path))
            state.poll()
            if on_update:
                on_update(state)
    except BaseException:
        pool.shutdown(wait=False, cancel_futures=True)
        raise
    pool.shutdown(wait=True)
    return state.results


def launch_ray(
    tasks: list[Task],
    jobs: int,
    address: str | None = None,
    on_update: Reporter | None = None,
) -> dict[str, Result]:
    """Run ``tasks`` as Ray tasks (one CPU each) on a local instance or at ``address``.

    On a cluster, the experiment folder must be on a filesystem every node mounts at the
    same path (the runs write into it; progress and the report read it).
    """
    try:
        import ray
    except ImportError:
        from sprlcli.errors import ConfigError

        raise ConfigError(
            "--launcher ray needs Ray: pip install 'sprl[ray]' (or `pip install ray`)."
        ) from None
    state = _initial_state(tasks)
    if not tasks:
        return state.results
    env_vars = {v: "1" for v in THREAD_VARS}
    started_here = not ray.is_initialized()
    if started_here:
        kwargs: dict[str, Any] = {
            "runtime_env": {"env_vars": env_vars},
            "log_to_driver": False,
            "include_dashboard": False,
            "configure_logging": False,
        }
        if address:
            ray.init(address=address, **kwargs)
        else:
            ray.init(num_cpus=max(1, jobs), **kwargs)
    try:
        remote = ray.remote(num_cpus=1, max_retries=0)(run_one)
        refs = {remote.remote(t.as_dict()): t for t in tasks}
        pending = list(refs)
        while pending:
            done, pending = ray.wait(pending, num_returns=1, timeout=POLL_S)
            for ref in done:
                t = refs[ref]
                try:
                    res = Result(**ray.get(ref))
                except Exception as exc:  # worker crash, lost node
                    res = _crashed(t, f"{type(exc).__name__}: {exc}")
                state.results[t.run_id] = res
                state.running.discard(t.run_id)
            for ref in pending:
                state.mark_running(refs[ref].run_id, Path(refs[ref].path))
            state.poll()
            if on_update:
                on_update(state)
    finally:
        if started_here:
            ray.shutdown()
    return state.results


def _crashed(t: Task, why: str) -> Result:
    return Result(t.run_id, "failed", t.path, str(Path(t.path) / LOG_NAME), error=why)
