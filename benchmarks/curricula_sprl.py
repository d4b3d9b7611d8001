"""Update time of G-SPRL and NP-SPRL at point-mass sizes.

2-D contexts (the point-mass box), 40 episodes per update, the kernel estimator filled to its
history of 500 episodes, NP-SPRL on the 50 x 50 grid, the point-mass hyperparameters of Table 1.
Targets: mu1 (two narrow Gaussians: G-SPRL's sample-based KL, the expensive case) and a single
Gaussian (closed-form KL). J(pi_k, c) is synthetic and improves with k, so the updates run
through both phases (maximise J, then interpolate with the performance constraint active).
Prints the per-update seconds (median / max over the timed updates). WB-SPRL / CURROT have their
own benchmark, benchmarks/curricula_particles.py.

    /work/venv/bin/python benchmarks/curricula_sprl.py [--updates 25]
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
from sprl_curricula.g_sprl import GSPRL, GSPRLParams
from sprl_curricula.np_sprl import NPSPRL, NPSPRLParams

from sprlcli.api import CurriculumContext, EpisodeBatch
from sprlcli.contexts import ContextSpace, Gaussian, GaussianMixture, Uniform

SPACE = ContextSpace(low=[-4.0, 0.5], high=[4.0, 8.0], names=("gate_position", "gate_width"))
TARGETS = {
    "mu1": GaussianMixture(
        [0.5, 0.5],
        [Gaussian([-3.0, 0.5], 1e-4 * np.eye(2)), Gaussian([3.0, 0.5], 1e-4 * np.eye(2))],
    ),
    "gaussian": Gaussian([2.5, 1.0], np.diag([0.1, 0.1])),
}
G_INIT = Gaussian([0.0, 4.25], np.diag([2.0**2, 1.875**2]), SPACE.low, SPACE.high)
CURRICULA = {
    "g_sprl": (
        GSPRL,
        GSPRLParams(delta=4.0, epsilon=0.25, std_lower_bound=[0.2, 0.1875], kl_threshold=8000.0),
        lambda family: G_INIT,
    ),
    "np_sprl": (
        NPSPRL,
        NPSPRLParams(
            delta=4.0, epsilon=0.25, entropy_lower_bound=4.0, kl_threshold=1000.0, grid=50
        ),
        lambda family: Uniform(SPACE.low, SPACE.high),
    ),
}


def j_true(c: np.ndarray, k: int) -> np.ndarray:
    threshold = max(0.5, 6.0 - 0.25 * k)
    return 8.0 / (1.0 + np.exp(-(c[:, 1] - threshold) / 0.3))


def bench(name: str, target: str, updates: int, episodes: int = 40, seed: int = 0) -> dict:
    cls, params, initial = CURRICULA[name]
    ctx = CurriculumContext(
        space=SPACE,
        target=TARGETS[target],
        initial=initial,
        rng=np.random.default_rng(seed),
        gamma=0.95,
    )
    cur = cls(params, ctx)
    rng = np.random.default_rng(seed + 1)
    # Fill the estimator's history (500 episodes) as a long run would have it.
    c = SPACE.uniform(500, rng)
    v = j_true(c, 0)
    cur.observe(EpisodeBatch(c, v, v, v > 4, np.full(500, 100)))
    times, accepted = [], 0
    for k in range(updates):
        c = cur.sample(episodes)
        v = j_true(c, k) + 0.1 * rng.standard_normal(episodes)
        batch = EpisodeBatch(c, v, v, v > 4, np.full(episodes, 100))
        cur.observe(batch)
        t = time.perf_counter()
        info = cur.update(batch)
        times.append(time.perf_counter() - t)
        accepted += bool(info["accepted"])
    return {
        "curriculum": name,
        "target": target,
        "median_s": statistics.median(times),
        "mean_s": statistics.fmean(times),
        "max_s": max(times),
        "accepted": f"{accepted}/{updates}",
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--updates", type=int, default=25)
    args = ap.parse_args()
    # warm-up (imports, torch / scipy first-call costs)
    bench("g_sprl", "gaussian", 2)
    bench("np_sprl", "gaussian", 2)
    print(f"{'curriculum':10s} {'target':9s} {'median s':>9s} {'mean s':>8s} {'max s':>7s}", end="")
    print(" accepted")
    for name in CURRICULA:
        for target in TARGETS:
            r = bench(name, target, args.updates)
            print(
                f"{r['curriculum']:10s} {r['target']:9s} {r['median_s']:9.3f} {r['mean_s']:8.3f} "
                f"{r['max_s']:7.3f} {r['accepted']}"
            )


if __name__ == "__main__":
    main()
