"""Pick-and-place env: raw env steps per second and the scripted demonstration's statistics.

Run: /work/venv/bin/python benchmarks/envs_pick_and_place.py [--runs 100] [--steps 3000]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from sprl_envs.pick_and_place import (
    PaperFetchPickAndPlaceEnv,
    PickAndPlaceEnv,
    PickAndPlacePlugin,
    demonstration,
    demonstration_statistics,
    run_controller,
)


def steps_per_second(env, n_steps: int, rng: np.random.Generator, contextual: bool) -> float:
    def reset():
        if contextual:
            env.reset(options={"context": rng.uniform(0.0, 1.0, 1)})
        else:
            env.reset()

    env.reset(seed=0)
    reset()
    t0 = time.perf_counter()
    for _ in range(n_steps):
        _, _, term, trunc, _ = env.step(rng.uniform(-1, 1, 4).astype(np.float32))
        if term or trunc:
            reset()
    return n_steps / (time.perf_counter() - t0)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=100, help="randomised controller runs")
    ap.add_argument("--steps", type=int, default=3000, help="env steps per speed measurement")
    args = ap.parse_args()
    rng = np.random.default_rng(0)

    t0 = time.perf_counter()
    demo = demonstration(0)
    print(
        f"demonstration (seed 0): T = {demo.length} steps, success = {demo.success}, "
        f"recorded in {time.perf_counter() - t0:.2f} s (incl. one Fetch construction)"
    )
    t0 = time.perf_counter()
    env = PickAndPlaceEnv(demo_seed=0)
    print(f"env construction with cached demonstration: {time.perf_counter() - t0:.3f} s")

    fetch = PaperFetchPickAndPlaceEnv()
    print(
        f"base Fetch (paper ranges), random actions: "
        f"{steps_per_second(fetch, args.steps, rng, False):.0f} steps/s"
    )
    print(
        f"contextual env, random actions, reset to uniform c at episode end: "
        f"{steps_per_second(env, args.steps, rng, True):.0f} steps/s"
    )
    t0 = time.perf_counter()
    for _ in range(500):
        env.reset(options={"context": rng.uniform(0.0, 1.0, 1)})
    print(f"contextual resets: {500 / (time.perf_counter() - t0):.0f} resets/s")

    plugin = PickAndPlacePlugin(PickAndPlacePlugin.Params())
    for n in (1, 4):
        batch = plugin.make_batch(n, seed=0)
        batch.reset(np.arange(n), np.zeros((n, 1)))
        t0 = time.perf_counter()
        steps = args.steps // n
        for _ in range(steps):
            batch.step(rng.uniform(-1, 1, (n, 4)).astype(np.float32))
        rate = steps * n / (time.perf_counter() - t0)
        print(f"GymBatchEnv n_envs = {n}: {rate:.0f} env steps/s (no resets)")
        batch.close()

    t0 = time.perf_counter()
    stats = demonstration_statistics(args.runs, seed=0)
    print(
        f"demonstration statistics over {args.runs} randomised runs "
        f"({time.perf_counter() - t0:.1f} s):"
    )
    for k, v in stats.items():
        print(f"  {k}: {v:.3f}")
    lengths = [run_controller(fetch, 1000 + s).length for s in range(10)]
    print(f"recorded demo length for seeds 1000..1009: {lengths}")
    fetch.close()
    env.close()


if __name__ == "__main__":
    main()
