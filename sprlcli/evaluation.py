"""Evaluating a policy on a target distribution or a fixed test set.

The metrics: mean discounted return (the paper's point-mass metric), mean return, success
rate, mean length, mean length of successful episodes (pick-and-place's "steps to
completion") and, where the protocol sets a mastery threshold, the share of test tasks whose
return exceeds it (stump tracks' "% mastered", reported in [0, 1]).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from contextlib import nullcontext
from dataclasses import dataclass

import numpy as np

from sprlcli import registry
from sprlcli.api import EnvPlugin, EvalProtocol
from sprlcli.contexts import Distribution

MAX_SLOTS = 64


@dataclass
class EvalResult:
    contexts: np.ndarray
    discounted_returns: np.ndarray
    returns: np.ndarray
    successes: np.ndarray
    lengths: np.ndarray
    mastery_threshold: float | None = None

    def metrics(self) -> dict[str, float | int]:
        succ = self.successes
        out: dict[str, float | int] = {
            "discounted_return": float(np.mean(self.discounted_returns)),
            "return": float(np.mean(self.returns)),
            "success_rate": float(np.mean(succ)),
            "length": float(np.mean(self.lengths)),
            "success_length": float(np.mean(self.lengths[succ])) if succ.any() else float("nan"),
            "episodes": len(self.returns),
        }
        if self.mastery_threshold is not None:
            out["mastered"] = float(np.mean(self.returns > self.mastery_threshold))
        return out

    def spread(self) -> dict[str, dict[str, float]]:
        """Per-episode metrics as mean, standard deviation and standard error of the mean.

        ``std`` is the sample standard deviation (ddof=1) and ``sem`` = std / sqrt(n); both
        are NaN for a single episode.
        """
        per_episode = {
            "discounted_return": self.discounted_returns,
            "return": self.returns,
            "success_rate": self.successes.astype(float),
            "length": self.lengths.astype(float),
        }
        if self.mastery_threshold is not None:
            per_episode["mastered"] = (self.returns > self.mastery_threshold).astype(float)
        return {name: mean_std_sem(x) for name, x in per_episode.items()}


def mean_std_sem(x: np.ndarray) -> dict[str, float]:
    """``{"mean", "std", "sem"}`` of a sample (std with ddof=1; NaN below two values)."""
    x = np.asarray(x, dtype=float)
    n = len(x)
    std = float(np.std(x, ddof=1)) if n > 1 else float("nan")
    return {
        "mean": float(np.mean(x)) if n else float("nan"),
        "std": std,
        "sem": std / float(np.sqrt(n)) if n > 1 else float("nan"),
    }


def run_episodes(
    env: EnvPlugin,
    policy: Callable[[np.ndarray], np.ndarray],
    contexts: np.ndarray,
    seed: int,
    max_slots: int = MAX_SLOTS,
    env_name: str | None = None,
) -> EvalResult:
    """One episode per context with ``policy``, in batches of at most ``max_slots`` envs.

    ``env_name``, the env's registered name, names the plugin if building the batch fails.
    """
    n = len(contexts)
    slots = max(1, min(n, max_slots))
    with registry.building("envs", env_name) if env_name else nullcontext():
        batch = env.make_batch(slots, seed)
    gamma, horizon = env.gamma, env.horizon
    disc, ret = np.zeros(n), np.zeros(n)
    succ, length = np.zeros(n, dtype=bool), np.zeros(n, dtype=int)
    try:
        for start in range(0, n, slots):
            chunk = np.arange(start, min(start + slots, n))
            # Pad with the first context so every slot starts a fresh episode.
            padded = np.concatenate(
                [contexts[chunk], np.repeat(contexts[chunk[:1]], slots - len(chunk), 0)]
            )
            obs = batch.reset(np.arange(slots), padded)
            alive = np.zeros(slots, dtype=bool)
            alive[: len(chunk)] = True
            discount = 1.0
            for _ in range(horizon):
                obs, rew, term, trunc, s = batch.step(policy(obs))
                live = np.flatnonzero(alive)
                disc[chunk[live]] += discount * rew[live]
                ret[chunk[live]] += rew[live]
                succ[chunk[live]] |= s[live]
                length[chunk[live]] += 1
                discount *= gamma
                alive &= ~(term | trunc)
                if not alive.any():
                    break
    finally:
        batch.close()
    return EvalResult(contexts, disc, ret, succ, length)


def evaluate(
    env: EnvPlugin,
    policy: Callable[[np.ndarray], np.ndarray],
    target: Distribution,
    protocol: EvalProtocol,
    rng: np.random.Generator,
    episodes: int | None = None,
    env_name: str | None = None,
) -> EvalResult:
    """Evaluate on the protocol's fixed contexts, or on ``episodes`` samples of ``target``."""
    if protocol.contexts is not None:
        contexts = np.asarray(protocol.contexts, dtype=float)
    else:
        contexts = env.context_space.project(target.sample(episodes or protocol.episodes, rng))
    seed = int(rng.integers(2**31))
    result = run_episodes(env, policy, contexts, seed=seed, env_name=env_name)
    result.mastery_threshold = protocol.mastery_threshold
    return result


def target_names(run_target: str, protocol: EvalProtocol) -> list[str]:
    """The targets a run is evaluated on: its own first, then the env's extra targets."""
    return [run_target, *[n for n in protocol.extra_targets if n != run_target]]


def evaluate_targets(
    env: EnvPlugin,
    policy: Callable[[np.ndarray], np.ndarray],
    names: Sequence[str],
    protocol: EvalProtocol,
    seed: Sequence[int],
    episodes: int | None = None,
    env_name: str | None = None,
) -> dict[str, EvalResult]:
    """:func:`evaluate` on each of the env's targets ``names``, in order.

    The contexts of the j-th target come from ``default_rng([*seed, j])``, so evaluating one
    target more or less never moves another's contexts (the loop seeds with its evaluation
    stream and the iteration, ``sprl evaluate`` with ``--seed``).
    """
    targets = env.targets()
    return {
        name: evaluate(
            env,
            policy,
            targets[name],
            protocol,
            np.random.default_rng([*seed, j]),
            episodes,
            env_name,
        )
        for j, name in enumerate(names)
    }
