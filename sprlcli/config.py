"""The configuration of one training run: schema, overrides, and resolution.

A run is described by a :class:`RunConfig` built from (in increasing priority) the env
plugin's paper defaults, a YAML file (``--config``), the explicit CLI flags, and ``--set
dotted.path=value`` overrides. ``--set agent.learning_rate=1e-4`` is shorthand for
``agent.params.learning_rate``. Resolution loads the plugins, validates every parameter with
the plugin's own ``Params`` model and returns a fully explicit config, which is what the run
directory stores and what resume uses.
"""

from __future__ import annotations

import copy
import re
from collections.abc import Collection, Mapping
from pathlib import Path
from types import UnionType
from typing import Annotated, Any, Union, get_args, get_origin

import yaml
from pydantic import (
    AfterValidator,
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    ValidationError,
)

from sprlcli import registry
from sprlcli.api import Agent
from sprlcli.errors import ConfigError, did_you_mean, excerpt, reason
from sprlcli.limits import (
    MAX_EVAL_EPISODES,
    MAX_ITERATIONS,
    MAX_N_ENVS,
    MAX_STEPS_PER_ITERATION,
    MAX_THREADS,
)

# A config or spec holds a few hundred values; more after expanding YAML aliases is a bomb.
MAX_YAML_NODES = 100_000
# Device strings accepted without importing torch (anything else is checked by torch).
_COMMON_DEVICE = re.compile(r"auto|(cpu|cuda|mps|xpu)(:\d+)?")


def _not_bool(value: Any) -> Any:
    # pydantic's lax mode reads true as 1; `iterations: true` is a mistake, not one iteration.
    if isinstance(value, bool):
        raise ValueError(f"expected an integer, not the boolean {str(value).lower()}")
    return value


Int = Annotated[int, BeforeValidator(_not_bool)]
"""An int field that refuses booleans (and, as pydantic does, non-integral floats)."""


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class EnvSection(_Strict):
    name: str = "point_mass"
    target: str | None = Field(
        default=None, description="named target mu of the env; None: its default"
    )
    params: dict[str, Any] = Field(default_factory=dict)


class PluginSection(_Strict):
    name: str = "default"
    params: dict[str, Any] = Field(default_factory=dict)


def check_device(value: str) -> str:
    """``value`` if torch (or SB3's 'auto') accepts it as a device string, else ValueError."""
    if _COMMON_DEVICE.fullmatch(value):
        return value
    import torch  # only for unusual device strings: keeps config loading light

    try:
        torch.device(value)
    except (RuntimeError, ValueError):
        raise ValueError(
            f"unknown device {excerpt(value)}; use cpu, cuda, cuda:N, mps or auto"
        ) from None
    return value


def _known_loggers(value: Any) -> Any:
    from sprlcli.loggers import normalize  # lazy: loggers imports this module

    return normalize(value)


# The validation lives in the types, so the fields derived from TrainSection (train_fields)
# carry it too.
Device = Annotated[str, AfterValidator(check_device)]
Loggers = Annotated[list[str], BeforeValidator(_known_loggers)]
"""Logger names, ``csv`` first (a comma-separated string is accepted)."""


class TrainSection(_Strict):
    """A run's ``train`` section: its seed, budget and machinery (a reproduction spec's
    ``train`` and profiles derive their fields from it, :func:`train_fields`)."""

    seed: Int = Field(default=0, ge=0, description="root of the seed tree (numpy needs it >= 0)")
    iterations: Int = Field(default=200, ge=1, le=MAX_ITERATIONS)
    steps_per_iteration: Int | None = Field(
        default=None, ge=1, le=MAX_STEPS_PER_ITERATION, description="n_step; None: env default"
    )
    n_offset: Int | None = Field(default=None, ge=0, description="iterations without update")
    n_envs: Int | None = Field(
        default=None,
        ge=1,
        le=MAX_N_ENVS,
        description="envs stepped together; None: the agent's default_n_envs(n_step, horizon)",
    )
    eval_every: Int = Field(
        default=5, ge=0, description="iterations between evaluations (0: only last)"
    )
    eval_episodes: Int | None = Field(
        default=None, ge=1, le=MAX_EVAL_EPISODES, description="None: the env protocol's"
    )
    eval_targets: list[str] = Field(
        default_factory=list,
        description="further named targets of the env each evaluation also reports, as a run "
        "on that target would evaluate it (columns eval_<target>_<metric>)",
    )
    checkpoint_every: Int = Field(default=1, ge=1)
    threads: Int = Field(default=1, ge=1, le=MAX_THREADS, description="torch intra-op threads")
    device: Device = Field(
        default="cpu", description="torch device of the agent: cpu, cuda, cuda:N, auto"
    )
    loggers: Loggers = Field(
        default_factory=lambda: ["csv"],
        description="where metrics go: csv (metrics.csv, always written), tensorboard, wandb",
    )


def _without_none(annotation: Any) -> Any:
    """``X`` of ``X | None``; any other annotation as it is."""
    if get_origin(annotation) in (Union, UnionType):
        args = [a for a in get_args(annotation) if a is not type(None)]
        if len(args) == 1:
            return args[0]
    return annotation


def train_fields(
    *,
    pinned: Collection[str] = (),
    defaults: Mapping[str, Any] | None = None,
    optional: bool = False,
) -> dict[str, Any]:
    """TrainSection's fields but the seed, as ``pydantic.create_model`` takes them: the same
    types, bounds, validators and descriptions, so a reproduction spec's ``train`` and its
    profiles' overrides (:mod:`sprlcli.specs`) are checked exactly as a run config is.

    ``pinned`` fields lose their default (a spec must state them), ``defaults`` replace
    TrainSection's, and with ``optional`` every field defaults to None (not overridden).
    """
    defaults = defaults or {}
    out: dict[str, Any] = {}
    for name, f in TrainSection.model_fields.items():
        if name == "seed":  # a spec's seeds are a list of its own (and a profile's)
            continue
        kind = _without_none(f.annotation)
        typ = Annotated[(kind, *f.metadata)] if f.metadata else kind
        nullable = kind is not f.annotation
        if optional:
            out[name] = (typ | None, Field(None, description=f.description))
        elif name in pinned:
            out[name] = (typ, Field(description=f.description))
        else:
            if name in defaults:
                info = Field(defaults[name], description=f.description)
            elif f.default_factory is not None:
                info = Field(default_factory=f.default_factory, description=f.description)
            else:
                info = Field(f.default, description=f.description)
            out[name] = (typ | None if nullable else typ, info)
    return out


class AgentSection(_Strict):
    name: str | None = Field(
        default=None, description="agent plugin; None: the env's default agent"
    )
    params: dict[str, Any] = Field(default_factory=dict)


class RunConfig(_Strict):
    env: EnvSection = Field(default_factory=EnvSection)
    agent: AgentSection = Field(default_factory=AgentSection)
    curriculum: PluginSection = Field(default_factory=lambda: PluginSection(name="default"))
    train: TrainSection = Field(default_factory=TrainSection)


def yaml_path(loc: tuple[Any, ...], prefix: str = "") -> str:
    """A pydantic error location as YAML spells it: ``claims[0].kind``, after ``prefix``."""
    out = prefix
    for p in loc:
        out += f"[{p}]" if isinstance(p, int) else (f".{p}" if out else str(p))
    return out or "(top level)"


def model_at(model: type[BaseModel], loc: tuple[Any, ...]) -> type[BaseModel] | None:
    """The pydantic model that holds the field at ``loc`` below ``model`` (None: not a model)."""
    ann: Any = model
    for p in loc:
        if isinstance(ann, type) and issubclass(ann, BaseModel):
            field = ann.model_fields.get(str(p))
            if field is None:
                return None
            ann = field.annotation
            continue
        origin = get_origin(ann)
        args = [a for a in get_args(ann) if a is not type(None)]
        if origin in (list, dict) and args:
            ann = args[-1]
        elif args:  # Optional[X]
            ann = args[0]
            if get_origin(ann) in (list, dict):
                ann = get_args(ann)[-1]
        else:
            return None
    return ann if isinstance(ann, type) and issubclass(ann, BaseModel) else None


def format_validation(
    exc: ValidationError, model: type[BaseModel], prefix: str = "", noun: str = "key"
) -> str:
    """Every error of ``exc`` (raised validating ``model``), '; '-joined, for one paragraph.

    Each names its YAML path (after ``prefix``) and what is wrong: an unknown ``noun`` gets
    "did you mean" and the allowed names, a missing one says so, and the bad value is quoted
    (bounded) unless the message already quotes it or it is a whole mapping. Run configs,
    plugin parameters and reproduction specs all report through this.
    """
    parts = []
    for err in exc.errors():
        loc = tuple(err["loc"])
        msg = err["msg"].removeprefix("Value error, ")
        if err["type"] == "extra_forbidden":
            holder = model_at(model, loc[:-1])
            allowed = list(holder.model_fields) if holder is not None else None
            msg = f"unknown {noun}" + did_you_mean(loc[-1], allowed or [], clause=True)
            if allowed is not None:
                end = "" if msg.endswith("?") else "."
                msg += f"{end} Allowed: {', '.join(allowed) or 'none'}"
        elif err["type"] == "missing":
            msg = f"required {noun} missing"
        elif "input" in err and not isinstance(err["input"], dict):
            quoted = excerpt(err["input"])
            if quoted not in msg:
                msg += f" (got {quoted})"
        parts.append(f"{yaml_path(loc, prefix)}: {msg}")
    return "; ".join(parts)


class _DuplicateKey(Exception):
    """A mapping names one key twice (plain Exception: parse_set's YAMLError fallback must not
    swallow it)."""

    def __init__(self, key: Any, line: int) -> None:
        super().__init__(key, line)
        self.key, self.line = key, line


class _ConfigLoader(yaml.SafeLoader):
    """SafeLoader that refuses duplicate keys, which plain YAML resolves silently (last wins)."""

    def construct_mapping(self, node: yaml.MappingNode, deep: bool = False) -> dict:
        seen: set[Any] = set()
        for key_node, _ in node.value:
            if key_node.tag == "tag:yaml.org,2002:merge":  # '<<': explicit keys may override
                continue
            key = self.construct_object(key_node, deep=True)
            try:
                duplicate = key in seen
            except TypeError:  # unhashable: the SafeLoader names that error itself
                break
            if duplicate:
                raise _DuplicateKey(key, key_node.start_mark.line + 1)
            seen.add(key)
        return super().construct_mapping(node, deep=deep)


_ConfigLoader.add_constructor(
    yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _ConfigLoader.construct_mapping
)


def expanded_size(data: Any, limit: int = MAX_YAML_NODES) -> int:
    """Values in ``data`` counting every alias as a full copy; stops counting past ``limit``.

    YAML aliases share one object, so a 1 KB file can describe 10^9 values ("billion
    laughs"): loading it is cheap but anything that walks it (validation, a dump, an error
    message) is not. Shared containers are counted once per use, in time linear in the
    number of distinct containers; a recursive structure counts as over the limit.
    """
    sizes: dict[int, int] = {}

    def size(obj: Any) -> int:
        if not isinstance(obj, (dict, list)):
            return 1
        key = id(obj)
        if key in sizes:
            return sizes[key]
        sizes[key] = limit + 1  # seen again before it is finished: a cycle
        items = [*obj.keys(), *obj.values()] if isinstance(obj, dict) else obj
        total = 1
        for item in items:
            total += size(item)
            if total > limit:
                break
        sizes[key] = total
        return total

    return size(data)


def parse_yaml(text: str, where: str) -> Any:
    """YAML text to Python values; duplicate keys and alias bombs are ConfigErrors.

    Other YAML syntax errors propagate as :class:`yaml.YAMLError` for the caller to place.
    """
    try:
        data = yaml.load(text, Loader=_ConfigLoader)  # noqa: S506 - a SafeLoader subclass
    except _DuplicateKey as exc:
        raise ConfigError(
            f"duplicate key {excerpt(exc.key)} in {where} at line {exc.line}: YAML would keep "
            "only the last value. Give each key once."
        ) from None
    except RecursionError:
        raise ConfigError(f"{where} is nested too deeply to be a configuration.") from None
    try:
        too_big = expanded_size(data) > MAX_YAML_NODES
    except RecursionError:
        too_big = True
    if too_big:
        raise ConfigError(
            f"{where} expands to more than {MAX_YAML_NODES:,} values (YAML anchors and aliases "
            "that repeat each other); a configuration is far smaller. Remove the aliases."
        )
    return data


def load_yaml(path: Path, what: str = "config file") -> dict[str, Any]:
    """A YAML file holding a mapping; every problem is a ConfigError naming ``path`` (as
    ``what`` where it is missing or a folder)."""
    path = Path(path)
    if not path.exists():
        raise ConfigError(f"{what} {path} does not exist.")
    if path.is_dir():
        raise ConfigError(f"{what} {path} is a directory, not a YAML file.")
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(
            f"{path} is not UTF-8 text (byte {exc.start} is 0x{exc.object[exc.start]:02x}); "
            "YAML files must be UTF-8."
        ) from None
    except OSError as exc:
        raise ConfigError(f"{path} cannot be read ({exc.strerror or exc}).") from None
    try:
        data = parse_yaml(text, str(path))
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        at = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        raise ConfigError(
            f"malformed YAML in {path}{at}: {getattr(exc, 'problem', None) or reason(exc)}."
        ) from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(
            f"{path} must hold a mapping at the top level, not {type(data).__name__}."
        )
    return data


def parse_set(item: str) -> tuple[list[str], Any]:
    """``a.b.c=value`` -> (['a', 'b', 'c'], parsed value); values are parsed as YAML."""
    if "=" not in item:
        raise ConfigError(f"--set expects PATH=VALUE, got '{item}'.")
    key, raw = item.split("=", 1)
    path = [p for p in key.strip().split(".") if p]
    if not path:
        raise ConfigError(f"--set '{item}' has an empty path.")
    try:
        value = parse_yaml(raw, f"--set {key.strip()}") if raw.strip() else ""
    except yaml.YAMLError:
        value = raw
    if isinstance(value, str):
        # YAML 1.1 reads '1e-4' as a string; users mean a number.
        try:
            value = float(value)
        except ValueError:
            pass
    return path, value


_PLUGIN_SECTIONS = ("env", "agent", "curriculum")


def apply_set(data: dict[str, Any], path: list[str], value: Any) -> None:
    """Set ``value`` at ``path``; ``agent.x`` means ``agent.params.x`` for plugin sections."""
    if path[0] in _PLUGIN_SECTIONS and len(path) >= 2:
        if path[1] not in ("name", "params", "target"):
            path = [path[0], "params", *path[1:]]
    node = data
    for p in path[:-1]:
        nxt = node.get(p)
        if nxt is None:
            nxt = node[p] = {}
        if not isinstance(nxt, dict):
            raise ConfigError(f"--set {'.'.join(path)}: '{p}' is not a section.")
        node = nxt
    node[path[-1]] = value


def build_raw(
    file_data: dict[str, Any] | None,
    flags: dict[str, Any],
    sets: list[str],
    where: str = "the config file",
) -> dict[str, Any]:
    """Merge file, flags (dotted paths -> value, None = not given) and --set items.

    A file section that is not a mapping is the file's error (``where`` names it), not that of
    the flag that would be set inside it."""
    data = dict(file_data or {})
    for section, value in data.items():
        if section not in RunConfig.model_fields or value is None:
            continue
        if not isinstance(value, Mapping):
            raise ConfigError(
                f"invalid configuration in {where}: {section}: expected a section of keys "
                f"(e.g. {section}: {{...}}), got {excerpt(value)}."
            )
        data[section] = dict(value)  # a Mapping that is not a dict (a Hydra DictConfig)
    data = copy.deepcopy(data)
    for dotted, value in flags.items():
        if value is not None:
            apply_set(data, dotted.split("."), value)
    for item in sets:
        apply_set(data, *parse_set(item))
    return data


def validate(data: dict[str, Any], where: str) -> RunConfig:
    try:
        return RunConfig.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(
            f"invalid configuration in {where}: {format_validation(exc, RunConfig)}."
        ) from None


def validate_params(
    kind: str, name: str, cls: registry.PluginClass, params: dict, where: str
) -> dict:
    section = registry.KIND_SINGULAR[kind]
    try:
        model = cls.Params.model_validate(params)
    except ValidationError as exc:
        errors = format_validation(exc, cls.Params, prefix=f"{section}.params", noun="parameter")
        raise ConfigError(
            f"invalid parameters for {section} '{name}' in {where}: {errors}."
        ) from None
    dumped = model.model_dump(mode="json")
    dumped.update(model.model_extra or {})
    return dumped


def deep_merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = copy.deepcopy(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = deep_merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


def resolve(cfg: RunConfig, where: str) -> RunConfig:
    """Fill every default from the plugins and validate all plugin parameters.

    The result is explicit: env target, agent name, n_step and n_offset are set, and the
    agent / curriculum params hold the env's paper defaults under the user's values.
    """
    env_cls = registry.load("envs", cfg.env.name)
    env_params = validate_params("envs", cfg.env.name, env_cls, cfg.env.params, where)
    with registry.building("envs", cfg.env.name):
        env = env_cls.from_params(env_params)
    targets = env.targets()
    target = cfg.env.target or env_cls.default_target
    if target not in targets:
        raise ConfigError(
            f"unknown target '{target}' for env '{cfg.env.name}' (env.target in {where})."
            f"{did_you_mean(target, targets)} Allowed: {', '.join(targets)}."
        )
    _check_eval_targets(cfg.train.eval_targets, target, targets, env, cfg.env.name, where)
    agent_name = cfg.agent.name or env_cls.default_agent
    if not agent_name:
        raise ConfigError(
            f"env '{cfg.env.name}' names no default agent (EnvPlugin.default_agent) and "
            f"{where} names none: give agent.name (--agent)."
        )
    agent_cls = registry.load("agents", agent_name)
    agent_params = deep_merge(env.agent_defaults(agent_name), cfg.agent.params)
    agent_params = validate_params("agents", agent_name, agent_cls, agent_params, where)
    cur_cls = registry.load("curricula", cfg.curriculum.name)
    cur_params = deep_merge(env.curriculum_defaults(cfg.curriculum.name), cfg.curriculum.params)
    cur_params = validate_params("curricula", cfg.curriculum.name, cur_cls, cur_params, where)
    n_step = cfg.train.steps_per_iteration or env_cls.n_step
    n_envs = cfg.train.n_envs or agent_cls.default_n_envs(n_step, env_cls.horizon)
    train = cfg.train.model_copy(
        update={
            "steps_per_iteration": n_step,
            "n_envs": n_envs,
            "n_offset": env_cls.n_offset if cfg.train.n_offset is None else cfg.train.n_offset,
            "eval_episodes": cfg.train.eval_episodes or env.evaluation().episodes,
        }
    )
    _check_iteration(n_step, n_envs, agent_cls, agent_name, agent_params, where)
    train = train.model_copy(update={"device": resolve_device(train.device, where)})
    from sprlcli.loggers import check_available

    check_available(train.loggers, where)
    return RunConfig(
        env=EnvSection(name=cfg.env.name, target=target, params=env_params),
        agent=AgentSection(name=agent_name, params=agent_params),
        curriculum=PluginSection(name=cfg.curriculum.name, params=cur_params),
        train=train,
    )


def protocol_extra_targets(cfg: RunConfig) -> tuple[str, ...]:
    """The targets every evaluation of ``cfg``'s env reports beyond the run's own (its
    protocol's ``extra_targets``); builds the env."""
    env_cls = registry.load("envs", cfg.env.name)
    with registry.building("envs", cfg.env.name):
        return tuple(env_cls.from_params(cfg.env.params).evaluation().extra_targets)


def _check_eval_targets(
    names: list[str], target: str, targets: Mapping[str, Any], env: Any, env_name: str, where: str
) -> None:
    """``train.eval_targets`` name other targets of the env, once each, none evaluated already
    (the run's own target and the env protocol's extra targets are on every evaluation)."""
    extras = env.evaluation().extra_targets
    for name in names:
        if name not in targets:
            raise ConfigError(
                f"train.eval_targets in {where}: env '{env_name}' has no target "
                f"{excerpt(name)}.{did_you_mean(name, targets)} Allowed: {', '.join(targets)}."
            )
        why = ""
        if name == target:
            why = "is the run's own target"
        elif names.count(name) > 1:
            why = "is named twice"
        elif name in extras:
            why = f"is evaluated on every run of env '{env_name}' already (its extra targets)"
        if why:
            raise ConfigError(
                f"train.eval_targets in {where}: '{name}' {why}; name each further target once."
            )


def _check_iteration(
    n_step: int, n_envs: int, agent_cls: type[Agent], agent_name: str, params: dict, where: str
) -> None:
    """One iteration is exactly n_step env steps: all envs advance equally (checked here), and
    the agent's own settings must fit that too (its ``validate_iteration``, e.g. PPO's one
    rollout per iteration)."""
    if n_step % n_envs:
        fits = [k for k in (1, 2, 4, 8, 16, 32) if n_step % k == 0 and k <= n_step]
        raise ConfigError(
            f"train.steps_per_iteration={n_step} is not a multiple of train.n_envs={n_envs} "
            f"(in {where}): every iteration advances all envs by the same number of steps. "
            f"n_envs that fit: {', '.join(map(str, fits))}."
        )
    try:
        agent_cls.validate_iteration(params, n_step, n_envs)
    except ValueError as exc:
        raise ConfigError(f"agent '{agent_name}' in {where}: {exc}") from None


def resolve_device(device: str, where: str) -> str:
    """The torch device a run asks for, checked to exist here; ``auto`` becomes cuda or cpu.

    SB3 silently falls back to the CPU when CUDA is missing, and the run would then record
    a device it never used; asking for an absent device is an error instead.
    """
    import torch

    if device == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    try:
        dev = torch.device(device)
    except (RuntimeError, ValueError):
        raise ConfigError(
            f"train.device={device!r} (in {where}) is not a torch device; use cpu, cuda, "
            "cuda:N or auto."
        ) from None
    if dev.type == "cuda":
        count = torch.cuda.device_count() if torch.cuda.is_available() else 0
        if count == 0:
            raise ConfigError(
                f"train.device={device!r} (in {where}), but torch {torch.__version__} sees no "
                "CUDA device on this machine; use --device cpu (or auto)."
            )
        # Read from the text: torch keeps the index in 8 bits, so cuda:999 has index -25.
        index = int(device.rsplit(":", 1)[1]) if ":" in device else None
        if index is not None and index >= count:
            raise ConfigError(
                f"train.device={device!r} (in {where}), but this machine has {count} CUDA "
                f"device(s): cuda:0 .. cuda:{count - 1}."
            )
    elif dev.type == "mps" and not torch.backends.mps.is_available():
        raise ConfigError(f"train.device={device!r} (in {where}), but MPS is not available here.")
    return device


def to_yaml(cfg: RunConfig) -> str:
    return yaml.safe_dump(cfg.model_dump(mode="json"), sort_keys=False)


def trained_settings(cfg: RunConfig) -> dict[str, Any]:
    """What a run's checkpoints were trained with, as a resume compares it to config.yaml:
    the resolved config without what a resume may change (``train.iterations``, extended by
    ``--iterations``; ``train.device``, by ``--device``) and without where metrics are
    mirrored (``train.loggers``), which changes no result."""
    data = cfg.model_dump(mode="json")
    for key in ("iterations", "device", "loggers"):
        data["train"].pop(key, None)
    if not data["train"].get("eval_targets"):
        # Runs trained before the field existed resume without a note about it.
        data["train"].pop("eval_targets", None)
    return data


def _flat(d: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """``{"a.b": value}`` for nested mappings (an empty one has nothing to compare)."""
    out: dict[str, Any] = {}
    for k, v in d.items():
        if isinstance(v, Mapping):
            out.update(_flat(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def settings_drift(
    trained: Mapping[str, Any], now: Mapping[str, Any], missing_ok: bool = False
) -> list[str]:
    """``key: trained -> now`` for each dotted key of ``trained`` that ``now`` lacks or sets
    otherwise. Keys only ``now`` has are fields added since the run was trained: not drift
    (:func:`settings_added` lists them). With ``missing_ok`` a key ``now`` lacks is not drift
    either: ``now`` is a stored config that a resume under a newer sprl (whose plugins gained
    parameters) did not rewrite."""
    old, new = _flat(trained), _flat(now)
    return [
        f"{k}: {excerpt(v)} -> {excerpt(new[k]) if k in new else '(missing)'}"
        for k, v in old.items()
        if (k not in new and not missing_ok) or (k in new and new[k] != v)
    ]


def settings_added(trained: Mapping[str, Any], now: Mapping[str, Any]) -> list[str]:
    """``key=value`` for each dotted key of ``now`` that ``trained`` lacks: a parameter the
    run's plugins gained since it was trained (at its default), or one added to config.yaml."""
    old = _flat(trained)
    return [f"{k}={excerpt(v)}" for k, v in _flat(now).items() if k not in old]
