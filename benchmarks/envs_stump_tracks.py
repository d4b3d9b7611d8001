"""Stump tracks: env steps per second with random actions, on one core.

Run: /work/venv/bin/python benchmarks/envs_stump_tracks.py [--steps N]

Reports, per context (h, spacing): steps per CPU-second of one env (episodes reset as they
end, so the rate includes the resets that random walkers need every ~100 steps), the CPU
time of a reset (terrain generation), the same for gymnasium's BipedalWalker as the
reference, and the GymBatchEnv rate over 8 envs. CPU time (``time.process_time``) rather
than wall time keeps the numbers per core on a shared machine.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from sprl_envs.stump_tracks import BipedalWalker, StumpTracksEnv, StumpTracksPlugin

CONTEXTS = {"flat (-1, 3)": (-1.0, 3.0), "mid (1.5, 3)": (1.5, 3.0), "dense (3, 0)": (3.0, 0.0)}


def single_env_rate(env, steps: int, options: dict | None, seed: int = 0) -> tuple[float, int]:
    rng = np.random.default_rng(seed)
    actions = rng.uniform(-1.0, 1.0, size=(steps, 4)).astype(np.float32)
    env.reset(seed=seed, options=options)
    episodes = 0
    t0 = time.process_time()
    for a in actions:
        _, _, terminated, truncated, _ = env.step(a)
        if terminated or truncated:
            env.reset(options=options)
            episodes += 1
    return steps / (time.process_time() - t0), episodes


def reset_ms(env, options: dict, n: int = 50) -> float:
    env.reset(seed=0, options=options)
    t0 = time.process_time()
    for _ in range(n):
        env.reset(options=options)
    return 1e3 * (time.process_time() - t0) / n


def batch_rate(n_envs: int, steps: int, seed: int = 0) -> float:
    plugin = StumpTracksPlugin()
    batch = plugin.make_batch(n_envs, seed)
    rng = np.random.default_rng(seed)
    contexts = plugin.targets()["uniform"].sample(n_envs, rng)
    batch.reset(np.arange(n_envs), contexts)
    t0 = time.process_time()
    for _ in range(steps // n_envs):
        _, _, term, trunc, _ = batch.step(rng.uniform(-1, 1, size=(n_envs, 4)).astype(np.float32))
        done = np.flatnonzero(term | trunc)
        if done.size:
            batch.reset(done, plugin.targets()["uniform"].sample(done.size, rng))
    rate = (steps // n_envs) * n_envs / (time.process_time() - t0)
    batch.close()
    return rate


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=20_000)
    args = parser.parse_args()

    rate, eps = single_env_rate(BipedalWalker(), args.steps, None)
    print(f"gymnasium BipedalWalker        {rate:8.0f} steps/cpu-s  ({eps} episodes)")
    for name, c in CONTEXTS.items():
        env = StumpTracksEnv()
        options = {"context": c}
        rate, eps = single_env_rate(env, args.steps, options)
        ms = reset_ms(env, options)
        print(
            f"stump tracks {name:15s}   {rate:8.0f} steps/cpu-s  ({eps} episodes, "
            f"{len(env.stump_x)} stumps, reset {ms:.2f} cpu-ms)"
        )
    print(f"GymBatchEnv, 8 envs, uniform c {batch_rate(8, args.steps):8.0f} env steps/cpu-s")


if __name__ == "__main__":
    main()
