"""sprl from Python: train, load runs, make envs and curricula, drive any env with a curriculum.

    import sprl
    run = sprl.train(env="point_mass", curriculum="wb_sprl", iterations=2, out="runs/demo")
    print(run.final["eval_discounted_return"])

The names are loaded on first use, so ``import sprl`` stays cheap (no torch until training).
docs/python-api.md shows each use; the command line is ``sprl`` (package ``sprlcli``).
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from sprlcli import __version__

# public name -> module that defines it
_EXPORTS = {
    "train": "sprlcli.pyapi",
    "resume": "sprlcli.pyapi",
    "load_run": "sprlcli.pyapi",
    "Run": "sprlcli.pyapi",
    "make_env": "sprlcli.pyapi",
    "make_curriculum": "sprlcli.pyapi",
    "CurriculumWrapper": "sprlcli.wrapper",
    "ContextSpace": "sprlcli.contexts",
    "Uniform": "sprlcli.contexts",
    "Gaussian": "sprlcli.contexts",
    "EpisodeRecord": "sprlcli.api",
    "EpisodeBatch": "sprlcli.api",
    "SprlError": "sprlcli.errors",
    "ConfigError": "sprlcli.errors",
    "PluginError": "sprlcli.errors",
    "OutOfMemory": "sprlcli.errors",
    "TrainingDiverged": "sprlcli.errors",
}

__all__ = [
    "__version__",
    "train",
    "resume",
    "load_run",
    "Run",
    "make_env",
    "make_curriculum",
    "CurriculumWrapper",
    "ContextSpace",
    "Uniform",
    "Gaussian",
    "EpisodeRecord",
    "EpisodeBatch",
    "SprlError",
    "ConfigError",
    "PluginError",
    "OutOfMemory",
    "TrainingDiverged",
]
assert set(__all__[1:]) == set(_EXPORTS)

if TYPE_CHECKING:  # for type checkers and IDEs; at run time __getattr__ imports on demand
    from sprlcli.api import EpisodeBatch, EpisodeRecord
    from sprlcli.contexts import ContextSpace, Gaussian, Uniform
    from sprlcli.errors import ConfigError, OutOfMemory, PluginError, SprlError, TrainingDiverged
    from sprlcli.pyapi import Run, load_run, make_curriculum, make_env, resume, train
    from sprlcli.wrapper import CurriculumWrapper


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'sprl' has no attribute '{name}'")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value  # later lookups skip __getattr__
    return value


def __dir__() -> list[str]:
    return sorted(__all__)
