"""Training throughput on point-mass: the plain SB3 loop, sprl's loop, and PPO's own ceiling.

Run: python benchmarks/throughput.py [--steps 40960] [--repeats 2] [--n-envs N]
     [--ways a,b,c] [--sweep 16,64] [--plain-threads 1,default]
     python benchmarks/throughput.py --learning 16,32,single1 [--seeds 0,1,2] [--iterations 30]
     python benchmarks/throughput.py --sac pick_and_place,stump_tracks [--sac-envs 1,4,8]
     [--sac-steps 2000]

Every way trains the paper's point-mass PPO (4096 env steps per update, 4 epochs, 8 minibatches
of 512, 3 x 128 tanh for policy and value, gamma .95, GAE lambda .99, entropy coefficient 0)
for ``--steps`` env steps in this one process:

(a) ``plain``: what a user would write with SB3: one gymnasium ``PointMassEnv`` in a
    ``DummyVecEnv`` (n_steps = 4096), the curriculum (uniform random contexts) in a wrapper
    that passes the context at reset and records each episode's discounted return; SB3's own
    optimizer (Adam) and torch.distributions defaults;
(b) ``sprl``: sprl's default configuration, as ``sprl train --env point_mass --curriculum
    random`` builds it (``Session.build``: ``PointMassBatch`` behind ``CurriculumVecEnv``,
    ``train.n_envs`` envs (default ``config.default_n_envs``: 32), n_steps = 4096 // n_envs),
    one ``run_iteration`` per 4096 steps; the PPO agent's fused Adam and ``learn`` without
    distribution checks;
(c) ``null``: the same PPO (fused Adam, no distribution checks) on a ``VecEnv`` that does no
    work (constant observations, zero reward, never done) with the same n_envs as (b): the
    ceiling for this PPO.

``--learning`` instead trains ``--iterations`` x 4096 steps per seed and config (``8``: sprl's
loop with ``PointMassBatch`` and 8 envs; ``single1``: the same loop over a ``GymBatchEnv`` of
one gymnasium ``PointMassEnv``) and prints the final train discounted return per seed.

torch runs single-threaded in every way (``torch.set_num_threads(1)``, which is also what
``sprl train`` does by default, ``train.threads = 1``): on a 2-core machine shared with other
jobs, intra-op threads of a 128-wide MLP cost more in contention than they win
(``--plain-threads 1,default`` adds (a) with torch's own default thread count). Each way is
run ``--repeats`` times (fresh models, same seeds; the ways interleaved, so a burst of load
from other jobs hits all of them) and the best repeat is reported, as env
steps per second of wall-clock time and per second of this process's CPU time
(``time.process_time``), which other jobs on the machine disturb less.

``--sac`` times SAC, the agent of pick-and-place and stump tracks, with the hyperparameters of
their reproduction specs (``reproductions/<env>.yaml``), at each of ``--sac-envs``: plain SB3
(``SAC`` on a ``DummyVecEnv`` of the plugin's gymnasium envs, a uniform context drawn at each
reset, SB3's own Adam) against sprl (``Session.build`` of the spec's run, Random curriculum,
``run_iteration`` per ``--sac-chunk`` steps). Both keep the spec's replay ratio (gradient
steps per env step; SB3 counts ``train_freq`` in vectorised steps, so ``train_freq`` and
``gradient_steps`` are rescaled for each n_envs) and start learning after
``--sac-learning-starts`` steps (stump tracks' 10,000 would be most of a short benchmark),
which are not timed. Reported: env steps and gradient steps per CPU second, sprl's CPU time
per env step against SB3's (its overhead), and the CPU-hours each SAC profile of the specs
costs at the spec's n_envs.
"""

from __future__ import annotations

import argparse
import gc
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path
from typing import Any
from unittest import mock

import gymnasium as gym
import numpy as np
import torch
from sprl_agents.sb3 import PPOAgent, build_policy_kwargs, without_distribution_checks
from sprl_envs.point_mass import CONTEXT_HIGH, CONTEXT_LOW, GAMMA, PointMassEnv, PointMassPlugin
from stable_baselines3 import PPO, SAC
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv

from sprlcli.api import GymBatchEnv
from sprlcli.config import RunConfig, TrainSection, resolve
from sprlcli.training import Session

STEPS_PER_UPDATE = 4096
SEED = 0
TORCH_DEFAULT_THREADS = torch.get_num_threads()  # before main() pins everything to 1


def ppo_kwargs(n_envs: int) -> dict[str, Any]:
    """The paper's point-mass PPO as the env plugin declares it, for ``n_envs`` envs."""
    kw = PointMassPlugin(PointMassPlugin.Params()).agent_defaults("ppo")
    kw["policy_kwargs"] = build_policy_kwargs(kw["policy_kwargs"], PPOAgent.sb3_optimizer_defaults)
    return {**kw, "gamma": GAMMA, "n_steps": STEPS_PER_UPDATE // n_envs}


# --------------------------------------------------------------------------- (a) plain SB3


class UniformContextAtReset(gym.Wrapper):
    """The curriculum of the plain loop: a uniform context per episode, returns recorded."""

    def __init__(self, env: gym.Env, rng: np.random.Generator, gamma: float) -> None:
        super().__init__(env)
        self.rng = rng
        self.gamma = gamma
        self.episodes: list[tuple[np.ndarray, float]] = []
        self._disc = 0.0
        self._discount = 1.0

    def reset(self, **kwargs):
        self.context = self.rng.uniform(CONTEXT_LOW, CONTEXT_HIGH)
        self._disc, self._discount = 0.0, 1.0
        return self.env.reset(**{**kwargs, "options": {"context": self.context}})

    def step(self, action):
        obs, rew, term, trunc, info = self.env.step(action)
        self._disc += self._discount * rew
        self._discount *= self.gamma
        if term or trunc:
            self.episodes.append((self.context, self._disc))
        return obs, rew, term, trunc, info


def plain_model() -> PPO:
    """Plain SB3: the same hyperparameters, SB3's own optimizer and distribution defaults."""
    rng = np.random.default_rng(SEED)
    venv = DummyVecEnv([lambda: UniformContextAtReset(PointMassEnv(), rng, GAMMA)])
    venv.seed(SEED)
    kw = ppo_kwargs(1)
    kw["policy_kwargs"] = {k: v for k, v in kw["policy_kwargs"].items() if k != "optimizer_kwargs"}
    return PPO("MlpPolicy", venv, seed=SEED, device="cpu", verbose=0, **kw)


# --------------------------------------------------------------------------- (b) sprl


def gym_batch(plugin: PointMassPlugin, n_envs: int, seed: int) -> GymBatchEnv:
    """The single-env path through sprl's loop: one gymnasium ``PointMassEnv`` per slot."""
    return GymBatchEnv([PointMassEnv() for _ in range(n_envs)], seed)


def sprl_session(
    n_envs: int | None, iterations: int, seed: int = SEED, single: bool = False
) -> Session:
    """``sprl train --env point_mass --curriculum random`` as a session (no evaluations).

    ``single`` replaces ``PointMassBatch`` by a ``GymBatchEnv`` over ``PointMassEnv``s.
    """
    train: dict[str, Any] = {"seed": seed, "iterations": iterations + 1, "eval_every": 0}
    if n_envs is not None:
        train["n_envs"] = n_envs
    cfg = RunConfig.model_validate(
        {
            "env": {"name": "point_mass"},
            "curriculum": {"name": "random"},
            "train": TrainSection(**train).model_dump(),
        }
    )
    cfg = resolve(cfg, "benchmark")
    if not single:
        return Session.build(cfg)
    with mock.patch.object(PointMassPlugin, "make_batch", gym_batch):
        return Session.build(cfg)


# --------------------------------------------------------------------------- (c) null env


class NullVecEnv(VecEnv):
    """A VecEnv that does no work: constant observations, zero reward, never done."""

    def __init__(self, n_envs: int) -> None:
        space = PointMassEnv().observation_space
        super().__init__(n_envs, space, PointMassEnv().action_space)
        self._obs = np.zeros((n_envs, *space.shape), dtype=np.float32)
        self._rew = np.zeros(n_envs, dtype=np.float32)
        self._done = np.zeros(n_envs, dtype=bool)
        self._infos: list[dict] = [{} for _ in range(n_envs)]

    def reset(self):
        return self._obs

    def step_async(self, actions) -> None:
        pass

    def step_wait(self):
        return self._obs, self._rew, self._done, self._infos

    def close(self) -> None:
        pass

    def get_attr(self, attr_name, indices=None):
        return [None] * self.num_envs

    def set_attr(self, attr_name, value, indices=None) -> None:
        pass

    def env_method(self, method_name, *args, indices=None, **kwargs):
        return [None] * self.num_envs

    def env_is_wrapped(self, wrapper_class, indices=None):
        return [False] * self.num_envs

    def seed(self, seed=None):
        return [None] * self.num_envs


def null_model(n_envs: int) -> PPO:
    kw = ppo_kwargs(n_envs)
    return PPO("MlpPolicy", NullVecEnv(n_envs), seed=SEED, device="cpu", verbose=0, **kw)


# --------------------------------------------------------------------------- timing


@dataclass
class Rate:
    wall: float  # env steps per wall-clock second
    cpu: float  # env steps per second of process CPU time


def timed(fn, steps: int) -> Rate:
    gc.collect()  # garbage of earlier runs (SB3 models hold reference cycles) stays out
    wall, cpu = time.perf_counter(), time.process_time()
    fn()
    return Rate(steps / (time.perf_counter() - wall), steps / (time.process_time() - cpu))


def run_plain(steps: int, threads: int) -> Rate:
    model = plain_model()
    torch.set_num_threads(threads)
    try:
        return timed(lambda: model.learn(total_timesteps=steps), steps)
    finally:
        torch.set_num_threads(1)


def run_sprl(steps: int, n_envs: int | None) -> Rate:
    iterations = steps // STEPS_PER_UPDATE
    session = sprl_session(n_envs, iterations)

    def go() -> None:
        for _ in range(iterations):
            session.run_iteration()

    return timed(go, iterations * STEPS_PER_UPDATE)


def run_null(steps: int, n_envs: int) -> Rate:
    model = null_model(n_envs)

    def go() -> None:
        with without_distribution_checks():  # as sprl's PPO agent learns
            model.learn(total_timesteps=steps)

    return timed(go, steps)


def learning_levels(n_envs: int, single: bool, seed: int, iterations: int) -> list[float]:
    """Train discounted return per iteration of a fixed-seed random-curriculum run."""
    session = sprl_session(n_envs, iterations, seed=seed, single=single)
    rets = [session.run_iteration()["train_discounted_return"] for _ in range(iterations)]
    session.vec.close()
    return rets


def _sd(x: list[float]) -> float:
    return float(np.std(x, ddof=1)) if len(x) > 1 else float("nan")


def learning(configs: list[str], seeds: list[int], iterations: int, last: int = 3) -> None:
    """Does n_envs (or the single-env path) change what is learned? Levels per seed.

    ``final``: mean train discounted return over the last ``last`` iterations; ``curve``: mean
    over all iterations (how fast it gets there).
    """
    print(f"train discounted return, {iterations} iterations x 4096 steps, seeds {seeds}")
    print(f"{'config':<22}{'final':>7}{'sd':>6}{'curve':>7}{'sd':>6}  final per seed")
    for conf in configs:
        single = conf.startswith("single")
        n_envs = int(conf.removeprefix("single"))
        curves = [learning_levels(n_envs, single, s, iterations) for s in seeds]
        final = [float(np.mean(c[-last:])) for c in curves]
        curve = [float(np.mean(c)) for c in curves]
        name = f"{'GymBatchEnv' if single else 'PointMassBatch'} x {n_envs}"
        print(
            f"{name:<22}{np.mean(final):>7.2f}{_sd(final):>6.2f}{np.mean(curve):>7.2f}"
            f"{_sd(curve):>6.2f}  " + " ".join(f"{v:.2f}" for v in final),
            flush=True,
        )


def best_interleaved(runs: dict[str, Callable[[], Rate]], repeats: int) -> dict[str, Rate]:
    """Best rate of each run over ``repeats`` rounds, the runs interleaved within each round
    (so a burst of load from other jobs hits every way rather than one)."""
    rates: dict[str, list[Rate]] = {k: [] for k in runs}
    for _ in range(repeats):
        for k, fn in runs.items():
            rates[k].append(fn())
    return {k: Rate(max(r.wall for r in rs), max(r.cpu for r in rs)) for k, rs in rates.items()}


# --------------------------------------------------------------------------- SAC


SAC_SPECS = ("pick_and_place", "stump_tracks")
SPEC_DIR = Path(__file__).resolve().parent.parent / "reproductions"


def sac_spec_runs(env_name: str, profile: str = "paper") -> list[Any]:
    from sprlcli import specs

    return specs.expand(specs.load_spec(SPEC_DIR / f"{env_name}.yaml"), profile)


def replay_ratio(agent_params: dict[str, Any], n_envs: int) -> Fraction:
    """Gradient steps per env step: SB3 makes ``gradient_steps`` every ``train_freq``
    vectorised steps of ``n_envs`` env steps (SB3's defaults: 1 and 1)."""
    tf = int(agent_params.get("train_freq", 1))
    gs = int(agent_params.get("gradient_steps", 1))
    return Fraction(gs, tf * n_envs)


def sac_schedule(ratio: Fraction, n_envs: int) -> tuple[int, int]:
    """(train_freq, gradient_steps) giving ``ratio`` with ``n_envs`` envs, smallest integers."""
    per_vec_step = ratio * n_envs  # gradient steps per vectorised step
    return per_vec_step.denominator, per_vec_step.numerator


class ContextAtReset(gym.Wrapper):
    """Plain SB3's curriculum: a uniform context of the plugin's space at every reset."""

    def __init__(self, env: gym.Env, space: Any, rng: np.random.Generator) -> None:
        super().__init__(env)
        self.space, self.rng = space, rng

    def reset(self, **kwargs):
        c = self.space.project(self.space.uniform(1, self.rng))[0]
        return self.env.reset(**{**kwargs, "options": {"context": c}})


def sac_params(cfg: RunConfig, n_envs: int, learning_starts: int) -> dict[str, Any]:
    """The spec's SAC parameters for ``n_envs`` envs at the spec's replay ratio."""
    params = dict(cfg.agent.params)
    ratio = replay_ratio(params, cfg.train.n_envs)
    params["train_freq"], params["gradient_steps"] = sac_schedule(ratio, n_envs)
    params["learning_starts"] = learning_starts
    return params


def run_sac_plain(cfg: RunConfig, n_envs: int, steps: int, learning_starts: int) -> Rate:
    from sprlcli.training import build_env

    plugin = build_env(cfg)
    batch = plugin.make_batch(n_envs, SEED)
    rng = np.random.default_rng(SEED)
    envs = [ContextAtReset(e, plugin.context_space, rng) for e in batch.envs]
    venv = DummyVecEnv([lambda e=e: e for e in envs])
    venv.seed(SEED)
    params = sac_params(cfg, n_envs, learning_starts)
    kw = {**plugin.agent_defaults("sac"), **params, "gamma": params.get("gamma", plugin.gamma)}
    kw["policy_kwargs"] = {
        k: v for k, v in build_policy_kwargs(kw["policy_kwargs"]).items() if k != "optimizer_kwargs"
    }
    model = SAC("MlpPolicy", venv, seed=SEED, device="cpu", verbose=0, **kw)
    model.learn(total_timesteps=learning_starts + 2 * n_envs)  # untimed: fill, first steps
    try:
        return timed(lambda: model.learn(total_timesteps=steps, reset_num_timesteps=False), steps)
    finally:
        venv.close()


def run_sac_sprl(cfg: RunConfig, n_envs: int, steps: int, learning_starts: int, chunk: int) -> Rate:
    data = cfg.model_dump()
    data["agent"]["params"] = sac_params(cfg, n_envs, learning_starts)
    warm = math.ceil((learning_starts + 2 * n_envs) / chunk) * chunk
    chunks = max(1, steps // chunk)
    data["train"].update(
        n_envs=n_envs,
        steps_per_iteration=chunk,
        iterations=warm // chunk + chunks + 1,  # the last (evaluating) one never runs
        eval_every=0,
        n_offset=0,
    )
    session = Session.build(resolve(RunConfig.model_validate(data), "benchmark"))
    try:
        for _ in range(warm // chunk):
            session.run_iteration()

        def go() -> None:
            for _ in range(chunks):
                session.run_iteration()

        return timed(go, chunks * chunk)
    finally:
        session.vec.close()


def sac_benchmark(
    names: list[str], env_counts: list[int], steps: int, learning_starts: int, chunk: int
) -> None:
    for name in names:
        runs = sac_spec_runs(name)
        cfg = next(r.config for r in runs if r.curriculum == "random")
        ratio = replay_ratio(cfg.agent.params, cfg.train.n_envs)
        print(
            f"\n## SAC on {name} ({steps} timed env steps per way, replay ratio {ratio} "
            f"gradient steps per env step, learning_starts {learning_starts})"
        )
        print(
            f"{'n_envs':>6} {'way':<6}{'env steps/CPU s':>17}{'grad steps/CPU s':>18}"
            f"{'env steps/wall s':>18}{'sprl CPU / SB3 CPU':>20}"
        )
        measured: dict[int, Rate] = {}
        for k in env_counts:
            plain = run_sac_plain(cfg, k, steps, learning_starts)
            sprl = run_sac_sprl(cfg, k, steps, learning_starts, chunk)
            measured[k] = sprl
            for way, r in (("SB3", plain), ("sprl", sprl)):
                over = f"{plain.cpu / sprl.cpu:.3f}" if way == "sprl" else ""
                print(
                    f"{k:>6} {way:<6}{r.cpu:>17,.0f}{float(r.cpu * ratio):>18,.1f}"
                    f"{r.wall:>18,.0f}{over:>20}",
                    flush=True,
                )
        at = measured.get(cfg.train.n_envs) or measured[max(measured)]
        for profile in ("paper", "quick"):
            prof_runs = sac_spec_runs(name, profile)
            total = sum(
                r.config.train.iterations * r.config.train.steps_per_iteration for r in prof_runs
            )
            print(
                f"{name} '{profile}': {len(prof_runs)} runs, {total / 1e6:,.1f}M env steps: "
                f"{total / at.cpu / 3600:,.0f} CPU-hours at {at.cpu:,.0f} env steps / CPU s"
            )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--steps", type=int, default=10 * STEPS_PER_UPDATE)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--n-envs", type=int, default=None, help="(b)/(c); default: sprl's default")
    ap.add_argument("--ways", default="a,b,c")
    ap.add_argument("--sweep", default="", help="comma list of n_envs: (b) and (c) for each")
    ap.add_argument(
        "--learning",
        default="",
        help="comma list of configs (8, 32, single1, ...): learning levels instead of speed",
    )
    ap.add_argument(
        "--plain-threads",
        default="1",
        help="torch threads of (a), comma list (one (a) row each); 'default' = torch's own "
        f"default on this machine ({TORCH_DEFAULT_THREADS}), what a plain SB3 script gets",
    )
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--iterations", type=int, default=15)
    ap.add_argument("--sac", default="", help=f"comma list of {', '.join(SAC_SPECS)}")
    ap.add_argument("--sac-envs", default="1,4,8")
    ap.add_argument("--sac-steps", type=int, default=2000, help="timed env steps per way")
    ap.add_argument("--sac-learning-starts", type=int, default=1000)
    ap.add_argument("--sac-chunk", type=int, default=1000, help="sprl: steps per iteration")
    args = ap.parse_args()
    torch.set_num_threads(1)
    if args.sac:
        envs = [int(x) for x in args.sac_envs.split(",")]
        sac_benchmark(
            args.sac.split(","), envs, args.sac_steps, args.sac_learning_starts, args.sac_chunk
        )
        return
    if args.learning:
        seeds = [int(x) for x in args.seeds.split(",")]
        learning(args.learning.split(","), seeds, args.iterations)
        return
    n_envs = args.n_envs or sprl_session(None, 1).cfg.train.n_envs
    ways = args.ways.split(",")
    print(f"{args.steps} env steps per run, best of {args.repeats}; torch threads 1")
    print(f"{'way':<28}{'steps/wall s':>14}{'steps/CPU s':>14}")

    def show(name: str, r: Rate) -> None:
        print(f"{name:<28}{r.wall:>14,.0f}{r.cpu:>14,.0f}", flush=True)

    runs: dict[str, tuple[str, Callable[[], Rate]]] = {}
    if "a" in ways:
        for i, th in enumerate(args.plain_threads.split(",")):
            n = TORCH_DEFAULT_THREADS if th == "default" else int(th)
            key = "a" if i == 0 else f"a{n}"
            runs[key] = (f"({key}) plain SB3, 1 env, {n} thr", lambda n=n: run_plain(args.steps, n))
    if "b" in ways:
        runs["b"] = (f"(b) sprl default, {n_envs} envs", lambda: run_sprl(args.steps, n_envs))
    if "c" in ways:
        runs["c"] = (f"(c) null env, {n_envs} envs", lambda: run_null(args.steps, n_envs))
    for k in [int(x) for x in args.sweep.split(",") if x]:
        runs[f"sprl{k}"] = (f"sprl, {k} envs", lambda k=k: run_sprl(args.steps, k))
        runs[f"null{k}"] = (f"null, {k} envs", lambda k=k: run_null(args.steps, k))
    res = best_interleaved({k: fn for k, (_, fn) in runs.items()}, args.repeats)
    for k, (name, _) in runs.items():
        show(name, res[k])
    for num, den in (
        ("b", "a"),
        *(("b", k) for k in res if k.startswith("a") and k != "a"),
        ("b", "c"),
    ):
        if num in res and den in res:
            print(
                f"{num}/{den}: {res[num].wall / res[den].wall:.2f} (wall), "
                f"{res[num].cpu / res[den].cpu:.2f} (CPU)"
            )


if __name__ == "__main__":
    main()
