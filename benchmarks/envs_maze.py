"""Raw env steps per second of the MuJoCo maze (no agent): single env and batched forms.

Run: /work/venv/bin/python benchmarks/envs_maze.py [--steps N] [--n-envs K]

Each env step is 10 MuJoCo steps of 0.01 s. Goals are placed out of reach so no episode ends
early; the time-limited forms still reset every 200 steps. Best of three repeats is reported
(the machine is shared, and the minimum is the least disturbed measurement), both per second
of wall-clock time and per second of this process's CPU time (all threads together), which a
loaded machine disturbs less.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

import mujoco
import numpy as np
from mujoco import rollout
from sprl_envs.maze import MazeBatchEnv, action_to_ctrl, frame_skip, load_model, make_env

from sprlcli.api import GymBatchEnv

FAR = np.array([6.0, 6.0])  # inside the inner block: never reached


class Timer:
    """Wall-clock and process CPU time of a block."""

    def __enter__(self) -> Timer:
        self.wall, self.cpu = time.perf_counter(), time.process_time()
        return self

    def __exit__(self, *exc) -> None:
        self.wall = time.perf_counter() - self.wall
        self.cpu = time.process_time() - self.cpu

    def rates(self, n: int) -> tuple[float, float]:
        return n / self.wall, n / self.cpu


def bench_single(model, steps: int, rng) -> tuple[float, float]:
    env = make_env(model)
    actions = rng.uniform(-1, 1, size=(steps, 2)).astype(np.float32)
    env.reset(seed=0, options={"context": FAR})
    with Timer() as t:
        for a in actions:
            _, _, term, trunc, _ = env.step(a)
            if term or trunc:
                env.reset(options={"context": FAR})
    return t.rates(steps)


def bench_batch(batch, steps: int, rng) -> tuple[float, float]:
    n = batch.num_envs
    actions = rng.uniform(-1, 1, size=(steps // n, n, 2)).astype(np.float32)
    batch.reset(np.arange(n), np.tile(FAR, (n, 1)))
    with Timer() as t:
        for a in actions:
            _, _, term, trunc, _ = batch.step(a)
            done = np.flatnonzero(term | trunc)
            if done.size:
                batch.reset(done, np.tile(FAR, (done.size, 1)))
    return t.rates(len(actions) * n)


def bench_rollout(model, n: int, steps: int, rng, nthread: int) -> tuple[float, float]:
    """mujoco.rollout over n states per env step (the alternative batched form, for reference)."""
    fs = frame_skip(model)
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    data = mujoco.MjData(model)
    state = np.zeros((n, mujoco.mj_stateSize(model, spec)))
    for i in range(n):
        mujoco.mj_getState(model, data, state[i], spec)
    datas = [mujoco.MjData(model) for _ in range(nthread)]
    v_max = model.actuator_ctrlrange[:, 1]
    actions = rng.uniform(-1, 1, size=(steps // n, n, 2))
    with Timer() as t:
        for a in actions:
            ctrl = np.repeat(action_to_ctrl(a, v_max)[:, None], fs, axis=1)
            out, _ = rollout.rollout(model, datas, state, ctrl, nstep=fs)
            state = out[:, -1]
    return t.rates(len(actions) * n)


def best(fn: Callable[[], tuple[float, float]], repeats: int = 3) -> tuple[float, float]:
    runs = [fn() for _ in range(repeats)]
    return max(r[0] for r in runs), max(r[1] for r in runs)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=20000, help="env steps per measurement")
    ap.add_argument("--n-envs", type=int, default=16, help="slots of the batched forms")
    args = ap.parse_args()
    model = load_model()
    rng = np.random.default_rng(0)
    n, steps = args.n_envs, args.steps
    rows = [
        ("MazeEnv + TimeLimit, single", best(lambda: bench_single(model, steps, rng))),
        (
            f"GymBatchEnv, {n} envs",
            best(
                lambda: bench_batch(GymBatchEnv([make_env(model) for _ in range(n)], 0), steps, rng)
            ),
        ),
        (
            f"MazeBatchEnv, {n} envs",
            best(lambda: bench_batch(MazeBatchEnv(n, 0, model), steps, rng)),
        ),
        (
            f"mujoco.rollout, {n} states, 1 thread (physics only)",
            best(lambda: bench_rollout(model, n, steps, rng, 1)),
        ),
        (
            f"mujoco.rollout, {n} states, 2 threads (physics only)",
            best(lambda: bench_rollout(model, n, steps, rng, 2)),
        ),
    ]
    print(f"maze raw env steps per second ({steps} steps, best of 3)")
    print(f"  {'form':<52s} {'per wall s':>10s} {'per CPU s':>10s}")
    for name, (wall, cpu) in rows:
        print(f"  {name:<52s} {wall:>10,.0f} {cpu:>10,.0f}")


if __name__ == "__main__":
    main()
