"""Benchmarking your own curriculum against a reproduction spec's curricula.

``sprl reproduce point_mass --with mycur[:key=value,...]`` adds an installed curriculum plugin
to a spec's runs:

* the spec is extended (:func:`extend_spec`): ``mycur`` joins its curricula (and every profile
  that lists a subset), and the experiment gets a name of its own, ``point_mass+mycur``, so its
  runs go into their own folder (``experiments/point_mass+mycur-PROFILE``); the folder's
  ``spec.yaml`` is the extended spec, so ``sprl report`` knows the new curriculum;
* the spec's own curricula are not trained again where an existing experiment folder (``--base``,
  default ``experiments/SPEC-PROFILE``) holds the same run complete with the same resolved
  config: that run is linked into the new folder (:func:`reuse_base_runs`, a relative symlink
  ``runs/TARGET/CURRICULUM/seedN``), and the report reads it like the others;
* ``--claim "mycur > wb_sprl"`` adds a claim (:func:`parse_claim`): a one-sided Welch t-test
  over seeds on the spec's metric, exactly as the spec's own ``greater`` claims.
"""

from __future__ import annotations

import os
import re
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from sprlcli import config as cfgmod
from sprlcli.config import RunConfig
from sprlcli.errors import ConfigError
from sprlcli.experiment import EXPERIMENT_FILE, ExperimentDir, Plan, comparable
from sprlcli.runs import RunDir, RunState
from sprlcli.specs import ClaimSpec, Spec, check_spec


@dataclass(frozen=True)
class Addition:
    """A curriculum added with ``--with NAME[:key=value,...]``."""

    name: str
    params: dict[str, Any]


# --------------------------------------------------------------------------- parsing


def _split_top_level(text: str) -> list[str]:
    """Split at commas outside brackets and quotes: 'a=[1, 2],b=3' -> ['a=[1, 2]', 'b=3']."""
    parts, depth, quote, start = [], 0, "", 0
    for i, ch in enumerate(text):
        if quote:
            quote = "" if ch == quote else quote
        elif ch in "'\"":
            quote = ch
        elif ch in "[{(":
            depth += 1
        elif ch in "]})":
            depth -= 1
        elif ch == "," and depth == 0:
            parts.append(text[start:i])
            start = i + 1
    parts.append(text[start:])
    return [p.strip() for p in parts if p.strip()]


def parse_with(text: str) -> Addition:
    """``'mycur:delta=4,estimator.kind=window,context=[2.0, 1.0]'`` -> its name and params.

    Values are YAML, as in ``--set``; dotted keys reach nested parameters.
    """
    name, _, rest = text.partition(":")
    name = name.strip()
    if not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_.-]*", name):
        raise ConfigError(
            f"--with '{text}': expected CURRICULUM[:key=value,...], e.g. "
            "--with mycur:delta=4,epsilon=0.25."
        )
    data: dict[str, Any] = {}
    for item in _split_top_level(rest):
        if "=" not in item:
            raise ConfigError(f"--with '{text}': '{item}' is not key=value.")
        try:
            path, value = cfgmod.parse_set(item)
        except ConfigError as exc:  # it says "--set ...", a flag this command did not get
            raise ConfigError(
                f"--with '{text}': '{item}' is not key=value "
                f"({exc.message.removeprefix('--set ').rstrip('.')})."
            ) from None
        cfgmod.apply_set(data, ["curriculum", *path], value)
    return Addition(name, data.get("curriculum", {}).get("params", {}))


_CLAIM = re.compile(
    r"\s*(?P<a>[A-Za-z0-9_.-]+)\s*(?P<op>[<>])\s*(?P<b>[A-Za-z0-9_.-]+)"
    r"\s*(?:@\s*(?P<targets>[A-Za-z0-9_.,\s-]+))?\s*"
)


def parse_claim(text: str, index: int, spec: Spec) -> ClaimSpec:
    """``'mycur > wb_sprl'`` (or ``<``, optionally ``@ mu1,mu2``): a one-sided Welch claim."""
    m = _CLAIM.fullmatch(text)
    if m is None:
        raise ConfigError(
            f"--claim '{text}': expected 'A > B' or 'A < B' (curricula), optionally "
            "followed by '@ TARGET[,TARGET]'; e.g. --claim 'mycur > wb_sprl'."
        )
    a, b = (m["a"], m["b"]) if m["op"] == ">" else (m["b"], m["a"])
    for name in (a, b):
        if name not in spec.curricula:
            raise ConfigError(
                f"--claim '{text}': no curriculum '{name}' in experiment '{spec.name}'. "
                f"Allowed: {', '.join(spec.curricula)}."
            )
    targets = [t.strip() for t in (m["targets"] or "").split(",") if t.strip()] or None
    known = [t.name for t in spec.targets]
    for t in targets or []:
        if t not in known:
            raise ConfigError(
                f"--claim '{text}': no target '{t}' in experiment '{spec.name}'. "
                f"Allowed: {', '.join(known)}."
            )
    return ClaimSpec.model_validate(
        {
            "id": f"asked-{index}",
            "text": f"{a} beats {b} (asked with --claim '{text.strip()}')",
            "kind": "greater",
            "a": a,
            "b": b,
            "targets": targets,
        }
    )


# --------------------------------------------------------------------------- the spec


def extend_spec(spec: Spec, additions: list[Addition], claims: list[str]) -> Spec:
    """``spec`` with the added curricula (in every profile's subset too) and claims.

    With additions the experiment is renamed ``SPEC+NAME...``, so its folder is its own.
    """
    data = spec.model_dump(mode="json")
    for add in additions:
        if add.name in spec.curricula:
            raise ConfigError(
                f"--with {add.name}: spec '{spec.name}' already runs '{add.name}'; --with adds a "
                "curriculum the spec does not have (change a spec curriculum's parameters in a "
                "copy of the spec instead)."
            )
        data["curricula"][add.name] = add.params
        for prof in data["profiles"].values():
            if prof.get("curricula"):
                prof["curricula"].append(add.name)
    if additions:
        data["name"] = "+".join([spec.name, *(a.name for a in additions)])
        data["description"] = (
            f"{spec.name} with {', '.join(a.name for a in additions)} added by "
            f"`sprl reproduce --with`. {spec.description}"
        ).strip()
    extended = Spec.model_validate(data)
    taken = {c.id for c in extended.claims}
    start = 1 + sum(c.id.startswith("asked-") for c in extended.claims)
    for i, text in enumerate(claims, start):
        claim = parse_claim(text, i, extended)
        if claim.id in taken:
            raise ConfigError(f"--claim '{text}': claim id {claim.id} is taken in the spec.")
        extended.claims.append(claim)
    check_spec(extended, f"spec '{spec.name}' extended by --with / --claim")
    return extended


def spec_yaml(spec: Spec) -> str:
    """The spec as YAML, as ``load_spec`` reads it back (the experiment folder's copy)."""
    head = f"# {spec.name}: written by sprl reproduce (--with / --claim); load_spec reads it.\n"
    return head + yaml.safe_dump(spec.model_dump(mode="json"), sort_keys=False)


# --------------------------------------------------------------------------- reusing runs


def _same_config(run_path: Path, cfg: RunConfig) -> bool:
    """The "same experiment" check of ``sprl reproduce`` (loggers, which change no result,
    are left out), so a run reused from a base folder is one the plan would have accepted."""
    return comparable(RunDir(run_path).read_config()) == comparable(cfg)


def _link(path: Path, target: Path) -> None:
    """``path`` -> ``target`` as a relative symlink, replacing a stale link or a run of this
    folder that never got a checkpoint (what a fresh start would delete anyway)."""
    if path.is_symlink():
        path.unlink()
    elif path.exists():
        shutil.rmtree(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    os.symlink(os.path.relpath(target.resolve(), path.parent.resolve()), path)


def reuse_base_runs(plan: Plan, base: Path, additions: list[str], dry_run: bool) -> list[str]:
    """Link the complete runs of ``base`` whose resolved config equals what ``plan`` asks for.

    Only runs of the spec's own curricula that this folder would start from scratch are
    considered. Linked runs count as complete; the ids of the reused runs are returned (with
    ``dry_run`` nothing is linked and their state reads 'reuse').
    """
    base_dir = ExperimentDir(base)
    reused: list[str] = []
    if base_dir.path.resolve() == plan.folder.path.resolve():
        return reused
    for planned in plan.runs:
        run, cfg = planned.run, planned.cfg
        if run.curriculum in additions or planned.state not in (RunState.NEW, RunState.RESTART):
            continue
        source = base_dir.run_path(run.run_id)
        if cfg is None or not RunDir(source).is_complete or not _same_config(source, cfg):
            continue
        if not dry_run:
            _link(planned.path, source)
        planned.state = RunState.REUSE if dry_run else RunState.COMPLETE
        planned.done = cfg.train.iterations
        reused.append(run.run_id)
    return reused


def check_base(base: Path | None, default: Path) -> Path | None:
    """The base experiment folder: ``base`` (which must be one) or ``default`` if it is one."""
    if base is None:
        return default if ExperimentDir(default).is_experiment else None
    if not ExperimentDir(base).is_experiment:
        raise ConfigError(
            f"--base {base} is not an experiment folder (no {EXPERIMENT_FILE}); give the folder "
            "of an earlier `sprl reproduce`."
        )
    return Path(base)
