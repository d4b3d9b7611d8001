"""Plugin discovery through the entry-point groups ``sprl.envs``, ``sprl.agents`` and
``sprl.curricula``.

Listing reads only distribution metadata (nothing is imported). Loading imports one entry
point, then checks its contract: the class derives from the kind's ABC in
:mod:`sprlcli.api`, declares ``api_version == API_VERSION`` (or a deprecated version, which
loads with a :class:`PluginDeprecationWarning`) and a pydantic ``Params``, and implements
every abstract member. The built-ins are found the same way as third-party plugins: through
the entry points of the installed ``sprl`` distribution.
"""

from __future__ import annotations

import importlib.metadata as md
import inspect
import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from functools import cache
from typing import Literal, TypeAlias, overload

from pydantic import BaseModel

from sprlcli.api import (
    API_VERSION,
    DEPRECATED_API_VERSIONS,
    PLUGIN_KINDS,
    Agent,
    Curriculum,
    EnvPlugin,
    PluginParams,
)
from sprlcli.errors import (
    ConfigError,
    OutOfMemory,
    PluginError,
    SprlError,
    did_you_mean,
    reason,
)

GROUPS = {kind: f"sprl.{kind}" for kind in PLUGIN_KINDS}
_NOTICES_SHOWN: dict = {}  # warnings' own bookkeeping of the deprecation notices shown
KIND_SINGULAR = {"envs": "env", "agents": "agent", "curricula": "curriculum"}

# What load() returns for a kind known only at run time: a class of one of the three ABCs.
PluginClass: TypeAlias = type[EnvPlugin] | type[Agent] | type[Curriculum[PluginParams]]


class PluginDeprecationWarning(FutureWarning):
    """A plugin written for an older plugin API that this sprl still loads.

    A ``FutureWarning``, not a ``DeprecationWarning``: Python shows it by default, and the
    person who sees it (a user of the plugin) is not the one who wrote the code it names.
    """


@dataclass(frozen=True)
class PluginInfo:
    """One entry point, as listed from metadata."""

    kind: str
    name: str
    value: str
    distribution: str
    version: str

    @property
    def group(self) -> str:
        return GROUPS[self.kind]

    def describe(self) -> str:
        return (
            f"{KIND_SINGULAR[self.kind]} '{self.name}' (group {self.group}, entry point "
            f"'{self.value}', distribution {self.distribution} {self.version})"
        )


def _kind(kind: str) -> str:
    if kind not in GROUPS:
        raise PluginError(f"unknown plugin kind '{kind}'; allowed: {', '.join(GROUPS)}")
    return kind


@cache
def list_plugins(kind: str) -> tuple[PluginInfo, ...]:
    """All entry points of a kind, de-duplicated (editable installs may list them twice).

    When two distributions register the same name, the first one found wins and a warning
    names both.
    """
    found: dict[str, PluginInfo] = {}
    for ep in md.entry_points(group=GROUPS[_kind(kind)]):
        dist = getattr(ep, "dist", None)
        info = PluginInfo(
            kind=kind,
            name=ep.name,
            value=ep.value,
            distribution=dist.metadata["Name"] if dist is not None else "?",
            version=dist.version if dist is not None else "?",
        )
        prev = found.get(ep.name)
        if prev is None:
            found[ep.name] = info
        elif (prev.value, prev.distribution) != (info.value, info.distribution):
            warnings.warn(f"{info.describe()} is shadowed by {prev.describe()}", stacklevel=2)
    return tuple(sorted(found.values(), key=lambda i: i.name))


def find(kind: str, name: str) -> PluginInfo:
    """The entry point ``name`` of ``kind``, or a PluginError with "did you mean"."""
    plugins = list_plugins(kind)
    for info in plugins:
        if info.name == name:
            return info
    names = [p.name for p in plugins]
    raise PluginError(
        f"unknown {KIND_SINGULAR[kind]} '{name}' (entry-point group {GROUPS[kind]})."
        f"{did_you_mean(name, names)} Installed: {', '.join(names) or 'none'}. "
        "`sprl plugins list` shows all plugins."
    )


def named(name: str) -> list[PluginInfo]:
    """Every installed plugin called ``name`` (one per kind at most), or a PluginError with
    "did you mean" when no group has one."""
    every = [info for kind in GROUPS for info in list_plugins(kind)]
    found = [info for info in every if info.name == name]
    if not found:
        raise PluginError(
            f"no plugin named '{name}' in any group ({', '.join(GROUPS.values())})."
            f"{did_you_mean(name, [info.name for info in every])} `sprl plugins list` shows "
            "all plugins."
        )
    return found


def check_contract(kind: str, obj: object) -> None:
    """Raise ``TypeError`` / ``ValueError`` describing how ``obj`` violates its contract."""
    base = PLUGIN_KINDS[kind]
    if not (inspect.isclass(obj) and issubclass(obj, base)):
        raise TypeError(f"expected a subclass of sprlcli.api.{base.__name__}, got {obj!r}")
    version = getattr(obj, "api_version", None)
    if version != API_VERSION and version not in DEPRECATED_API_VERSIONS:
        raise ValueError(
            f"it declares api_version={version!r} but this sprl provides api_version={API_VERSION}"
        )
    params = getattr(obj, "Params", None)
    if not (inspect.isclass(params) and issubclass(params, BaseModel)):
        raise TypeError("its Params is not a pydantic model")
    missing = sorted(getattr(obj, "__abstractmethods__", ()))
    if missing:
        raise TypeError(f"it does not implement {', '.join(missing)}")


@overload
def load(kind: Literal["envs"], name: str) -> type[EnvPlugin]: ...
@overload
def load(kind: Literal["agents"], name: str) -> type[Agent]: ...
@overload
def load(kind: Literal["curricula"], name: str) -> type[Curriculum[PluginParams]]: ...
@overload
def load(kind: str, name: str) -> PluginClass: ...
def load(kind: str, name: str) -> PluginClass:
    """Import and validate the plugin ``name``; every failure is a PluginError (exit 4)."""
    info = find(kind, name)
    ep = md.EntryPoint(name=info.name, value=info.value, group=info.group)
    try:
        obj = ep.load()
    except Exception as exc:  # any import-time failure of third-party code
        raise PluginError(f"cannot load {info.describe()}: {type(exc).__name__}: {exc}") from exc
    try:
        check_contract(kind, obj)
    except (TypeError, ValueError) as exc:
        raise PluginError(f"{info.describe()} breaks the plugin contract: {exc}") from exc
    version = getattr(obj, "api_version", API_VERSION)
    if version != API_VERSION:
        # Line 0 of no source file: Python prints the notice as one line, without a source
        # line of sprl's that would tell the user nothing. The registry dict makes Python's
        # default filter show it once per plugin and process, however often it is loaded.
        warnings.warn_explicit(
            f"{info.describe()} is written for plugin API version {version}; it still loads, "
            f"but its author should move it to version {API_VERSION} (docs/plugins.md, "
            f"'From version 1').",
            PluginDeprecationWarning,
            filename="sprl",
            lineno=0,
            module=__name__,
            registry=_NOTICES_SHOWN,
        )
    return obj


@contextmanager
def building(kind: str, name: str) -> Iterator[None]:
    """Name the plugin in what fails while a loaded plugin builds (its constructor,
    ``from_params``, an env's ``make_batch``).

    A ``ValueError`` is the plugin refusing its parameters: a ConfigError (exit 3). Running
    out of memory (host or GPU) is the machine's limit, not a bug: an OutOfMemory (exit 1)
    that says so. Any other exception is a fault in the plugin's code: a PluginError (exit 4) that
    names its entry point and distribution, so the user knows whose code to look at
    (``--debug`` shows the traceback). sprl's own errors pass through.
    """
    try:
        yield
    except SprlError:
        raise
    except ValueError as exc:
        raise ConfigError(
            f"{KIND_SINGULAR[kind]} '{name}' cannot be built from its parameters: {reason(exc)}."
        ) from exc
    except ImportError as exc:  # the plugin's code is fine; this machine lacks a package
        missing = f"'{exc.name}'" if getattr(exc, "name", None) else "a module"
        raise PluginError(
            f"{find(kind, name).describe()} needs {missing}, which cannot be imported here: "
            f"{reason(exc)}. Install the package it names (the plugin's documentation lists "
            "its extras)."
        ) from exc
    except Exception as exc:
        if out_of_memory(exc):  # the machine's limit, not the plugin's fault
            raise OutOfMemory(
                f"{KIND_SINGULAR[kind]} '{name}' ran out of memory while it was being built: "
                f"{type(exc).__name__}: {reason(exc)}. Free memory, or use fewer envs "
                "(--n-envs) or another device (--device)."
            ) from exc
        raise PluginError(
            f"{find(kind, name).describe()} failed while it was being built: "
            f"{type(exc).__name__}: {reason(exc)}. This is a fault in the plugin's "
            "code; rerun with --debug for the traceback."
        ) from exc


def out_of_memory(exc: BaseException) -> bool:
    """Whether ``exc`` is an allocation failure: Python's MemoryError, torch's
    ``OutOfMemoryError`` (CUDA, by its name, so torch need not be imported), or a library's
    RuntimeError saying "out of memory" (older torch, MPS, MuJoCo)."""
    if isinstance(exc, MemoryError) or type(exc).__name__ == "OutOfMemoryError":
        return True
    return isinstance(exc, RuntimeError) and "out of memory" in reason(exc).lower()


# The env plugins' tables of paper hyperparameters, and the plugin kind their keys name.
ENV_TABLES = {"agent_table": "agents", "curriculum_table": "curricula"}


def env_table_problems(env_cls: type, env_name: str | None = None) -> list[str]:
    """What is wrong with an env's ``agent_table`` / ``curriculum_table`` given the installed
    agents and curricula.

    A key that names no installed plugin (a typo, most often) would silently give that plugin
    no paper defaults, and a parameter its ``Params`` does not have would fail only when a run
    starts: both are reported, with "did you mean". Fields a table leaves out are not its
    problem (the user's config may give them).
    """
    from pydantic import ValidationError

    from sprlcli.config import validate_params  # config imports this module
    from sprlcli.errors import ConfigError

    label = env_name or env_cls.__name__
    problems: list[str] = []
    for attr, kind in ENV_TABLES.items():
        for key, entry in getattr(env_cls, attr, {}).items():
            where = f"env '{label}' {attr}['{key}']"
            try:
                find(kind, key)
            except PluginError as exc:  # unknown, with "did you mean"
                problems.append(f"{where}: {exc.message}")
                continue
            try:
                cls = load(kind, key)
            except PluginError:
                continue  # a broken plugin is reported as that plugin's own failure
            if not isinstance(entry, dict):
                problems.append(f"{where} is a {type(entry).__name__}, not a dict of parameters")
                continue
            try:
                cls.Params.model_validate(entry)
            except ValidationError as exc:
                if all(err["type"] == "missing" for err in exc.errors()):
                    continue
                try:
                    validate_params(kind, key, cls, entry, where)
                except ConfigError as formatted:
                    problems.append(formatted.message)
    return problems


@dataclass(frozen=True)
class CheckResult:
    info: PluginInfo
    ok: bool
    error: str | None = None


def check(kind: str | None = None, name: str | None = None) -> list[CheckResult]:
    """Load and validate plugins (all, one kind, or one name across kinds).

    An env's ``agent_table`` and ``curriculum_table`` are cross-checked against the installed
    agents and curricula too (:func:`env_table_problems`).
    """
    kinds = [kind] if kind else list(GROUPS)
    results = []
    for k in kinds:
        for info in list_plugins(k):
            if name is not None and info.name != name:
                continue
            try:
                cls = load(k, info.name)
            except PluginError as exc:
                results.append(CheckResult(info, False, exc.message))
                continue
            problems = env_table_problems(cls, info.name) if k == "envs" else []
            if problems:
                error = f"{info.describe()} has a table of paper defaults that does not fit "
                error += "the installed plugins: " + "; ".join(problems)
                results.append(CheckResult(info, False, error))
            else:
                results.append(CheckResult(info, True))
    return results
