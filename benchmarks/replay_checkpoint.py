"""What a SAC checkpoint writes: the whole pickled replay buffer against its changed segments.

Run: python benchmarks/replay_checkpoint.py [--buffer-size 2000000] [--n-envs 8]
     [--steps 20000] [--obs-dim 24] [--act-dim 4] [--checkpoints 5] [--dir DIR]

Defaults are stump tracks' paper settings (``reproductions/stump_tracks.yaml``): SAC's 2M
transition buffer over 8 envs, 20,000 env steps per iteration, the walker's 24-dim float32
observation and 4-dim action. The buffer starts full of random transitions (as after the
first 100 iterations); each checkpoint first writes one iteration of new rows at ``pos`` (what
SAC's collection does), then saves the buffer both ways:

- pickle: SB3's ``save_replay_buffer`` (what every checkpoint wrote before), one file;
- store: :class:`sprl_agents.replay_store.SegmentedReplayStore`, the changed segments plus
  the manifest (its first save writes every segment, as a run's first checkpoint does).

It reports MiB written and seconds per checkpoint for each, and the bytes a 1000-iteration
run would write. Files go to ``--dir`` (default: a temporary folder on the same disk as
``/tmp``); nothing is kept.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import numpy as np
from gymnasium import spaces
from sprl_agents.replay_store import SegmentedReplayStore, buffer_arrays
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.save_util import save_to_pkl

MIB = 1 << 20


def written(folder: Path, before: set[str]) -> int:
    """Bytes of the files in ``folder`` that were not there ``before`` (the store never
    rewrites a file in place)."""
    return sum(p.stat().st_size for p in folder.glob("*.npz") if p.name not in before)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--buffer-size", type=int, default=2_000_000)
    ap.add_argument("--n-envs", type=int, default=8)
    ap.add_argument("--steps", type=int, default=20_000, help="env steps per iteration")
    ap.add_argument("--obs-dim", type=int, default=24)
    ap.add_argument("--act-dim", type=int, default=4)
    ap.add_argument("--checkpoints", type=int, default=5)
    ap.add_argument("--dir", type=Path, default=None)
    args = ap.parse_args()

    obs = spaces.Box(-1.0, 1.0, (args.obs_dim,), np.float32)
    act = spaces.Box(-1.0, 1.0, (args.act_dim,), np.float32)
    buffer = ReplayBuffer(args.buffer_size, obs, act, device="cpu", n_envs=args.n_envs)
    rng = np.random.default_rng(0)
    arrays = buffer_arrays(buffer)
    for a in arrays.values():
        a[...] = rng.standard_normal(a.shape, dtype=np.float32)
    buffer.full, buffer.pos = True, 0
    rows = args.steps // args.n_envs
    total = sum(a.nbytes for a in arrays.values())
    print(
        f"buffer: {args.buffer_size:,} transitions ({buffer.buffer_size:,} rows x "
        f"{args.n_envs} envs), {total / MIB:.0f} MiB; {rows:,} rows per iteration"
    )

    with tempfile.TemporaryDirectory(dir=args.dir) as tmp:
        root = Path(tmp)
        store = SegmentedReplayStore(root / "store")
        steps = 0
        header = ("checkpoint", "pickle MiB", "pickle s", "store MiB", "store s")
        print(" ".join(f"{h:>11}" for h in header))
        results = []
        for k in range(args.checkpoints):
            for a in arrays.values():  # one iteration of new rows at pos (wrapping)
                idx = (buffer.pos + np.arange(rows)) % buffer.buffer_size
                a[idx] = rng.standard_normal((rows, *a.shape[1:]), dtype=np.float32)
            buffer.pos = (buffer.pos + rows) % buffer.buffer_size
            steps += args.steps

            pkl = root / f"ckpt{k}.replay.pkl"
            t0 = time.perf_counter()
            save_to_pkl(pkl, buffer)
            pickle_s = time.perf_counter() - t0
            pickle_b = pkl.stat().st_size
            pkl.unlink()

            ckpt = root / f"iter_{k:05d}"
            ckpt.mkdir()
            before = {p.name for p in (root / "store").glob("*.npz")}
            t0 = time.perf_counter()
            store.save(buffer, ckpt / "agent.zip.replay.json", steps)
            store_s = time.perf_counter() - t0
            store_b = (
                written(root / "store", before) + (ckpt / "agent.zip.replay.json").stat().st_size
            )
            results.append((pickle_b, pickle_s, store_b, store_s))
            row = (k + 1, pickle_b / MIB, pickle_s, store_b / MIB, store_s)
            print(" ".join(f"{v:>11}" if isinstance(v, int) else f"{v:>11.2f}" for v in row))
        later = results[1:] or results
        mean_pickle = np.mean([r[0] for r in later])
        mean_store = np.mean([r[2] for r in later])
        iters = 1000
        print(
            f"after the first: pickle {mean_pickle / MIB:.1f} MiB / checkpoint, store "
            f"{mean_store / MIB:.1f} MiB ({mean_pickle / mean_store:.0f}x less); "
            f"a {iters}-iteration run writes {mean_pickle * iters / 1e9:.0f} GB pickled, "
            f"{(results[0][2] + mean_store * (iters - 1)) / 1e9:.1f} GB in segments"
        )
        print(f"load {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
