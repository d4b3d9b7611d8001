"""Execute an experiment's runs: a local process pool or Ray tasks, one run per worker.

Both launchers call the same :func:`run_one` with a plain-dict task (run id, run directory,
resolved config), so a run is the same wherever it executes:

* a complete run directory (``COMPLETE``) is skipped;
* one with a checkpoint is resumed (``train(resume=True)``);
* one without a checkpoint (killed before its first iteration) is started again;
* the run's stdout / stderr go to ``RUN/log.txt``: its budget, one line per finished
  iteration (:class:`sprlcli.progress.LineLog`) and, on failure, the traceback; a failure is
  returned as a ``failed`` result, so one failure never stops the others;
* the worker holds the run directory's lock while it writes it, and records a resume in
  ``meta.json`` as ``sprl train --resume`` does.

The local launcher keeps ``--jobs`` worker processes ('spawn') of its own rather than a
``concurrent.futures`` pool, because it must know which run each worker holds:

* a worker that dies (out of memory, SIGKILL) fails only the run it held, with a line in that
  run's log; a fresh worker takes the next queued run, and never-started runs stay queued;
* Ctrl-C or SIGTERM (to the launcher; the workers ignore both, so a terminal's Ctrl-C or a
  scheduler's SIGTERM to the process group reaches only the launcher's decision): queued runs
  are cancelled and running ones stop after their next iteration, which they checkpoint first.
  A second one kills the workers at once.
  Either way the launcher raises :class:`LaunchInterrupted`; every run keeps its last
  checkpoint, so the same command later finishes only what is missing.

Thread counts: every worker runs with OMP / MKL / OpenBLAS / torch threads = 1 (set in the
environment the workers inherit, before they import numpy or torch), so ``--jobs N`` uses N
cores.

Progress: the launcher polls each run directory about once a second
(:meth:`RunDir.iterations_done`: the iteration of its newest whole checkpoint) rather than
receiving events from the workers. Polling
works unchanged for the process pool and for Ray tasks on a shared filesystem, costs one
small file read per running run, and needs no queue that could block a worker; its
resolution is one iteration (one checkpoint), which is what ETA needs.
"""

from __future__ import annotations

import contextlib
import os
import signal
import sys
import threading
import time
import traceback
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from sprlcli.threads import THREAD_VARS, single_threaded_process

LOG_NAME = "log.txt"
POLL_S = 1.0
DONE = ("complete", "skipped")


@dataclass
class Task:
    """What a worker needs to run (and resume) one run."""

    run_id: str
    path: str
    config: dict[str, Any]
    total_steps: int
    argv: list[str] = field(default_factory=list)  # the launcher's command, for meta.json

    def as_dict(self) -> dict[str, Any]:
        return {"run_id": self.run_id, "path": self.path, "config": self.config, "argv": self.argv}


class LaunchInterrupted(KeyboardInterrupt):
    """Ctrl-C stopped a launch; ``at_once``: a second Ctrl-C killed the running runs."""

    def __init__(self, at_once: bool) -> None:
        super().__init__()
        self.at_once = at_once


@dataclass
class Result:
    run_id: str
    status: str  # complete | skipped | failed | interrupted (stopped at a checkpoint) | cancelled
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


def run_one(task: dict[str, Any], stop: Callable[[], bool] | None = None) -> dict[str, Any]:
    """Run (or resume, or skip) one run; never raises for a failure of the run itself.

    ``stop()`` True before the run starts cancels it (nothing is touched); during the run it
    stops the run at its next iteration, checkpointed (status 'interrupted').
    """
    single_threaded_process()
    from sprlcli import config as cfgmod
    from sprlcli.errors import ConfigError, Interrupted
    from sprlcli.progress import LineLog, budget_line
    from sprlcli.runs import RunDir, RunState
    from sprlcli.training import Session, train

    path = Path(task["path"])
    log = path / LOG_NAME
    start = time.perf_counter()
    run = RunDir(path)
    if run.is_complete:
        return Result(task["run_id"], "skipped", str(path), str(log)).as_dict()
    if stop is not None and stop():
        return Result(task["run_id"], "cancelled", str(path), str(log)).as_dict()
    argv = task.get("argv") or ["sprl", "reproduce", task["run_id"]]
    resumed = False
    status = "complete"
    try:
        cfg = cfgmod.RunConfig.model_validate(task["config"])
        path.mkdir(parents=True, exist_ok=True)
        run.lock()
        resumed = run.state() is RunState.RESUME
        if not resumed and run.latest_pointer.exists():
            # A LATEST that names nothing usable: as `sprl train --resume`, never silently
            # retrain from 0 over a run's history.
            raise ConfigError(
                f"{run.notes[-1] if run.notes else 'checkpoints/LATEST is broken.'} Nothing "
                f"was changed. To train the run again from scratch, delete {path}."
            )
        if not resumed:
            # Nothing worth keeping: start from scratch (this also clears an old log).
            run.reset(cfg, argv)
        with _redirect_to(log):
            print(
                f"[{time.strftime('%Y-%m-%dT%H:%M:%S')}] {'resume' if resumed else 'start'} "
                f"{task['run_id']} (pid {os.getpid()})",
                flush=True,
            )
            for note in run.notes:
                print(f"note: {note}", flush=True)
            try:
                session = Session.build(cfg)
                if resumed:
                    session.restore(run)
                    run.remove_temporaries()
                    run.record_resume(argv, session.iteration, device=cfg.train.device)
                print(budget_line(cfg, session.iteration), flush=True)
                # One line per finished iteration, so `tail -f log.txt` follows a slow run.
                train(cfg, run, session=session, on_event=LineLog().event, stop=stop)
            except Interrupted as exc:
                print(f"[{time.strftime('%Y-%m-%dT%H:%M:%S')}] {exc.message}", flush=True)
                status = "interrupted"
            except Exception:
                traceback.print_exc()
                raise
            else:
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
    finally:
        run.unlock()
    return Result(
        task["run_id"], status, str(path), str(log), time.perf_counter() - start, resumed
    ).as_dict()


def _watch_parent() -> None:
    """Exit when the launcher dies, instead of training on as an orphan."""
    parent = os.getppid()

    def watch() -> None:
        while True:
            time.sleep(1.0)
            if os.getppid() != parent:
                os._exit(1)

    threading.Thread(target=watch, daemon=True).start()


STOP = "stop"  # what the launcher sends a busy worker on Ctrl-C


def _ignore_signal(signum: int, frame: object) -> None:
    """A worker's SIGINT / SIGTERM handler: the launcher decides what a signal means."""


def _worker_main(conn: Any, run: Callable[..., dict[str, Any]]) -> None:
    """A local worker: run the tasks the launcher sends until it sends None (or goes away).

    The stop request travels on the task pipe (no shared semaphore that an interrupted
    launcher would leave behind): ``stop()`` reads it between iterations of the run.
    """
    # Ctrl-C and SIGTERM are the launcher's to handle (a terminal or a scheduler signals the
    # whole process group): it asks its workers to stop, or kills them. A no-op handler, not
    # SIG_IGN: an ignored signal stays ignored across exec, so every program a run starts
    # (wandb's service, a plugin's simulator) could no longer be terminated.
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, _ignore_signal)
    _watch_parent()
    stopped = False

    def stop() -> bool:
        nonlocal stopped
        while not stopped and conn.poll():
            stopped = conn.recv() == STOP
        return stopped

    while True:
        try:
            task = conn.recv()
        except (EOFError, OSError):
            return
        if task is None:
            return
        if task == STOP:  # arrived after the task had finished: nothing to stop
            continue
        stopped = False
        conn.send(run(task, stop))


# --------------------------------------------------------------------------- progress state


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
    stopping: bool = False  # Ctrl-C: no new runs start, running ones stop at a checkpoint

    @property
    def total_steps(self) -> int:
        return sum(t.total_steps for t in self.tasks)

    @property
    def completed_steps(self) -> int:
        return sum(self.steps_done.values())

    def counts(self) -> dict[str, int]:
        done = sum(r.status in DONE for r in self.results.values())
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
        from sprlcli.runs import RunDir

        for t in self.tasks:
            if t.run_id in self.results and self.results[t.run_id].status in DONE:
                self.steps_done[t.run_id] = t.total_steps
            else:
                it = RunDir(Path(t.path)).iterations_done()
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


@contextlib.contextmanager
def _handlers_restored(*signals: int) -> Iterator[bool]:
    """The handlers of ``signals`` as they were before the block, whatever it installs (or a
    library it calls, as ``ray.init`` does for SIGTERM). Yields whether they can be set at
    all: only the main thread may."""
    if threading.current_thread() is not threading.main_thread():
        yield False
        return
    before = {sig: signal.getsignal(sig) for sig in signals}
    try:
        yield True
    finally:
        for sig, handler in before.items():
            # None: a handler installed from C, which Python cannot reinstall.
            signal.signal(sig, signal.SIG_DFL if handler is None else handler)


@contextlib.contextmanager
def _interrupts_ignored() -> Iterator[None]:
    """SIGINT and SIGTERM ignored meanwhile (main thread only; elsewhere signals cannot be
    set)."""
    with _handlers_restored(signal.SIGINT, signal.SIGTERM) as settable:
        if settable:  # inside the block: a signal landing between the two is restored too
            for sig in (signal.SIGINT, signal.SIGTERM):
                signal.signal(sig, signal.SIG_IGN)
        yield


@dataclass
class _Worker:
    process: Any
    conn: Any
    task: Task | None = None


class _LocalPool:
    """``jobs`` spawn workers of :func:`_worker_main`; each holds at most one task."""

    def __init__(self, jobs: int, run: Callable[..., dict[str, Any]]) -> None:
        import multiprocessing as mp

        self.ctx = mp.get_context("spawn")
        self.jobs = max(1, jobs)
        self.run = run
        self.workers: list[_Worker] = []

    def busy(self) -> list[_Worker]:
        return [w for w in self.workers if w.task is not None]

    def _start_worker(self) -> _Worker:
        parent, child = self.ctx.Pipe()
        proc = self.ctx.Process(target=_worker_main, args=(child, self.run), daemon=True)
        # The child inherits SIGINT and SIGTERM ignored from its first instruction, so a
        # terminal Ctrl-C during its start-up cannot print a traceback from it (a Ctrl-C in
        # those milliseconds is lost; the next one counts).
        with _worker_environment(), _interrupts_ignored():
            proc.start()
        child.close()
        worker = _Worker(proc, parent)
        self.workers.append(worker)
        return worker

    def fill(self, queue: list[Task]) -> None:
        """Hand queued tasks to idle workers, starting workers up to ``jobs``."""
        while queue:
            for dead in [w for w in self.workers if w.task is None and not w.process.is_alive()]:
                dead.conn.close()  # died while idle: it held no run, so none failed
                self.workers.remove(dead)
            idle = [w for w in self.workers if w.task is None]
            if not idle and len(self.workers) >= self.jobs:
                return
            worker = idle[0] if idle else self._start_worker()
            try:
                worker.conn.send(queue[0].as_dict())
            except OSError:  # died just now, before it got the task: the task stays queued
                worker.conn.close()
                worker.process.kill()
                self.workers.remove(worker)
                continue
            worker.task = queue.pop(0)

    def collect(self, timeout: float) -> list[Result]:
        """Results of the tasks that finished within ``timeout`` seconds (crashes included)."""
        from multiprocessing.connection import wait

        busy = self.busy()
        if not busy:
            time.sleep(min(timeout, 0.05))
            return []
        wait([w.conn for w in busy] + [w.process.sentinel for w in busy], timeout)
        results = []
        for w in busy:
            if w.task is None:  # busy() holds only workers with a task
                continue
            res = None
            if w.conn.poll():
                try:
                    res = Result(**w.conn.recv())
                except (EOFError, OSError):
                    res = None
            if res is not None:
                w.task = None
                results.append(res)
            elif not w.process.is_alive():
                results.append(_worker_died(w.task, w.process.exitcode))
                w.conn.close()
                self.workers.remove(w)  # a fresh worker takes the next queued run
        return results

    def stop(self) -> None:
        """Ask every busy worker to stop its run after the next (checkpointed) iteration."""
        for w in self.busy():
            with contextlib.suppress(OSError):
                w.conn.send(STOP)

    def close(self) -> None:
        for w in self.workers:
            with contextlib.suppress(OSError):
                w.conn.send(None)
        for w in self.workers:
            w.process.join(timeout=10)
            if w.process.is_alive():
                w.process.kill()  # workers ignore SIGTERM
                w.process.join()

    def kill(self) -> None:
        """Kill every worker now (a second Ctrl-C); each run keeps its last checkpoint, which
        is written atomically. SIGKILL, since workers ignore SIGTERM."""
        for w in self.workers:
            if w.process.is_alive():
                w.process.kill()
        for w in self.workers:
            w.process.join()
        self.workers.clear()


def _worker_died(task: Task, exitcode: int | None) -> Result:
    """A failed result for the run whose worker died, with a line in the run's own log."""
    if exitcode is not None and exitcode < 0:
        try:
            how = f"was killed by {signal.Signals(-exitcode).name}"
        except ValueError:
            how = f"was killed by signal {-exitcode}"
    else:
        how = f"exited with code {exitcode}"
    hint = " (SIGKILL: often the out-of-memory killer)" if exitcode == -signal.SIGKILL else ""
    why = f"the worker process running it {how}{hint}"
    log = Path(task.path) / LOG_NAME
    with contextlib.suppress(OSError):
        if log.parent.is_dir():
            with log.open("a") as fh:
                fh.write(f"[{time.strftime('%Y-%m-%dT%H:%M:%S')}] {why}; the run failed.\n")
    return _crashed(task, why)


def launch_local(
    tasks: list[Task],
    jobs: int,
    on_update: Reporter | None = None,
    on_stopping: Reporter | None = None,
    run: Callable[..., dict[str, Any]] = run_one,
) -> dict[str, Result]:
    """Run ``tasks`` on ``jobs`` local worker processes; the results by run id.

    Ctrl-C raises :class:`LaunchInterrupted` (after ``on_stopping(state)`` and the running
    runs' last checkpoint; a second Ctrl-C at once); see the module docstring. ``run`` is what
    a worker calls per task (:func:`run_one`; tests pass a module-level stand-in).
    """
    state = _initial_state(tasks)
    if not tasks:
        return state.results
    queue = list(tasks)
    pool = _LocalPool(jobs, run)

    def drive() -> None:
        while queue or pool.busy():
            if not state.stopping:
                pool.fill(queue)
            for res in pool.collect(POLL_S):
                state.results[res.run_id] = res
            state.running = {w.task.run_id for w in pool.busy() if w.task is not None}
            state.poll()
            if on_update:
                on_update(state)

    try:
        try:
            drive()
        except KeyboardInterrupt:
            state.stopping = True
            pool.stop()
            queue.clear()  # never started: neither run nor reported failed
            # The interrupt may land between fill() and the refresh in drive(): count the
            # runs that workers hold now, or a just-started run reads as queued.
            state.running = {w.task.run_id for w in pool.busy() if w.task is not None}
            if on_stopping:
                on_stopping(state)
            drive()
            raise LaunchInterrupted(at_once=False) from None
    except LaunchInterrupted:
        pool.close()
        raise
    except KeyboardInterrupt:
        with _interrupts_ignored():
            pool.kill()
        raise LaunchInterrupted(at_once=True) from None
    except BaseException:
        with _interrupts_ignored():
            pool.kill()
        raise
    pool.close()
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
        # ray.init replaces SIGTERM's handler with sys.exit, which would skip the
        # cancellation below, the "interrupted" line and exit 130.
        with _handlers_restored(signal.SIGTERM):
            if address:
                ray.init(address=address, **kwargs)
            else:
                ray.init(num_cpus=max(1, jobs), **kwargs)
    try:
        pending: list[Any] = []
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
    except KeyboardInterrupt:
        # Ray tasks cannot share the local stop flag: cancel them all; each run keeps its last
        # checkpoint and resumes from it on the next launch.
        with _interrupts_ignored():
            for ref in pending:
                with contextlib.suppress(Exception):
                    ray.cancel(ref, force=True)
        raise LaunchInterrupted(at_once=True) from None
    finally:
        if started_here:
            with _interrupts_ignored():
                ray.shutdown()
    return state.results


def _crashed(t: Task, why: str) -> Result:
    return Result(t.run_id, "failed", t.path, str(Path(t.path) / LOG_NAME), error=why)
