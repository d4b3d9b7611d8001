"""Update time of the particle curricula (WB-SPRL, CURROT) at point-mass sizes.

2-D contexts (the point-mass box), 500 particles, 40 episodes per update, the kernel estimator
holding its full history of 500 episodes. Two synthetic J(c): "binding" (only wide gates are
solved, so the performance constraint is active, the expensive case) and "free" (J high
everywhere). Prints per-update seconds (median / max over the timed updates) and the share spent
in J predictions and in optimal transport.

    /work/venv/bin/python benchmarks/curricula_particles.py [--updates 10]
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import sprl_curricula.currot as currot_mod
import sprl_curricula.wb_sprl as wb_mod

from sprlcli import ot
from sprlcli.api import CurriculumContext, EpisodeBatch
from sprlcli.contexts import ContextSpace, Gaussian, GaussianMixture, Uniform

SPACE = ContextSpace(low=[-4.0, 0.5], high=[4.0, 8.0], names=("gate_position", "gate_width"))
MU1 = GaussianMixture(
    [0.5, 0.5], [Gaussian([-3.0, 0.5], 1e-4 * np.eye(2)), Gaussian([3.0, 0.5], 1e-4 * np.eye(2))]
)
J_FUNCTIONS = {
    "binding": lambda c: 10.0 / (1.0 + np.exp(-(c[:, 1] - 2.5) / 0.4)),
    "free": lambda c: np.full(len(c), 10.0),
}


class Timer:
    """Accumulates the time spent in a wrapped function."""

    def __init__(self, fn):
        self.fn, self.seconds, self.calls = fn, 0.0, 0

    def __call__(self, *args, **kwargs):
        t = time.perf_counter()
        try:
            return self.fn(*args, **kwargs)
        finally:
            self.seconds += time.perf_counter() - t
            self.calls += 1


def batch(contexts: np.ndarray, j) -> EpisodeBatch:
    v = j(contexts)
    return EpisodeBatch(contexts, v, v, v >= 4.0, np.full(len(contexts), 100))


def bench(cls, params, j, updates: int, episodes: int, seed: int = 0) -> dict:
    ctx = CurriculumContext(
        space=SPACE,
        target=MU1,
        initial=lambda family: Uniform(SPACE.low, SPACE.high),
        rng=np.random.default_rng(seed),
        gamma=0.95,
    )
    cur = cls(params, ctx)
    cur.observe(batch(cur.sample(500), j))  # full kernel history from the start
    predict = Timer(cur.estimator.predict)
    cur.estimator.predict = predict
    mm, w2 = Timer(ot.monge_map), Timer(ot.w2)
    ot.monge_map, ot.w2 = mm, w2
    times, cpu, phases = [], [], []
    try:
        for k in range(updates + 1):
            b = batch(cur.sample(episodes), j)
            cur.observe(b)
            if k == 0:  # warm-up (imports, first allocations)
                cur.update(b)
                predict.seconds = mm.seconds = w2.seconds = 0.0
                predict.calls = 0
                continue
            t, t_cpu = time.perf_counter(), time.process_time()
            info = cur.update(b)
            times.append(time.perf_counter() - t)
            cpu.append(time.process_time() - t_cpu)
            phases.append(info.get("phase"))
    finally:
        ot.monge_map, ot.w2 = mm.fn, w2.fn
    total = sum(times)
    return {
        "median_s": statistics.median(times),
        "max_s": max(times),
        "cpu_median_s": statistics.median(cpu),
        "predict_share": predict.seconds / total,
        "predict_calls": predict.calls / updates,
        "ot_share": (mm.seconds + w2.seconds) / total,
        "phases": sorted(set(phases)),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--updates", type=int, default=10)
    ap.add_argument("--episodes", type=int, default=40)
    args = ap.parse_args()
    rows = []
    for name, cls, params in (
        ("wb_sprl", wb_mod.WBSPRL, wb_mod.WBSPRLParams()),
        ("currot", currot_mod.CURROT, currot_mod.CURROTParams()),
    ):
        for jname, j in J_FUNCTIONS.items():
            r = bench(cls, params, j, args.updates, args.episodes)
            rows.append((name, jname, r))
    print(
        f"{'curriculum':<10} {'J':<8} {'median s':>9} {'max s':>7} {'cpu s':>6} {'J pred':>7} "
        f"{'pred/upd':>8} {'OT':>6}  phases"
    )
    for name, jname, r in rows:
        print(
            f"{name:<10} {jname:<8} {r['median_s']:9.3f} {r['max_s']:7.3f} "
            f"{r['cpu_median_s']:6.3f} "
            f"{r['predict_share']:7.0%} {r['predict_calls']:8.1f} {r['ot_share']:6.0%}  "
            f"{','.join(r['phases'])}"
        )


if __name__ == "__main__":
    main()
