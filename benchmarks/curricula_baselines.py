"""Update cost of the baseline curricula at point-mass sizes.

2-D contexts, 40 episodes per iteration (4096 env steps / ~100 steps per episode), the
paper's point-mass hyperparameters (Tables 2 and 3). For the transition-based methods the
4096 transitions of one iteration go through ``observe_transitions`` (8 env slots) with an
MLP critic / policy of the paper's size (3 x 128 tanh) standing in for the agent. VDS's
ensemble training is compared with one PPO iteration of 4096 env steps measured through
``sprl train`` on point-mass (``--no-ppo`` skips that and assumes 6 s).

    /work/venv/bin/python benchmarks/curricula_baselines.py [--iterations 30] [--no-ppo]
"""

from __future__ import annotations

import argparse
import csv
import json
import subprocess
import sys
import tempfile
import time

import numpy as np
import torch
from sprl_curricula.acl import ACL
from sprl_curricula.alp_gmm import ALPGMM
from sprl_curricula.goal_gan import GoalGAN
from sprl_curricula.plr import PLR
from sprl_curricula.vds import VDS, train_q_ensemble

from sprlcli.api import CurriculumContext, EpisodeBatch
from sprlcli.contexts import ContextSpace, Uniform

SPACE = ContextSpace(low=np.array([-4.0, 0.5]), high=np.array([4.0, 8.0]), names=("pos", "width"))
EPISODES, STEPS, N_ENV, HORIZON, OBS_DIM, ACT_DIM = 40, 4096, 8, 100, 6, 2


def mlp(out: int) -> torch.nn.Module:
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(0)
        return torch.nn.Sequential(
            torch.nn.Linear(OBS_DIM, 128), torch.nn.Tanh(),
            torch.nn.Linear(128, 128), torch.nn.Tanh(),
            torch.nn.Linear(128, 128), torch.nn.Tanh(),
            torch.nn.Linear(128, out),
        )  # fmt: skip


CRITIC, ACTOR = mlp(1), mlp(ACT_DIM)


def value_fn(obs):
    with torch.no_grad():
        return CRITIC(torch.as_tensor(obs, dtype=torch.float32)).numpy()[:, 0]


def policy_fn(obs):
    with torch.no_grad():
        return ACTOR(torch.as_tensor(obs, dtype=torch.float32)).numpy()


def initial_obs_fn(c, rng):
    return np.concatenate([np.tile([0.0, 0.0, 3.0, 0.0], (len(c), 1)), c], axis=1)


def make_ctx(seed: int) -> CurriculumContext:
    return CurriculumContext(
        space=SPACE, target=Uniform(SPACE.low, SPACE.high),
        initial=lambda family: Uniform(SPACE.low, SPACE.high),
        rng=np.random.default_rng(seed), gamma=0.95, value_fn=value_fn, policy_fn=policy_fn,
        initial_obs_fn=initial_obs_fn, steps_per_iteration=STEPS, horizon=HORIZON,
    )  # fmt: skip


def j_true(c: np.ndarray, it: int) -> np.ndarray:
    inside = (np.abs(c[:, 0] - 2) < 1.5) & (c[:, 1] > 3)
    return np.where(inside, 6.0 * min(1.0, it / 40), 0.2)


def episode_batch(c: np.ndarray, it: int, rng: np.random.Generator) -> EpisodeBatch:
    j = j_true(c, it) + 0.1 * rng.standard_normal(len(c))
    return EpisodeBatch(
        contexts=c, discounted_returns=j, returns=2 * j, successes=rng.random(len(c)) < j / 6,
        lengths=np.full(len(c), HORIZON),
    )  # fmt: skip


def feed_transitions(cur, rng: np.random.Generator) -> float:
    """One iteration's 4096 transitions through observe_transitions; returns the seconds."""
    contexts = cur.sample(N_ENV)
    t = np.zeros(N_ENV, dtype=int)
    spent = 0.0
    for _ in range(STEPS // N_ENV):
        obs = np.concatenate([rng.normal(size=(N_ENV, 4)), contexts], axis=1)
        t += 1
        done = t >= HORIZON
        args = (obs, rng.normal(size=(N_ENV, ACT_DIM)), rng.random(N_ENV), obs + 0.01, done)
        s = time.perf_counter()
        cur.observe_transitions(*args, contexts.copy())
        if done.any():
            contexts[done] = cur.sample(int(done.sum()))
            t[done] = 0
        spent += time.perf_counter() - s
    return spent


def bench(name: str, cur, iterations: int, transitions: bool) -> dict:
    rng = np.random.default_rng(1)
    upd, obs_t, trans, sample_t = [], [], [], []
    for it in range(iterations):
        if transitions:
            trans.append(feed_transitions(cur, rng))
        s = time.perf_counter()
        c = cur.sample(EPISODES)
        sample_t.append(time.perf_counter() - s)
        batch = episode_batch(c, it, rng)
        s = time.perf_counter()
        cur.observe(batch)
        obs_t.append(time.perf_counter() - s)
        s = time.perf_counter()
        info = cur.update(batch)
        upd.append(time.perf_counter() - s)
    json.dumps(info)  # what the loop writes to updates.jsonl must serialise
    total = np.array(upd) + np.array(obs_t)
    out = {
        "method": name,
        # the first update pays one-off imports (torch's optimiser pulls in torch._dynamo)
        "first update ms": 1e3 * total[0],
        "observe+update mean ms": 1e3 * total[1:].mean(),
        "observe+update max ms": 1e3 * total[1:].max(),
        "sample(40) mean ms": 1e3 * np.mean(sample_t),
    }
    if transitions:
        out["observe_transitions per iteration ms"] = 1e3 * np.mean(trans)
    return out


def ppo_iteration_seconds() -> float:
    """learn_s of iterations 2-3 of `sprl train` on point-mass (4096 steps each)."""
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [sys.executable, "-m", "sprlcli", "train", "--env", "point_mass", "--curriculum",
               "random", "--iterations", "3", "--out", f"{tmp}/run", "--set",
               "train.eval_every=0", "--set", "train.eval_episodes=2", "--json"]  # fmt: skip
        subprocess.run(cmd, check=True, capture_output=True, text=True)

        with open(f"{tmp}/run/metrics.csv") as fh:
            rows = list(csv.DictReader(fh))
    return float(np.mean([float(r["learn_s"]) for r in rows[1:]]))


def vds_products_seconds(vds: VDS, n: int) -> tuple[float, float, float]:
    """The matrix products alone of one VDS update, on random data of its exact shapes.

    Per Adam step: two forwards (TD target, online) of every layer as ``baddbmm``, and the
    online forward's backward, a weight-gradient product for every layer and an input-gradient
    product for every layer but the first. Returns (seconds for n_ep x n_batch steps, their
    GFLOPs, the GFLOP/s of a 1024 x 1024 product on this machine for comparison).
    """
    assert vds.model is not None
    p = vds.params
    e, steps = p.n_members, p.n_ep * min(p.n_batch, n)
    batch = -(-n // min(p.n_batch, n))  # tensor_split's largest minibatch
    sizes = [int(vds.model.weights[0].shape[1]), *p.hidden, 1]
    pairs = list(zip(sizes[:-1], sizes[1:], strict=True))
    w = [torch.randn(e, a, b) for a, b in pairs]
    bias = [torch.randn(e, 1, b) for _, b in pairs]
    h = [torch.randn(e, batch, a) for a, _ in pairs]
    g = [torch.randn(e, batch, b) for _, b in pairs]

    def one_step() -> None:
        for _ in range(2):
            for hi, wi, bi in zip(h, w, bias, strict=True):
                torch.baddbmm(bi, hi, wi)
        for i, (hi, wi, gi) in enumerate(zip(h, w, g, strict=True)):
            torch.bmm(hi.transpose(1, 2), gi)
            if i > 0:
                torch.bmm(gi, wi.transpose(1, 2))

    macs = sum(a * b for a, b in pairs)
    flops = steps * 2 * e * batch * (3 * macs + sum(a * b for a, b in pairs[1:]))
    one_step()
    t0 = time.perf_counter()
    for _ in range(steps):
        one_step()
    products_s = time.perf_counter() - t0
    big = torch.randn(1024, 1024)
    big @ big
    t0 = time.perf_counter()
    for _ in range(10):
        big @ big
    peak = 10 * 2 * 1024**3 / (time.perf_counter() - t0) / 1e9
    return products_s, flops / 1e9, peak


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--iterations", type=int, default=30)
    ap.add_argument("--no-ppo", action="store_true")
    args = ap.parse_args()
    torch.set_num_threads(1)  # as `sprl train` does by default (train.threads = 1)
    n = args.iterations
    rows = [
        bench("alp_gmm", ALPGMM(ALPGMM.Params(), make_ctx(0)), n, False),
        bench("acl (50 x 50 arms)", ACL(ACL.Params(grid=50), make_ctx(0)), n, False),
        bench("plr", PLR(PLR.Params(), make_ctx(0)), n, True),
        bench("vds", VDS(VDS.Params(), make_ctx(0)), n, True),
    ]
    t0 = time.perf_counter()
    gg = GoalGAN(GoalGAN.Params(), make_ctx(0))
    pretrain_s = time.perf_counter() - t0
    rows.append(bench("goal_gan", gg, n, False))
    plain = GoalGAN.Params(replay="labelled", gan="plain")  # sprl 0.1's GoalGAN
    rows.append(bench("goal_gan (labelled, plain)", GoalGAN(plain, make_ctx(0)), n, False))
    for r in rows:
        print(
            "  ".join(f"{k}={v:.2f}" if isinstance(v, float) else f"{k}={v}" for k, v in r.items())
        )
    print(f"goal_gan pretraining (500 steps, at construction): {pretrain_s:.2f} s")

    # GoalGAN trains once per n_rollout = 200 labelled goals (400 episodes, ~10 iterations).
    for gan in ("reference", "plain"):
        gg2 = GoalGAN(GoalGAN.Params(pretrain_steps=0, gan=gan), make_ctx(1))
        goals = SPACE.uniform(200, np.random.default_rng(0))
        gg2.goals, gg2.labels = list(goals), list((goals[:, 0] > 0).astype(float))
        t0 = time.perf_counter()
        gg2._train()
        print(f"goal_gan ({gan}) one GAN training (250 steps): {time.perf_counter() - t0:.2f} s")

    # VDS: a second update (steady state) on one iteration's 4096 transitions, in pieces.
    vds = VDS(VDS.Params(), make_ctx(2))
    for _ in range(2):
        feed_transitions(vds, np.random.default_rng(0))
        t0 = time.perf_counter()
        vds.update(EpisodeBatch.from_records([], 2))
        vds_s = time.perf_counter() - t0
    b, p = vds.buffer, vds.params
    x = np.concatenate([b["obs"], b["actions"]], axis=1)
    t0 = time.perf_counter()
    x_next = np.concatenate([b["next_obs"], policy_fn(b["next_obs"])], axis=1)
    train_q_ensemble(
        vds.model, vds.optimizer, x, b["rewards"], x_next, b["terminal"], 0.95, p.n_ep,
        p.n_batch, np.random.default_rng(0),
    )  # fmt: skip
    train_s = time.perf_counter() - t0
    products_s, gflop, peak = vds_products_seconds(vds, len(x))
    ppo_s = 6.0 if args.no_ppo else ppo_iteration_seconds()
    print(
        f"vds update: {vds_s:.3f} s, of which ensemble training (5 nets 3x128, 3 epochs x 40 "
        f"minibatches of 4096 transitions) {train_s:.3f} s; PPO iteration (4096 steps, "
        f"learn_s): {ppo_s:.2f} s {'(assumed)' if args.no_ppo else '(measured)'}; VDS update "
        f"share of the iteration {100 * vds_s / (vds_s + ppo_s):.0f}%"
    )
    # The floor under any implementation in float32 on this core: the products alone.
    print(
        f"vds floor: the training's matrix products alone ({gflop:.1f} GFLOP) take "
        f"{products_s:.3f} s ({gflop / products_s:.0f} GFLOP/s; a 1024 x 1024 product runs at "
        f"{peak:.0f}), {100 * products_s / train_s:.0f}% of the training; products / PPO "
        f"iteration = {products_s / ppo_s:.2f} (at the 1024 x 1024 rate "
        f"{gflop / peak / ppo_s:.2f}), against the goal update / learn <= 0.25"
    )


if __name__ == "__main__":
    main()
