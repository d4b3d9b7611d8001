"""Reproduction specs: one pinned YAML file per paper experiment, expanded into runs.

A spec names the env, its targets mu, the agent and every curriculum with all their
hyperparameters, the seeds, the training budget, the evaluation protocol and the paper's
claims. Profiles (``paper``, ``quick``, ``smoke``) override the budget, the seeds and the
subset of curricula / targets. :func:`expand` turns spec x profile x targets x curricula x
seeds into :class:`RunSpec` items whose ids are ``{target}/{curriculum}/seed{n}``.

Bundled specs live in ``reproductions/`` at the repository root; :func:`find_spec` looks
there (relative to this package, which covers editable installs and source checkouts), then
in the directories of the ``SPRL_REPRODUCTIONS`` environment variable (``os.pathsep``
separated), then in a ``reproductions`` folder of the current directory.
"""

from __future__ import annotations

import hashlib
import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    create_model,
    field_validator,
    model_validator,
)

from sprlcli.config import (
    Int,
    RunConfig,
    TrainSection,
    deep_merge,
    format_validation,
    load_yaml,
    train_fields,
)
from sprlcli.errors import ConfigError, did_you_mean, excerpt

REPRODUCTIONS_ENV = "SPRL_REPRODUCTIONS"
REQUIRED_PROFILES = ("paper",)
SPEC_NAME = r"[A-Za-z0-9][A-Za-z0-9_.+-]*"  # "+": `--with` adds a curriculum to a name
# The paper uses 5 to 20 seeds; more than this is a typo that would plan millions of runs.
MAX_SEEDS = 10_000


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


def _seed_list(v: Any) -> Any:
    """``10`` means seeds 0..9; a list is taken as given."""
    if isinstance(v, bool):
        return v
    if isinstance(v, int):
        if v < 1:
            raise ValueError("a seed count must be at least 1")
        if v > MAX_SEEDS:
            raise ValueError(f"a seed count must be at most {MAX_SEEDS:,}")
        return list(range(v))
    return v


class EnvSpec(_Strict):
    name: str = Field(description="env plugin")
    params: dict[str, Any] = Field(default_factory=dict, description="env parameters")


class TargetSpec(_Strict):
    """One target of the experiment; ``name`` is the first part of the run ids."""

    name: str
    target: str | None = Field(None, description="the env's named target; None: same as name")
    env_params: dict[str, Any] = Field(
        default_factory=dict, description="env parameters for this target (e.g. a variant)"
    )
    description: str = ""

    @model_validator(mode="before")
    @classmethod
    def _from_name(cls, v: Any) -> Any:
        return {"name": v} if isinstance(v, str) else v

    @property
    def env_target(self) -> str:
        return self.target or self.name


class AgentSpec(_Strict):
    name: str
    params: dict[str, Any] = Field(default_factory=dict)


# A spec's ``train`` is a run config's ``train`` (sprlcli.config.TrainSection: the same fields,
# bounds and validators) without the seed, which is the spec's ``seeds``. Two differences:
# the budget is pinned (a spec states it; no plugin default fills it in), and a spec that names
# no n_envs runs 8 envs, as specs always have (a run config's default is the agent's, PPO's 16
# or 32), so the runs, and the experiments, of every existing spec stay the same.
PINNED_BUDGET = ("iterations", "steps_per_iteration", "n_offset", "eval_episodes")
SPEC_N_ENVS = 8

if TYPE_CHECKING:  # create_model's classes are opaque to a type checker; these have the fields
    TrainSpec = TrainSection
    _ProfileBudget = _Strict
else:
    TrainSpec = create_model(
        "TrainSpec",
        __base__=_Strict,
        __module__=__name__,
        __doc__="The budget of every run: RunConfig.train without the seed, the budget pinned.",
        **train_fields(pinned=PINNED_BUDGET, defaults={"n_envs": SPEC_N_ENVS}),
    )
    _ProfileBudget = create_model(
        "ProfileBudget", __base__=_Strict, __module__=__name__, **train_fields(optional=True)
    )


class ProfileSpec(_ProfileBudget):
    """Overrides of the spec for a smaller (or the full) budget: any field of its ``train``
    (None: the spec's), the seeds, and subsets of its curricula and targets."""

    description: str = ""
    # min_length: an empty subset would read as "all" (None) where it is meant as "none".
    seeds: list[Int] | None = Field(None, min_length=1)
    curricula: list[str] | None = Field(
        None, min_length=1, description="subset of the spec's curricula"
    )
    targets: list[str] | None = Field(
        None, min_length=1, description="subset of the spec's targets"
    )
    agent_params: dict[str, Any] = Field(default_factory=dict, description="merged into agent")
    curriculum_params: dict[str, dict[str, Any]] = Field(
        default_factory=dict, description="per curriculum, merged into its params"
    )
    enforce_claims: bool = Field(
        True, description="False: claims are shown but do not set the exit code"
    )

    _seeds = field_validator("seeds", mode="before")(_seed_list)


# The metric names sprlcli.evaluation reports (EvalResult.metrics) and the training rows carry.
EVAL_METRICS = (
    "discounted_return",
    "return",
    "success_rate",
    "length",
    "success_length",
    "episodes",
    "mastered",
)
METRIC_COLUMN = (
    rf"(eval_([A-Za-z0-9_]+_)?({'|'.join(EVAL_METRICS)})"
    rf"|train_({'|'.join(EVAL_METRICS)})|cur_[A-Za-z0-9_]+)"
)


class EvaluationSpec(_Strict):
    metric: str = Field(description="metrics.csv column compared (e.g. eval_discounted_return)")
    final_last: Int = Field(
        3,
        ge=1,
        description="final value = mean over the last K evaluations of a run (NaN ones left out)",
    )
    extra_metrics: list[str] = Field(
        default_factory=list, description="further columns shown in the report"
    )
    protocol: str = Field("", description="the evaluation protocol in words")

    @field_validator("metric", "extra_metrics")
    @classmethod
    def _column(cls, v: Any) -> Any:
        for m in [v] if isinstance(v, str) else v:
            if not re.fullmatch(METRIC_COLUMN, m):
                raise ValueError(
                    f"'{m}' is not a metrics.csv column: eval_[TARGET_]METRIC or train_METRIC "
                    f"with METRIC one of {', '.join(EVAL_METRICS)}, or a curriculum's cur_*"
                )
        return v


ClaimKind = Literal["greater", "not_greater", "above", "below", "approx"]
ClaimTest = Literal["welch", "ttest_1samp", "mean"]
_DEFAULT_TEST: dict[str, str] = {
    "greater": "welch",
    "not_greater": "welch",
    "above": "ttest_1samp",
    "below": "ttest_1samp",
    "approx": "mean",
}
_ALLOWED_TESTS: dict[str, tuple[str, ...]] = {
    "greater": ("welch",),
    "not_greater": ("welch",),
    "above": ("ttest_1samp", "mean"),
    "below": ("ttest_1samp", "mean"),
    "approx": ("mean",),
}


class ClaimSpec(_Strict):
    """A claim of the paper, checked over seeds on the final metric.

    * ``greater``: a beats b (one-sided Welch t-test, p < alpha);
    * ``not_greater``: a does not beat b (the same test is not significant, p >= alpha);
    * ``above`` / ``below``: a's mean is above / below ``value`` (one-sided one-sample
      t-test, or ``mean``: the mean alone);
    * ``approx``: a's mean is within ``tol`` of ``value`` (no test).
    """

    id: str
    text: str
    kind: ClaimKind
    a: str = Field(description="curriculum")
    b: str | None = Field(None, description="curriculum compared against (greater, not_greater)")
    value: float | None = None
    tol: float | None = Field(None, ge=0)
    metric: str | None = Field(None, description="None: the evaluation metric")

    @field_validator("metric")
    @classmethod
    def _metric_column(cls, v: str | None) -> str | None:
        if v is not None and not re.fullmatch(METRIC_COLUMN, v):
            raise ValueError(f"'{v}' is not a metrics.csv column (see evaluation.metric)")
        return v

    targets: list[str] | None = Field(
        None, min_length=1, description="None: every target of the spec"
    )
    test: ClaimTest | None = None
    alpha: float = Field(0.05, gt=0, lt=1)

    @model_validator(mode="before")
    @classmethod
    def _target_alias(cls, v: Any) -> Any:
        if isinstance(v, dict) and "target" in v:
            v = dict(v)
            t = v.pop("target")
            v.setdefault("targets", [t] if isinstance(t, str) else t)
        return v

    @model_validator(mode="after")
    def _fields_for_kind(self) -> ClaimSpec:
        need = {
            "greater": ("b",),
            "not_greater": ("b",),
            "above": ("value",),
            "below": ("value",),
            "approx": ("value", "tol"),
        }[self.kind]
        missing = [f for f in need if getattr(self, f) is None]
        if missing:
            raise ValueError(f"a '{self.kind}' claim needs {' and '.join(missing)}")
        if self.test is None:
            self.test = _DEFAULT_TEST[self.kind]  # type: ignore[assignment]
        if self.test not in _ALLOWED_TESTS[self.kind]:
            raise ValueError(
                f"test '{self.test}' does not apply to a '{self.kind}' claim; allowed: "
                + ", ".join(_ALLOWED_TESTS[self.kind])
            )
        return self


class PlotsSpec(_Strict):
    """What the report draws beyond the learning curves."""

    contexts: list[str] | None = Field(
        default=None,  # by keyword: so type checkers see the default (dataclass_transform)
        description="curricula whose context distributions are drawn over iterations "
        "(None: every curriculum of the experiment)",
    )


class Spec(_Strict):
    name: str
    description: str = ""
    paper: str = Field("", description="where in the paper the experiment is")
    env: EnvSpec
    targets: list[TargetSpec] = Field(min_length=1)
    agent: AgentSpec
    curricula: dict[str, dict[str, Any]] = Field(min_length=1)
    seeds: list[Int] = Field(min_length=1)
    train: TrainSpec
    evaluation: EvaluationSpec
    profiles: dict[str, ProfileSpec]
    claims: list[ClaimSpec] = Field(default_factory=list)
    validated_with: dict[str, str] = Field(default_factory=dict)
    plots: PlotsSpec = Field(default_factory=PlotsSpec)
    share_runs: bool = Field(
        True,
        description="train a curriculum that never reads the target (uses_target False) once "
        "per seed and evaluate that run on each target (sprlcli.experiment, shared runs)",
    )
    notes: str = ""

    _seeds = field_validator("seeds", mode="before")(_seed_list)

    @field_validator("name")
    @classmethod
    def _folder_name(cls, v: str) -> str:
        # The default experiment folder is experiments/<name>-<profile>.
        if not re.fullmatch(SPEC_NAME, v):
            raise ValueError(
                "a spec's name names its experiment folder (experiments/<name>-<profile>): "
                "use letters, digits, '_', '.', '+' and '-', starting with a letter or digit"
            )
        return v

    @field_validator("curricula", mode="before")
    @classmethod
    def _none_params(cls, v: Any) -> Any:
        if isinstance(v, dict):
            return {k: ({} if p is None else p) for k, p in v.items()}
        return v

    @field_validator("profiles", mode="before")
    @classmethod
    def _none_profile(cls, v: Any) -> Any:
        if isinstance(v, dict):
            return {k: ({} if p is None else p) for k, p in v.items()}
        return v

    def target(self, name: str) -> TargetSpec:
        return next(t for t in self.targets if t.name == name)


# --------------------------------------------------------------------------- loading


def _fail(file: str, path: str, msg: str, allowed: list[str] | None = None) -> ConfigError:
    text = f"invalid reproduction spec {file}: {path}: {msg}."
    if allowed is not None:
        text += f" Allowed: {', '.join(allowed) or 'none'}."
    return ConfigError(text)


def check_spec(spec: Spec, file: str) -> None:
    """Cross-references: profile subsets, claim curricula and targets name existing ones."""
    curricula = list(spec.curricula)
    targets = [t.name for t in spec.targets]
    if len(set(targets)) != len(targets):
        raise _fail(file, "targets", "target names must be unique")
    for name in REQUIRED_PROFILES:
        if name not in spec.profiles:
            raise _fail(file, "profiles", f"the '{name}' profile is required")
    for pname, prof in spec.profiles.items():
        for i, c in enumerate(prof.curricula or []):
            if c not in spec.curricula:
                raise _fail(
                    file, f"profiles.{pname}.curricula[{i}]", f"unknown curriculum '{c}'", curricula
                )
        for c in prof.curriculum_params:
            if c not in spec.curricula:
                raise _fail(
                    file,
                    f"profiles.{pname}.curriculum_params.{c}",
                    f"unknown curriculum '{c}'",
                    curricula,
                )
        for i, t in enumerate(prof.targets or []):
            if t not in targets:
                raise _fail(
                    file, f"profiles.{pname}.targets[{i}]", f"unknown target '{t}'", targets
                )
    for i, c in enumerate(spec.plots.contexts or []):
        if c not in spec.curricula:
            raise _fail(file, f"plots.contexts[{i}]", f"unknown curriculum '{c}'", curricula)
    ids = [c.id for c in spec.claims]
    for i, claim in enumerate(spec.claims):
        if ids.count(claim.id) > 1:
            raise _fail(file, f"claims[{i}].id", f"claim id '{claim.id}' is used twice")
        for field in ("a", "b"):
            name = getattr(claim, field)
            if name is not None and name not in spec.curricula:
                raise _fail(file, f"claims[{i}].{field}", f"unknown curriculum '{name}'", curricula)
        for j, t in enumerate(claim.targets or []):
            if t not in targets:
                raise _fail(file, f"claims[{i}].targets[{j}]", f"unknown target '{t}'", targets)


def load_spec(path: Path) -> Spec:
    """Read and validate a spec file; every error names the file and the YAML path."""
    path = Path(path)
    data = load_yaml(path, "reproduction spec")
    try:
        spec = Spec.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(
            f"invalid reproduction spec {path}: {format_validation(exc, Spec)}."
        ) from None
    check_spec(spec, str(path))
    return spec


def spec_dirs() -> list[Path]:
    """Where bundled specs are looked up, in order."""
    dirs = []
    try:  # the specs installed with sprl (package data of sprl_reproductions)
        from importlib.resources import files

        dirs.append(Path(str(files("sprl_reproductions"))))
    except (ImportError, TypeError):
        pass
    dirs.append(Path(__file__).resolve().parents[1] / "reproductions")
    for part in os.environ.get(REPRODUCTIONS_ENV, "").split(os.pathsep):
        if part:
            dirs.append(Path(part))
    dirs.append(Path.cwd() / "reproductions")
    # An editable install's package data is the checkout's folder: list each folder once.
    unique: dict[Path, Path] = {}
    for d in dirs:
        unique.setdefault(d.resolve(), d)
    return list(unique.values())


def bundled_specs() -> dict[str, Path]:
    found: dict[str, Path] = {}
    for d in spec_dirs():
        if d.is_dir():
            for f in sorted(d.glob("*.yaml")):
                found.setdefault(f.stem, f)
    return found


def find_spec(name_or_file: str) -> Path:
    """A spec file path, or the bundled spec of that name (also where the working directory
    has a folder of that name, e.g. a user's results for it)."""
    p = Path(name_or_file)
    if (p.suffix in (".yaml", ".yml") or p.exists()) and not p.is_dir():
        if not p.exists():
            raise ConfigError(f"reproduction spec {p} does not exist.")
        return p
    specs = bundled_specs()
    if name_or_file in specs:
        return specs[name_or_file]
    if p.is_dir():
        hint = (
            f" To continue that experiment, give its spec with `--out {p}`; `sprl report {p}` "
            "tabulates it."
            if (p / "experiment.json").exists()
            else ""
        )
        raise ConfigError(
            f"{p} is a folder, not a reproduction spec: give a bundled spec's name or a .yaml "
            f"file.{hint}"
        )
    where = ", ".join(str(d) for d in spec_dirs())
    raise ConfigError(
        f"no reproduction spec named '{name_or_file}'.{did_you_mean(name_or_file, specs)} Bundled: "
        f"{', '.join(specs) or 'none'} (looked in {where}; set {REPRODUCTIONS_ENV} to add "
        "folders), or give the path of a .yaml file."
    )


def spec_digest(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()[:16]


# --------------------------------------------------------------------------- expansion


@dataclass(frozen=True)
class RunSpec:
    """One run of an experiment: ``{target}/{curriculum}/seed{n}``."""

    run_id: str
    target: str
    curriculum: str
    seed: int
    config: RunConfig


def parse_seeds(text: str) -> list[int]:
    """``'0-2'`` -> [0, 1, 2]; ``'0,3,5-6'`` -> [0, 3, 5, 6] (first occurrence order).

    At most :data:`MAX_SEEDS` seeds: a range is measured before it is expanded, so
    ``0-100000000`` is refused at once instead of being built.
    """
    seeds: dict[int, None] = {}  # an ordered set: de-duplication stays linear
    for part in text.split(","):
        part = part.strip()
        if not part:
            continue
        # [0-9], not \d: int() would read "٣" (an Arabic-Indic digit) as seed 3.
        m = re.fullmatch(r"([0-9]+)(?:-([0-9]+))?", part)
        if not m:
            raise ConfigError(
                f"--seeds {excerpt(text)}: {excerpt(part)} is not a seed or a range (use e.g. "
                "0-2 or 0,3,5-6)."
            )
        lo = int(m.group(1))
        hi = int(m.group(2)) if m.group(2) is not None else lo
        if hi < lo:
            raise ConfigError(f"--seeds {excerpt(text)}: the range {excerpt(part)} is empty.")
        if hi - lo + 1 > MAX_SEEDS:
            raise _too_many_seeds(text)
        seeds.update(dict.fromkeys(range(lo, hi + 1)))
        if len(seeds) > MAX_SEEDS:
            raise _too_many_seeds(text)
    if not seeds:
        raise ConfigError(f"--seeds {excerpt(text)} names no seed.")
    return list(seeds)


def _too_many_seeds(text: str) -> ConfigError:
    return ConfigError(
        f"--seeds {excerpt(text)} names more than {MAX_SEEDS:,} seeds; the paper uses 5 to 20. "
        "Give a smaller range."
    )


def parse_only(text: str, spec: Spec, profile: str) -> list[str]:
    names = [n.strip() for n in text.split(",") if n.strip()]
    if not names:  # a bad value, as --seeds '' is (exit 3)
        raise ConfigError(
            f"--only {excerpt(text)} names no curriculum; give one or more, comma separated "
            f"(e.g. --only {next(iter(spec.curricula), 'wb_sprl')})."
        )
    allowed = list(spec.curricula)
    for n in names:
        if n not in spec.curricula:
            raise ConfigError(
                f"--only: spec '{spec.name}' has no curriculum {excerpt(n)}."
                f"{did_you_mean(n, allowed)} Allowed: {', '.join(allowed)}."
            )
    return names


def profile_of(spec: Spec, profile: str) -> ProfileSpec:
    if profile not in spec.profiles:
        raise ConfigError(
            f"spec '{spec.name}' has no profile '{profile}'. Allowed: {', '.join(spec.profiles)}."
        )
    return spec.profiles[profile]


def expand(
    spec: Spec,
    profile: str = "paper",
    seeds: list[int] | None = None,
    only: list[str] | None = None,
) -> list[RunSpec]:
    """Every run of ``spec`` under ``profile``, in a fixed order (target, curriculum, seed).

    ``seeds`` replaces the profile's seeds; ``only`` keeps those curricula (of the profile's
    subset, or of the spec when the profile names none).
    """
    prof = profile_of(spec, profile)
    train = spec.train.model_dump()
    for key in TrainSpec.model_fields:
        value = getattr(prof, key, None)
        if value is not None:
            train[key] = value
    curricula = prof.curricula or list(spec.curricula)
    if only is not None:
        curricula = [c for c in curricula if c in only]
        extra = [c for c in only if c not in curricula]
        if extra:
            raise ConfigError(
                f"--only {','.join(extra)}: not in profile '{profile}' of spec '{spec.name}'. "
                f"Allowed: {', '.join(prof.curricula or list(spec.curricula))}."
            )
    targets = prof.targets or [t.name for t in spec.targets]
    seed_list = seeds if seeds is not None else (prof.seeds or spec.seeds)
    agent_params = deep_merge(spec.agent.params, prof.agent_params)
    runs = []
    for tname in targets:
        t = spec.target(tname)
        env_params = deep_merge(spec.env.params, t.env_params)
        for cname in curricula:
            cparams = deep_merge(spec.curricula[cname], prof.curriculum_params.get(cname, {}))
            for seed in seed_list:
                cfg = RunConfig.model_validate(
                    {
                        "env": {
                            "name": spec.env.name,
                            "target": t.env_target,
                            "params": env_params,
                        },
                        "agent": {"name": spec.agent.name, "params": agent_params},
                        "curriculum": {"name": cname, "params": cparams},
                        "train": {**train, "seed": seed},
                    }
                )
                runs.append(RunSpec(f"{tname}/{cname}/seed{seed}", tname, cname, seed, cfg))
    return runs
