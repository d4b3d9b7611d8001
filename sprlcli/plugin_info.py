"""What ``sprl plugins show NAME`` prints: a plugin's parameters and, for an env, its targets
and paper defaults, so parameter names are discoverable without a typo's "did you mean".

Parameters come from the plugin's pydantic ``Params`` (name, type, default, description;
nested models are flattened to dotted names, as ``--set`` spells them). A ``Params`` that
accepts more keys than it declares (SB3's agents take every constructor keyword) may list
them with a classmethod ``extra_parameters()`` returning the same dicts.
"""

from __future__ import annotations

import inspect
import types
import typing
from typing import TYPE_CHECKING, Any, cast

import numpy as np
from pydantic import BaseModel
from pydantic_core import PydanticUndefined

from sprlcli import registry

if TYPE_CHECKING:
    from sprlcli.api import EnvPlugin

MAX_LISTED = 6  # array values longer than this are shown by shape only


def describe(name: str) -> list[dict[str, Any]]:
    """Every installed plugin called ``name`` (one per kind), as JSON-ready dicts.

    Raises ``PluginError`` (with "did you mean") when no plugin has that name.
    """
    return [describe_one(info.kind, info.name) for info in registry.named(name)]


def describe_one(kind: str, name: str) -> dict[str, Any]:
    info = registry.find(kind, name)
    # registry.load checked the contract of the kind: every kind declares Params.
    cls = registry.load(kind, name)
    out: dict[str, Any] = {
        "kind": registry.KIND_SINGULAR[kind],
        "name": name,
        "entry_point": info.value,
        "distribution": f"{info.distribution} {info.version}",
        "summary": summary(cls),
        "set_prefix": f"{registry.KIND_SINGULAR[kind]}.",
        "parameters": parameters(cls.Params),
    }
    if kind == "envs":
        with registry.building(kind, name):  # describing builds the env with its defaults
            out.update(describe_env(cast("type[EnvPlugin]", cls)))
    if kind == "curricula":
        # False: sprl reproduce trains one run per seed for all targets (shared runs).
        from sprlcli.api import target_free

        out["uses_target"] = not target_free(cls)
    return out


def summary(cls: type) -> str:
    """The first paragraph of a class's docstring, on one line."""
    doc = inspect.getdoc(cls) or ""
    return " ".join(doc.split("\n\n")[0].split())


def parameters(model: type[BaseModel], prefix: str = "") -> list[dict[str, Any]]:
    """``[{name, type, default, description, required}]`` of a pydantic model, flattened."""
    rows: list[dict[str, Any]] = []
    for field_name, field in model.model_fields.items():
        ann = field.annotation
        if inspect.isclass(ann) and issubclass(ann, BaseModel):
            rows.extend(parameters(ann, f"{prefix}{field_name}."))
            continue
        required = field.is_required()
        if field.default_factory is not None:
            default = field.get_default(call_default_factory=True, validated_data={})
        elif field.default is PydanticUndefined:
            default = None
        else:
            default = field.default
        rows.append(
            {
                "name": prefix + field_name,
                "type": type_name(ann),
                "default": None if required else plain(default),
                "required": required,
                "description": field.description or "",
            }
        )
    extra = getattr(model, "extra_parameters", None)
    if callable(extra):
        known = {r["name"] for r in rows}
        rows.extend(r for r in extra() if r["name"] not in known)
    return rows


def type_name(ann: Any) -> str:
    """A readable type: ``int``, ``float | None``, ``Literal['a', 'b']``, ``list[float]``.

    Constraints (``Annotated[int, Gt(0)]``, i.e. ``PositiveInt``) show as their base type, as
    a ``Field(ge=...)`` does; the description says the rest.
    """
    if ann is None or ann is type(None):
        return "None"
    origin, args = typing.get_origin(ann), typing.get_args(ann)
    if origin is typing.Annotated:
        return type_name(args[0])
    if origin is typing.Union or origin is types.UnionType:
        return " | ".join(type_name(a) for a in args)
    if origin is typing.Literal:
        return f"Literal[{', '.join(repr(a) for a in args)}]"
    if origin is not None and args:
        return (
            f"{getattr(origin, '__name__', type_name(origin))}[{', '.join(map(type_name, args))}]"
        )
    if inspect.isclass(ann):
        return ann.__name__
    return str(ann).replace("typing.", "").replace("NoneType", "None")


def plain(value: Any) -> Any:
    """A value as JSON / YAML would show it (models dumped, arrays listed or summarised)."""
    from sprlcli.contexts import Distribution

    if isinstance(value, BaseModel):
        return value.model_dump(mode="json")
    if isinstance(value, Distribution):  # e.g. a mixture's components
        return describe_distribution(value)
    if isinstance(value, np.ndarray):
        if value.size <= MAX_LISTED:
            return np.round(value.astype(float), 6).tolist()
        return f"array of shape {tuple(value.shape)}"
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, dict):
        return {str(k): plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [plain(v) for v in value]
    if isinstance(value, (str, int, float, bool)) or value is None:
        return value
    return repr(value)


def describe_distribution(dist: Any) -> dict[str, Any]:
    """A target distribution: its class and public attributes (arrays summarised)."""
    attrs = {k: plain(v) for k, v in vars(dist).items() if not k.startswith("_")}
    return {"type": type(dist).__name__, **attrs}


def describe_env(cls: type[EnvPlugin]) -> dict[str, Any]:
    """Targets, budget defaults, context space, evaluation and per-plugin paper defaults."""
    env = cls.from_params()
    space = env.context_space
    protocol = env.evaluation()
    agents = [info.name for info in registry.list_plugins("agents")]
    curricula = [info.name for info in registry.list_plugins("curricula")]
    return {
        "context_space": {
            "names": list(space.names),
            "low": plain(space.low),
            "high": plain(space.high),
        },
        "targets": {n: describe_distribution(d) for n, d in env.targets().items()},
        "defaults": {
            "target": cls.default_target,
            "agent": cls.default_agent,
            "steps_per_iteration": cls.n_step,
            "n_offset": cls.n_offset,
            "horizon": cls.horizon,
            "gamma": cls.gamma,
            "eval_episodes": protocol.episodes,
            "eval_deterministic": protocol.deterministic,
            "eval_extra_targets": list(protocol.extra_targets),
        },
        # The env's paper hyperparameters, which a run's resolved config fills in.
        "agent_defaults": {a: plain(d) for a in agents if (d := env.agent_defaults(a))},
        "curriculum_defaults": {
            c: plain(d) for c in curricula if (d := env.curriculum_defaults(c))
        },
    }
