"""The Python API behind ``import sprl``: train, load runs, build envs and curricula.

Everything here goes through the same code as the command line (plugins from the registry,
configs validated and resolved by :mod:`sprlcli.config`, runs started by
:mod:`sprlcli.start`), so a run trained from Python is a run directory like any other, and an
error is the same :class:`~sprlcli.errors.SprlError` with the same one-paragraph message.
"""

from __future__ import annotations

import json
import os
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from sprlcli import config as cfgmod
from sprlcli import registry
from sprlcli.api import CurriculumContext, EnvPlugin, is_discount
from sprlcli.config import RunConfig, TrainSection
from sprlcli.contexts import ContextSpace, Distribution, Gaussian, Uniform, as_context
from sprlcli.errors import ConfigError, PluginError, did_you_mean, excerpt, reason

# --------------------------------------------------------------------------- runs


@dataclass(frozen=True)
class Run:
    """A run directory as data: where it is, its resolved config, its metrics rows.

    ``rows`` are the rows of ``metrics.csv`` (one per finished iteration) with numbers as
    int / float and a metric not measured at that iteration (e.g. no evaluation) as None.
    """

    path: Path
    config: RunConfig
    rows: list[dict[str, Any]] = field(default_factory=list)
    complete: bool = False

    @property
    def final(self) -> dict[str, Any]:
        """The last row (empty before the first iteration finished)."""
        return self.rows[-1] if self.rows else {}

    def updates(self) -> list[dict[str, Any]]:
        """What decided each curriculum update (``updates.jsonl``); a ConfigError naming the
        file and line if it cannot be read."""
        path = self.path / "updates.jsonl"
        if not path.exists():
            return []
        hint = "sprl writes it from the run's checkpoint, so `sprl train --resume` rewrites it."
        try:
            lines = path.read_text(encoding="utf-8").splitlines()
        except (OSError, UnicodeDecodeError) as exc:
            raise ConfigError(f"{path} cannot be read ({reason(exc)}); {hint}") from None
        out = []
        for i, line in enumerate(lines, 1):
            if not line.strip():
                continue
            try:
                entry = json.loads(line)
            except ValueError as exc:
                raise ConfigError(f"{path}, line {i}, is not JSON ({exc}); {hint}") from None
            if not isinstance(entry, dict):
                raise ConfigError(f"{path}, line {i}, is not a JSON object; {hint}")
            out.append(entry)
        return out


def _number(text: str) -> Any:
    """A metrics.csv cell: '' -> None, '12' -> 12, '0.5' / 'nan' -> float, 'True' -> True,
    else the text."""
    if text in ("", None):
        return None
    if text in ("True", "False"):
        return text == "True"
    try:
        return int(text)
    except ValueError:
        pass
    try:
        return float(text)
    except ValueError:
        return text


def load_run(path: str | Path) -> Run:
    """The run in ``path`` (a folder written by ``sprl train``, ``sprl.train`` or a
    reproduction); a ConfigError if it is not one."""
    from sprlcli.runs import RunDir

    run = RunDir.open(_as_path(path, "sprl.load_run(path=...)"))
    cfg = run.read_config()  # the checks sprl evaluate and --resume make (empty, cut short)
    rows = [{k: _number(v) for k, v in row.items()} for row in run.read_metrics()]
    return Run(path=run.path, config=cfg, rows=rows, complete=run.is_complete)


def _as_path(value: Any, where: str) -> Path:
    """A str or os.PathLike argument as a Path, ``~`` expanded; a ConfigError otherwise."""
    if isinstance(value, (str, os.PathLike)) and str(value).strip():
        return Path(value).expanduser()
    raise ConfigError(f"{where} takes a path (a non-empty str or os.PathLike), not {value!r}.")


def _check_on_event(on_event: Any, where: str) -> None:
    if on_event is not None and not callable(on_event):
        raise ConfigError(f"{where}(on_event=...) takes a function (kind, data), not {on_event!r}.")


# --------------------------------------------------------------------------- training

# Keywords of train() beyond its named arguments: the train section's fields, and the
# parameter mappings of the three plugins (each key becomes a --set PLUGIN.KEY=VALUE).
_TRAIN_FIELDS = tuple(f for f in TrainSection.model_fields if f not in ("seed", "iterations"))
_PARAM_MAPPINGS = {"env_params": "env", "agent_params": "agent", "curriculum_params": "curriculum"}


def _overrides_to_flags(overrides: Mapping[str, Any]) -> dict[str, Any]:
    flags: dict[str, Any] = {}
    allowed = [*_TRAIN_FIELDS, *_PARAM_MAPPINGS]
    for key, value in overrides.items():
        if key in _TRAIN_FIELDS:
            flags[f"train.{key}"] = value
        elif key in _PARAM_MAPPINGS:
            if not isinstance(value, Mapping):
                raise ConfigError(f"sprl.train({key}=...) expects a mapping, got {value!r}.")
            for name, v in value.items():
                flags[f"{_PARAM_MAPPINGS[key]}.{name}"] = v
        else:
            raise ConfigError(
                f"sprl.train() got an unknown keyword '{key}'.{did_you_mean(key, allowed)} "
                f"Allowed besides the named arguments: {', '.join(allowed)}."
            )
    return flags


def train(
    env: str | None = None,
    curriculum: str | None = None,
    target: str | None = None,
    seed: int | None = None,
    iterations: int | None = None,
    out: str | Path | None = None,
    *,
    agent: str | None = None,
    config: str | Path | Mapping[str, Any] | None = None,
    set: Sequence[str] | str = (),  # noqa: A002 - the CLI's --set, by the same name
    overwrite: bool = False,
    on_event: Callable[[str, dict[str, Any]], None] | None = None,
    **overrides: Any,
) -> Run:
    """Train like ``sprl train`` and return the finished :class:`Run`.

    ``overrides`` are the train section's fields (``steps_per_iteration=512``, ``n_envs=4``,
    ``eval_episodes=4``, ...) and the mappings ``env_params``, ``agent_params`` and
    ``curriculum_params`` (``curriculum_params={"delta": 4}`` is ``--set curriculum.delta=4``).
    ``config`` is a YAML file or a mapping in the run-config schema; the named arguments and
    overrides win over it, and ``set`` items (``"agent.learning_rate=1e-4"``) over them, as on
    the command line. What is not given is the CLI's default (point_mass, the default
    curriculum, seed 0, 200 iterations, the env's paper hyperparameters). ``out`` defaults to
    ``runs/ENV-TARGET-CURRICULUM-seedN``. ``on_event(kind, data)``
    receives the loop's progress events. Ctrl-C stops the run with its last checkpoint kept
    (:func:`resume`, or ``sprl train --resume OUT``, continues it).
    """
    from sprlcli.runs import PYTHON_WORDS
    from sprlcli.start import resolve_config, run_flags, start_run
    from sprlcli.training import train as run_training

    _check_on_event(on_event, "sprl.train")
    if config is not None and not isinstance(config, (Mapping, str, os.PathLike)):
        raise ConfigError(
            f"sprl.train(config=...) takes a YAML file's path or a mapping, not {config!r}."
        )
    if isinstance(config, (str, os.PathLike)):
        config = _as_path(config, "sprl.train(config=...)")
    sets = [set] if isinstance(set, str) else list(set or ())  # one item, as --set takes it
    bad = next((item for item in sets if not isinstance(item, str)), None)
    if bad is not None:
        raise ConfigError(
            f"sprl.train(set=...) takes strings PATH=VALUE (e.g. 'agent.learning_rate=1e-4'), "
            f"not {bad!r}."
        )
    out_path = _as_path(out, "sprl.train(out=...)") if out is not None else None
    flags = {
        **run_flags(env, target, agent, curriculum, seed=seed, iterations=iterations),
        **_overrides_to_flags(overrides),
    }
    cfg = resolve_config(config, flags, sets, "sprl.train()")
    argv = ["sprl.train", *(f"{k}={v!r}" for k, v in flags.items() if v is not None)]
    run, session = start_run(cfg, out_path, overwrite, argv, PYTHON_WORDS)
    from sprlcli.threads import oversubscription_note

    if (note := oversubscription_note(cfg.train.threads)) is not None:
        warnings.warn(note, RuntimeWarning, stacklevel=2)
    try:
        run_training(cfg, run, on_event=on_event, session=session)
    finally:
        run.unlock()  # start_run locked it; a later sprl.train or --resume may write it again
    return load_run(run.path)


def resume(
    path: str | Path,
    iterations: int | None = None,
    *,
    device: str | None = None,
    on_event: Callable[[str, dict[str, Any]], None] | None = None,
) -> Run:
    """Continue a run from its last checkpoint, like ``sprl train --resume PATH``, and return
    the finished :class:`Run` (at once if it is complete).

    ``iterations`` extends the run to that many iterations in all (never fewer than it has);
    ``device`` continues it on another torch device. What ``sprl train --resume`` prints as a
    note (e.g. a LATEST that pointed nowhere) is a ``RuntimeWarning`` here.
    """
    from sprlcli.resume import prepare_resume
    from sprlcli.training import train as run_training

    _check_on_event(on_event, "sprl.resume")
    run_path = _as_path(path, "sprl.resume(path=...)")
    argv = ["sprl.resume", str(run_path), *([f"iterations={iterations!r}"] if iterations else [])]
    run, cfg, session = prepare_resume(run_path, iterations, argv, device=device)
    try:
        for note in run.notes:
            warnings.warn(note, RuntimeWarning, stacklevel=2)
        if session is not None:
            run_training(cfg, run, on_event=on_event, session=session)
    finally:
        run.unlock()  # prepare_resume locked it
    return load_run(run.path)


# --------------------------------------------------------------------------- envs


def env_plugin(name: str, **params: Any) -> EnvPlugin:
    """The env plugin ``name`` with its parameters validated (``variant="mostly_trivial"``)."""
    cls = registry.load("envs", name)
    where = f"sprl.make_env('{name}')"
    valid = cfgmod.validate_params("envs", name, cls, params, where)
    with registry.building("envs", name):
        return cls.from_params(valid)


def make_env(name: str, render_mode: str | None = None, **params: Any):
    """One gymnasium env of the env plugin ``name``, truncated at the paper's horizon.

    It takes its context through ``reset(options={"context": c})`` (docs/envs.md lists each
    env's context names and bounds); ``render_mode="rgb_array"`` makes ``render()`` return
    frames; ``params`` are the plugin's parameters.
    """
    plugin = env_plugin(name, **params)
    try:
        with registry.building("envs", name):  # e.g. a render_mode the env does not know
            try:
                env = plugin.make_env(render_mode=render_mode)
            except NotImplementedError as exc:
                raise PluginError(
                    f"env '{name}' offers no single gymnasium env ({exc}); its plugin would "
                    "need EnvPlugin.make_env (docs/plugins.md)."
                ) from None
    except ConfigError as exc:
        raise ConfigError(f"sprl.make_env('{name}', render_mode={render_mode!r}): {exc}") from None
    return _CheckedContexts(env, plugin.context_space, name)


class _CheckedContexts(gym.Wrapper):
    """``sprl.make_env``'s env: a context of the wrong size, with NaN, or outside the context
    space is a ConfigError naming the space, not the simulator's own error (or a NaN episode)."""

    def __init__(self, env: gym.Env, space: ContextSpace, name: str) -> None:
        super().__init__(env)
        self._space, self._name = space, name
        self._has_reset = False

    def step(self, action: Any):
        if not self._has_reset:  # gymnasium.make's OrderEnforcing rule, for make_env too
            raise gym.error.ResetNeeded(
                f"env '{self._name}': call reset() before step() (it sets the context)."
            )
        return self.env.step(action)

    def __getattr__(self, name: str) -> Any:
        # The env's own attributes (pick-and-place's cube_in_gripper(), stump tracks'
        # context) stay reachable as before this check wrapped it; gymnasium 1.x wrappers
        # no longer forward them.
        if name.startswith("_") or name == "env":  # "env": not set yet, in __init__
            raise AttributeError(name)
        return getattr(self.env, name)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        if options is not None and not isinstance(options, Mapping):
            raise ConfigError(
                f"reset(options={excerpt(options)}) of env '{self._name}': options is a "
                "mapping, e.g. {'context': c}."
            )
        context = (options or {}).get("context")
        if context is not None:
            space = self._space
            c = as_context(context, space.dim)
            if c is None or not space.contains(c.reshape(1, -1))[0]:
                raise ConfigError(
                    f"reset(options={{'context': {excerpt(context)}}}) of env '{self._name}': "
                    f"a context is {space.dim} finite numbers, {space.bounds_text()}."
                )
        out = self.env.reset(seed=seed, options=options)
        self._has_reset = True
        return out


# --------------------------------------------------------------------------- curricula


def _as_space(space: ContextSpace | Sequence[Any]) -> ContextSpace:
    if isinstance(space, ContextSpace):
        return space
    try:
        low, high = space
        low = np.asarray(low, dtype=float).reshape(-1)
        names = tuple(f"c{i}" for i in range(low.size))
        return ContextSpace(low, np.asarray(high, dtype=float), names)
    except (TypeError, ValueError) as exc:
        raise ConfigError(
            f"sprl.make_curriculum(space=...) expects a ContextSpace or a pair (low, high) of "
            f"bounds; {space!r} is neither ({exc})."
        ) from None


def _default_initial(space: ContextSpace) -> Callable[[str], Distribution]:
    """Without an env: uniform over the box for particle curricula, a Gaussian centred in the
    box with a quarter of each range as std for G-SPRL (as stump tracks does)."""

    def initial(family: str) -> Distribution:
        if family == "gaussian":
            std = (space.high - space.low) / 4.0
            centre = (space.low + space.high) / 2.0
            return Gaussian(centre, np.diag(std**2), space.low, space.high)
        return Uniform(space.low, space.high)

    return initial


def _check_context_args(
    where: str,
    env: Any,
    seed: Any,
    gamma: Any,
    *functions: Any,
) -> None:
    """What numpy or the first update would otherwise fail on, with a message naming it."""
    if env is not None and not isinstance(env, EnvPlugin):
        raise ConfigError(
            f"{where}(env={excerpt(env)}): env is a plugin name (e.g. 'point_mass') or an env "
            "plugin instance."
        )
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ConfigError(f"{where}(seed={excerpt(seed)}): a seed is an integer >= 0.")
    if gamma is not None and not is_discount(gamma):
        raise ConfigError(f"{where}(gamma={excerpt(gamma)}): gamma is a number in [0, 1].")
    names = ("value_fn", "policy_fn", "initial_obs_fn")
    for name, fn in zip(names, functions, strict=True):
        if fn is not None and not callable(fn):
            raise ConfigError(f"{where}({name}={excerpt(fn)}): {name} is a function or None.")


def curriculum_context(
    *,
    env: EnvPlugin | None = None,
    space: ContextSpace | Sequence[Any] | None = None,
    target: Distribution | str | None = None,
    initial: Distribution | Callable[[str], Distribution] | None = None,
    seed: int = 0,
    gamma: float | None = None,
    value_fn: Callable[[np.ndarray], np.ndarray] | None = None,
    policy_fn: Callable[[np.ndarray], np.ndarray] | None = None,
    initial_obs_fn: Callable[[np.ndarray, np.random.Generator], np.ndarray] | None = None,
    steps_per_iteration: int = 0,
    horizon: int | None = None,
    where: str = "sprl.make_curriculum",
) -> CurriculumContext:
    """The :class:`CurriculumContext` that :func:`make_curriculum` builds (its defaults).

    Shared with :func:`sprlcli.testing.make_curriculum_context`, so a plugin's tests see the
    same context a curriculum made from Python sees. ``horizon`` defaults to the env's;
    ``where`` names the caller in errors.
    """
    _check_context_args(where, env, seed, gamma, value_fn, policy_fn, initial_obs_fn)
    if space is not None:
        ctx_space = _as_space(space)
    elif env is not None:
        ctx_space = env.context_space
    else:
        raise ConfigError(f"{where} needs env=NAME or space=(low, high) to know the contexts.")
    if isinstance(target, str) or (target is None and env is not None):
        if env is None:
            raise ConfigError(f"target='{target}' names an env target; pass env=NAME too.")
        targets = env.targets()
        tname = target or type(env).default_target
        if tname not in targets:
            raise ConfigError(
                f"unknown target '{tname}' ({where} target=). Allowed: {', '.join(targets)}."
            )
        target = targets[tname]
    elif target is None:
        target = Uniform(ctx_space.low, ctx_space.high)
    if not isinstance(target, Distribution):
        raise ConfigError(
            f"{where}(target={excerpt(target)}): a target is a distribution (sprl.Uniform, "
            "sprl.Gaussian, ...) or the name of one of the env's targets."
        )
    if target.dim != ctx_space.dim:
        raise ConfigError(
            f"{where}(target=...): the target is {target.dim}-D but the contexts are "
            f"{ctx_space.dim}-D ({', '.join(ctx_space.names)})."
        )
    if isinstance(initial, Distribution):
        fixed = initial
        initial_fn: Callable[[str], Distribution] = lambda family: fixed  # noqa: E731
    elif initial is not None:
        initial_fn = initial
    else:
        initial_fn = env.initial_distribution if env else _default_initial(ctx_space)
    if horizon is None and env is not None:
        horizon = env.horizon
    return CurriculumContext(
        space=ctx_space,
        target=target,
        initial=initial_fn,
        rng=np.random.default_rng(seed),
        gamma=gamma if gamma is not None else (env.gamma if env else 0.99),
        value_fn=value_fn,
        policy_fn=policy_fn,
        initial_obs_fn=initial_obs_fn or (env.initial_observations if env else None),
        steps_per_iteration=steps_per_iteration,
        horizon=horizon,
    )


def make_curriculum(
    name: str,
    *,
    env: str | EnvPlugin | None = None,
    space: ContextSpace | Sequence[Any] | None = None,
    target: Distribution | str | None = None,
    initial: Distribution | Callable[[str], Distribution] | None = None,
    seed: int = 0,
    gamma: float | None = None,
    value_fn: Callable[[np.ndarray], np.ndarray] | None = None,
    policy_fn: Callable[[np.ndarray], np.ndarray] | None = None,
    initial_obs_fn: Callable[[np.ndarray, np.random.Generator], np.ndarray] | None = None,
    steps_per_iteration: int = 0,
    **params: Any,
):
    """The curriculum plugin ``name``, built with its :class:`CurriculumContext`.

    With ``env`` (a plugin name or instance) the space, target (its default, or the named
    one), initial distribution, gamma, ``initial_obs_fn`` and the paper's hyperparameters of
    that env are the defaults. Without it, ``space`` is required (a ``ContextSpace`` or
    ``(low, high)``), the target defaults to uniform over the box, the initial distribution to
    uniform (a centred Gaussian for G-SPRL) and gamma to 0.99. ``params`` override the
    curriculum's parameters. Curricula that need the agent's critic or policy (their
    ``requires``, e.g. PLR's ``value_fn``) refuse to build without them.
    """
    if not isinstance(name, str):
        raise ConfigError(f"sprl.make_curriculum({excerpt(name)}): the curriculum is its name.")
    plugin = env_plugin(env) if isinstance(env, str) else env
    if plugin is None and space is None:
        raise ConfigError(
            f"sprl.make_curriculum('{name}') needs env=NAME or space=(low, high) to know the "
            "contexts."
        )
    cls = registry.load("curricula", name)
    ctx = curriculum_context(
        env=plugin,
        space=space,
        target=target,
        initial=initial,
        seed=seed,
        gamma=gamma,
        value_fn=value_fn,
        policy_fn=policy_fn,
        initial_obs_fn=initial_obs_fn,
        steps_per_iteration=steps_per_iteration,
    )
    missing = [f for f in getattr(cls, "requires", ()) if getattr(ctx, f, None) is None]
    if missing:
        raise ConfigError(
            f"curriculum '{name}' needs {', '.join(missing)} (the agent's critic / policy as "
            f"functions of a batch of observations); pass "
            f"{', '.join(f'{m}=...' for m in missing)} to sprl.make_curriculum."
        )
    defaults = plugin.curriculum_defaults(name) if plugin else {}
    merged = cfgmod.deep_merge(defaults, params)
    valid = cfgmod.validate_params(
        "curricula", name, cls, merged, f"sprl.make_curriculum('{name}')"
    )
    with registry.building("curricula", name):
        return cls.from_params(valid, ctx)
