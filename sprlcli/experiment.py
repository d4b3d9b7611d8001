"""The experiment folder of ``sprl reproduce``: its layout, the plan of its runs, reading it.

Layout (default ``experiments/<spec>-<profile>``)::

    EXP/
      experiment.json        spec name, profile, spec file and digest, every run requested
      spec.yaml              copy of the spec the runs were made with (the report reads it)
      runs/<target>/<curriculum>/seed<n>/   one sprl run directory each (+ log.txt)
      report.json, report.md, results.csv, claims.csv, plots/*.png   (sprlcli.report)
      .lock                  held by the one ``sprl reproduce`` writing the folder

:func:`plan` loads the spec, expands and resolves its runs and gives each its
:class:`~sprlcli.runs.RunState` on disk, so rerunning the same command finishes only what is
missing: complete runs are skipped, interrupted ones resume from their last checkpoint. A run
directory whose stored config differs from what the spec now asks for is an error (it would
mix two experiments). :class:`ExperimentDir` owns the folder: it writes the record and reads
it back as an :class:`Experiment` for the report.
"""

from __future__ import annotations

import contextlib
import json
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from sprlcli import __version__
from sprlcli.atomic import atomic_write
from sprlcli.config import RunConfig
from sprlcli.errors import ConfigError, PluginError, excerpt, reason
from sprlcli.launch import Task
from sprlcli.runs import RunDir, RunState
from sprlcli.specs import EVAL_METRICS, RunSpec, Spec

EXPERIMENT_FILE = "experiment.json"
# experiment.json's layout. 2: a run entry may be a view of a shared run (``eval_target``).
# A record without "format" is 1 (no views), which this sprl reads as it always did.
RECORD_FORMAT = 2
SPEC_COPY = "spec.yaml"
RUNS_FOLDER = "runs"
LOCK_FILE = ".lock"


# --------------------------------------------------------------------------- the plan


@dataclass(frozen=True)
class View:
    """One result of the experiment that a planned run gives: an expanded run of the spec
    (``target/curriculum/seed``). The views of a shared run on its further targets read its
    ``eval_<eval_target>_*`` columns as ``eval_*``."""

    run: RunSpec
    eval_target: str | None = None


@dataclass
class PlannedRun:
    """One run of a plan: where it lives, what it needs next, and its resolved config."""

    run: RunSpec
    path: Path
    state: RunState
    done: int = 0  # finished iterations
    cfg: RunConfig | None = None  # None only when a plugin it needs is missing
    reason: str = ""  # why it is missing
    shared: list[View] = field(default_factory=list)  # a shared run's views, one per target

    @property
    def to_run(self) -> bool:
        """Whether the launcher has work for it (start, restart or resume)."""
        return self.state not in (RunState.COMPLETE, RunState.MISSING)

    @property
    def views(self) -> list[View]:
        """The results this run gives: itself, or a shared run's one per target."""
        return self.shared or [View(self.run)]


@dataclass
class Plan:
    """What ``sprl reproduce`` is asked to do, decided against the experiment folder."""

    spec: Spec
    spec_path: Path
    profile: str
    folder: ExperimentDir
    runs: list[PlannedRun]
    # What --with / --claim made of the spec: the folder's spec.yaml is then this text.
    spec_yaml: str | None = None
    base_name: str = ""  # the spec's name before --with renamed it
    additions: list[str] = field(default_factory=list)  # curricula added with --with
    base: Path | None = None  # with --with: the experiment whose complete runs are reused

    def count(self, state: RunState) -> int:
        return sum(r.state is state for r in self.runs)

    @property
    def results(self) -> int:
        """How many results (target x curriculum x seed) the runs give."""
        return sum(len(r.views) for r in self.runs if r.state is not RunState.MISSING)

    def tasks(self, argv: list[str]) -> list[Task]:
        """The launcher's tasks: every run with work left (``argv`` goes into meta.json)."""
        tasks = []
        for r in self.runs:
            if r.to_run and r.cfg is not None:
                per_iteration = r.cfg.train.steps_per_iteration
                if per_iteration is None:  # plan() resolves every config it runs
                    raise ValueError(f"run {r.run.run_id}: its config is not resolved")
                steps = r.cfg.train.iterations * per_iteration
                config = r.cfg.model_dump(mode="json")
                tasks.append(Task(r.run.run_id, str(r.path), config, steps, argv=list(argv)))
        return tasks


def _first_difference(a: Any, b: Any, prefix: str = "") -> str:
    if isinstance(a, dict) and isinstance(b, dict):
        for k in list(dict.fromkeys([*a, *b])):
            if a.get(k) != b.get(k):
                return _first_difference(a.get(k), b.get(k), f"{prefix}{k}.")
        return prefix.rstrip(".")
    return f"{prefix.rstrip('.')}: {a!r} on disk, {b!r} in the spec"


def comparable(cfg: RunConfig) -> dict[str, Any]:
    """A run config as the "same experiment" check compares it.

    Where metrics are mirrored (``train.loggers``) changes no result, so it is left out: a
    spec may add TensorBoard to an experiment that is already running. So is the torch device
    (``train.device``, resolved on each machine): it changes numbers only by float round-off,
    and an experiment started on a GPU machine continues, and is reported, on a CPU one (each
    resume records its device in the run's ``meta.json``). Fields a stored config lacks
    (written before they existed) compare as their defaults, since validation fills them.
    """
    data = cfg.model_dump(mode="json")
    data["train"].pop("loggers", None)
    data["train"].pop("device", None)
    return data


# --------------------------------------------------------------------------- shared runs

SHARED_JOIN = "+"  # a shared run's id: mu1+mu2/random/seed0


def _untargeted(cfg: RunConfig) -> str:
    data = cfg.model_dump(mode="json")
    data["env"].pop("target", None)
    return json.dumps(data, sort_keys=True)


def shareable(
    spec: Spec, runs: list[RunSpec], resolved: dict[tuple[str, str], RunConfig]
) -> dict[str, list[RunSpec]]:
    """``run_id -> group``: the runs that one training can stand for, each group in target order.

    A curriculum that never reads the target (:func:`sprlcli.api.target_free`) trains the
    same policy on every target: its runs of one seed share a training when their resolved
    configs differ only in ``env.target`` (not, e.g., in a target's ``env_params``), they name
    distinct env targets, and none of those is one of the env protocol's extra targets
    (which every evaluation reports already). ``spec.share_runs`` False shares nothing.
    """
    from sprlcli import api, registry
    from sprlcli import config as cfgmod

    if not spec.share_runs:
        return {}
    by_seed: dict[tuple[str, int], list[RunSpec]] = {}
    for r in runs:
        if (r.target, r.curriculum) in resolved:
            by_seed.setdefault((r.curriculum, r.seed), []).append(r)
    target_free: dict[str, bool] = {}
    extras: dict[str, tuple[str, ...]] = {}
    out: dict[str, list[RunSpec]] = {}
    for (curriculum, _), members in by_seed.items():
        if len(members) < 2:
            continue
        if curriculum not in target_free:
            target_free[curriculum] = api.target_free(registry.load("curricula", curriculum))
        if not target_free[curriculum]:
            continue
        classes: dict[str, list[RunSpec]] = {}
        for r in members:
            classes.setdefault(_untargeted(resolved[(r.target, curriculum)]), []).append(r)
        for group in classes.values():
            cfgs = [resolved[(r.target, curriculum)] for r in group]
            env_targets = [c.env.target for c in cfgs]
            if len(group) < 2 or len(set(env_targets)) < len(group):
                continue
            env_key = json.dumps(cfgs[0].env.model_dump(mode="json"), sort_keys=True)
            if env_key not in extras:
                extras[env_key] = cfgmod.protocol_extra_targets(cfgs[0])
            if set(env_targets) & set(extras[env_key]):
                continue
            out.update({r.run_id: group for r in group})
    return out


def shared_config(host: RunConfig, others: list[RunConfig]) -> RunConfig:
    """``host`` also evaluated on the env targets of ``others`` (``train.eval_targets``)."""
    also = [*host.train.eval_targets]
    also += [c.env.target for c in others if c.env.target and c.env.target not in also]
    return host.model_copy(update={"train": host.train.model_copy(update={"eval_targets": also})})


def _separate(
    folder: ExperimentDir, shared_id: str, group: list[RunSpec], base: Path | None
) -> bool:
    """Whether a shareable group stays separate runs, as an older sprl made them: some of them
    have a checkpoint here (and the shared run has none), or, for ``--with``, the base
    experiment holds some of them complete and not the shared run (so they are reused)."""
    started = (RunState.RESUME, RunState.COMPLETE)
    if RunDir(folder.run_path(shared_id)).state() in started:
        return False
    if any(RunDir(folder.run_path(r.run_id)).state() in started for r in group):
        return True
    if base is None:
        return False
    b = ExperimentDir(base)
    if RunDir(b.run_path(shared_id)).is_complete:
        return False
    return any(RunDir(b.run_path(r.run_id)).is_complete for r in group)


def plan(
    name_or_file: str,
    profile: str,
    seeds: str | None,
    only: str | None,
    out_dir: Path | None,
    skip_missing: bool,
    additions: list[str] | None = None,
    claims: list[str] | None = None,
    base: Path | None = None,
) -> Plan:
    """Load the spec, expand and resolve its runs, and decide what each needs.

    ``additions`` (``--with`` items) and ``claims`` (``--claim``) extend the spec first
    (:mod:`sprlcli.benchmark`); with ``additions``, ``base`` (``--base``, or the spec's own
    default folder) is the experiment whose complete runs are reused.

    The runs of a curriculum that never reads the target are shared (:func:`shareable`): one
    run ``mu1+mu2/CURRICULUM/seedN`` trains once and is evaluated on each target, as a run on
    it would be, so the results are the same as separate runs'. A folder that already holds
    such runs separately (an older sprl made them) keeps them separate.
    """
    from sprlcli import benchmark
    from sprlcli import config as cfgmod
    from sprlcli.specs import expand, find_spec, load_spec, parse_only, parse_seeds, profile_of

    spec_path = find_spec(name_or_file)
    spec = load_spec(spec_path)
    base_name, added = spec.name, [benchmark.parse_with(a) for a in additions or []]
    if added or claims:
        spec = benchmark.extend_spec(spec, added, claims or [])
    profile_of(spec, profile)
    # "" is a value (an unset shell variable, most often), not "every seed / curriculum".
    seed_list = parse_seeds(seeds) if seeds is not None else None
    only_list = parse_only(only, spec, profile) if only is not None else None
    runs = expand(spec, profile, seed_list, only_list)
    folder = ExperimentDir(Path(out_dir) if out_dir else default_folder(spec.name, profile))
    folder.check_usable()
    found = benchmark.check_base(base, default_folder(base_name, profile)) if added else None
    where = f"spec {spec_path}"
    # Resolve once per (target, curriculum): the seed changes nothing the plugins check.
    resolved: dict[tuple[str, str], RunConfig] = {}
    missing: dict[tuple[str, str], str] = {}
    for r in runs:
        key = (r.target, r.curriculum)
        if key in resolved or key in missing:
            continue
        probe = r.config.model_copy(deep=True)
        try:
            resolved[key] = cfgmod.resolve(probe, f"{where}, run {r.run_id}")
        except PluginError as exc:
            missing[key] = exc.message
    if missing and not skip_missing:
        lines = []
        for (t, c), msg in missing.items():
            ids = [r.run_id for r in runs if (r.target, r.curriculum) == (t, c)]
            lines.append(f"runs {ids[0]}" + (f" .. {ids[-1]}" if len(ids) > 1 else "") + f": {msg}")
        raise PluginError(
            f"spec {spec_path} names plugins that are not available: "
            + " ".join(lines)
            + " Install them, or pass --skip-missing to run the rest."
        )
    groups = shareable(spec, runs, resolved)
    planned = []
    for r in runs:
        key = (r.target, r.curriculum)
        path = folder.run_path(r.run_id)
        if key in missing:
            planned.append(PlannedRun(r, path, RunState.MISSING, reason=missing[key]))
            continue
        shared: list[View] = []
        group = groups.get(r.run_id, [])
        shared_id = SHARED_JOIN.join(g.target for g in group) + f"/{r.curriculum}/seed{r.seed}"
        if group and not _separate(folder, shared_id, group, found):
            if r is not group[0]:
                continue  # planned with the group's first run
            others = [resolved[(g.target, g.curriculum)] for g in group[1:]]
            config = shared_config(r.config, others)
            r, path = (
                RunSpec(shared_id, r.target, r.curriculum, r.seed, config),
                folder.run_path(shared_id),
            )
            shared = [View(group[0])] + [
                View(g, c.env.target) for g, c in zip(group[1:], others, strict=True)
            ]
            host = shared_config(resolved[key], others)
        else:
            host = resolved[key]
        cfg = host.model_copy(update={"train": host.train.model_copy(update={"seed": r.seed})})
        run_dir = RunDir(path)
        state = run_dir.state()
        done = 0
        if state in (RunState.COMPLETE, RunState.RESUME):
            done = run_dir.iterations_done()
            a, b = comparable(run_dir.read_config()), comparable(cfg)
            if a != b:
                raise ConfigError(
                    f"run {r.run_id} in {folder.path} was made with a different configuration "
                    f"({_first_difference(a, b)}). Use another --out, or delete {path} to "
                    "run it again."
                )
        planned.append(PlannedRun(r, path, state, done, cfg, shared=shared))
    return Plan(
        spec,
        spec_path,
        profile,
        folder,
        planned,
        spec_yaml=benchmark.spec_yaml(spec) if (added or claims) else None,
        base_name=base_name,
        additions=[a.name for a in added],
        base=found,
    )


def default_folder(spec_name: str, profile: str) -> Path:
    """Where ``sprl reproduce SPEC --profile PROFILE`` puts its experiment by default."""
    return Path("experiments") / f"{spec_name}-{profile}"


# --------------------------------------------------------------------------- the folder


@dataclass
class RunRecord:
    """A run of an experiment as the report reads it."""

    run_id: str
    target: str
    curriculum: str
    seed: int
    path: Path
    complete: bool
    rows: list[dict[str, str]] = field(default_factory=list)


@dataclass
class Experiment:
    """An experiment folder read back: its spec copy, profile, runs and record."""

    path: Path
    spec: Spec
    profile: str
    runs: list[RunRecord]
    meta: dict[str, Any]

    @property
    def enforce_claims(self) -> bool:
        prof = self.spec.profiles.get(self.profile)
        return prof.enforce_claims if prof else True


class ExperimentDir:
    """An experiment folder on disk (see the module docstring for its layout)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)

    @property
    def record_path(self) -> Path:
        return self.path / EXPERIMENT_FILE

    @property
    def spec_copy(self) -> Path:
        return self.path / SPEC_COPY

    @property
    def is_experiment(self) -> bool:
        """Whether ``sprl reproduce`` has written its record here."""
        return self.record_path.is_file()

    def run_path(self, run_id: str) -> Path:
        return self.path / RUNS_FOLDER / run_id

    def check_usable(self) -> None:
        """Refuse an --out that cannot be an experiment folder, before anything is planned."""
        for folder in (self.path, *self.path.parents):
            if folder.exists():
                if not folder.is_dir():
                    raise ConfigError(
                        f"--out {self.path}: {folder} exists and is not a folder; give a folder "
                        "for the experiment."
                    )
                break
        if self.path.is_dir() and not self.is_experiment:
            # Only a lock file may be there already (a first attempt stopped before planning).
            others = sorted(p.name for p in self.path.iterdir() if p.name != LOCK_FILE)
            if others:
                raise ConfigError(
                    f"--out {self.path} already exists and is not a sprl reproduce folder (it "
                    f"has no {EXPERIMENT_FILE}; it holds e.g. '{others[0]}'). sprl reproduce "
                    "writes its report, tables and runs into the folder, so nothing was "
                    "changed: give a new or empty folder."
                )

    @contextlib.contextmanager
    def lock(self) -> Iterator[None]:
        """One ``sprl reproduce`` per experiment folder at a time."""
        try:
            import fcntl
        except ImportError:  # not on POSIX: no lock
            yield
            return
        try:
            self.path.mkdir(parents=True, exist_ok=True)
            fh = open(self.path / LOCK_FILE, "a")  # noqa: SIM115 - "a": opening changes nothing
        except OSError as exc:
            raise ConfigError(
                f"cannot write the experiment folder {self.path} ({exc.strerror or exc}); "
                "choose another --out."
            ) from None
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            fh.close()
            raise ConfigError(
                f"another `sprl reproduce` is running on {self.path}; wait for it or use "
                "another --out."
            ) from None
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)
            fh.close()

    # -- the record -----------------------------------------------------------------------------

    def read_record(self) -> dict[str, Any]:
        """experiment.json, or a ConfigError naming the file if it is not a valid record."""
        path = self.record_path
        try:
            meta = json.loads(path.read_text())
        except (OSError, ValueError) as exc:  # ValueError: JSON and UTF-8 decoding errors
            raise ConfigError(
                f"{path} cannot be read ({reason(exc)}); it is written by `sprl "
                "reproduce` and can be recreated by running the same command again."
            ) from None
        if not isinstance(meta, dict) or not isinstance(meta.get("runs", []), list):
            raise ConfigError(
                f"{path} is not an experiment record (expected a mapping with 'runs')."
            )
        fmt = meta.get("format", 1)
        if not isinstance(fmt, int) or isinstance(fmt, bool) or fmt < 1:
            raise ConfigError(
                f"{path} names the record format {excerpt(fmt)}, which is not a positive "
                "integer; `sprl reproduce` writes this file."
            )
        if fmt > RECORD_FORMAT:
            raise ConfigError(
                f"{path} is written in record format {fmt} by a newer sprl; this sprl "
                f"({__version__}) reads formats up to {RECORD_FORMAT}, and would misread its "
                "runs. Upgrade sprl to report on or resume this experiment."
            )
        return meta

    def write_record(self, plan: Plan) -> None:
        """Write spec.yaml and experiment.json for ``plan``: every run ever requested here
        (runs an earlier command asked for stay listed), in the spec's order. A file whose
        content would not change (but for the record's ``updated`` time) is not rewritten."""
        from sprlcli.specs import spec_digest

        old = self.read_record() if self.record_path.exists() else {}
        if old and (old.get("spec") != plan.spec.name or old.get("profile") != plan.profile):
            raise ConfigError(
                f"{self.path} holds experiment '{old.get('spec')}' profile "
                f"'{old.get('profile')}', not '{plan.spec.name}' profile '{plan.profile}'. Use "
                "another --out."
            )
        runs = {r["run_id"]: r for r in old.get("runs", [])}
        for planned in plan.runs:
            if planned.state is RunState.MISSING:
                continue
            for view in planned.views:
                r = view.run
                entry: dict[str, Any] = {
                    "run_id": r.run_id,
                    "target": r.target,
                    "curriculum": r.curriculum,
                    "seed": r.seed,
                    "path": str(Path(RUNS_FOLDER) / planned.run.run_id),
                }
                if view.eval_target is not None:
                    entry["eval_target"] = view.eval_target
                runs[r.run_id] = entry  # this plan's layout wins over an earlier command's
        order = {t.name: i for i, t in enumerate(plan.spec.targets)}
        corder = {c: i for i, c in enumerate(plan.spec.curricula)}
        meta = {
            "format": RECORD_FORMAT,
            "spec": plan.spec.name,
            "profile": plan.profile,
            "spec_file": str(Path(plan.spec_path).resolve()),
            "spec_sha256_16": spec_digest(plan.spec_path),
            "created": old.get("created", time.strftime("%Y-%m-%dT%H:%M:%S%z")),
            "updated": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
            "runs": sorted(
                runs.values(),
                key=lambda r: (
                    order.get(r["target"], 99),
                    corder.get(r["curriculum"], 99),
                    r["seed"],
                ),
            ),
        }
        # An unchanged record and spec copy are left alone: the report's inputs digest counts
        # their modification times, so rewriting them would redraw every plot on each rerun.
        spec_text = plan.spec_yaml or Path(plan.spec_path).read_text()
        if not _same_text(self.spec_copy, spec_text):
            atomic_write(self.spec_copy, spec_text)
        if {**old, "updated": None} != {**meta, "updated": None}:
            atomic_write(self.record_path, json.dumps(meta, indent=2))

    def load(self) -> Experiment:
        """The experiment as the report reads it: spec copy, record and every run's metrics."""
        from sprlcli.specs import load_spec

        meta_path = self.record_path
        if not meta_path.exists():
            raise ConfigError(
                f"{self.path} is not an experiment folder (no {EXPERIMENT_FILE}); "
                "`sprl reproduce` writes one."
            )
        meta = self.read_record()
        spec = load_spec(self.spec_copy)
        runs = []
        for r in meta["runs"]:
            try:
                run_id, target = str(r["run_id"]), str(r["target"])
                curriculum, seed = str(r["curriculum"]), int(r["seed"])
            except (KeyError, TypeError, ValueError):
                raise ConfigError(
                    f"{meta_path}: the run entry {excerpt(r)} lacks run_id, target, curriculum "
                    "or an integer seed; `sprl reproduce` writes this file."
                ) from None
            path = confined_run_path(self.path, r.get("path"), meta_path)
            run = RunDir(path)
            rows = run.read_metrics()
            eval_target = r.get("eval_target")
            if eval_target is not None:
                if not isinstance(eval_target, str) or not eval_target:
                    raise ConfigError(
                        f"{meta_path}: run {run_id} names the eval_target {excerpt(eval_target)}"
                        ", which is not a target name; `sprl reproduce` writes this file."
                    )
                _check_eval_target(rows, eval_target, run_id, meta_path)
                rows = [as_target(row, eval_target) for row in rows]
            runs.append(RunRecord(run_id, target, curriculum, seed, path, run.is_complete, rows))
        if not isinstance(meta.get("profile"), str):
            raise ConfigError(f"{meta_path} names no profile; `sprl reproduce` writes this file.")
        return Experiment(self.path, spec, meta["profile"], runs, meta)


def _check_eval_target(
    rows: list[dict[str, str]], target: str, run_id: str, meta_path: Path
) -> None:
    """A shared run's metrics that have evaluations must have them on ``target`` too."""
    evaluated = [r for r in rows if r.get("eval_episodes") not in (None, "")]
    if evaluated and not any(r.get(f"eval_{target}_episodes") not in (None, "") for r in rows):
        raise ConfigError(
            f"{meta_path}: run {run_id} is to be read as the evaluations on target "
            f"{excerpt(target)} (eval_target), but its metrics.csv has no eval_{target}_* "
            "columns. experiment.json is written by `sprl reproduce`; run the same command "
            "again to rewrite it."
        )


def as_target(row: dict[str, str], target: str) -> dict[str, str]:
    """A metrics row of a shared run as its view on ``target`` reads it: the
    ``eval_<target>_*`` columns become ``eval_*`` (replacing the run's own target's), the rest
    stays."""
    own = {f"eval_{m}" for m in EVAL_METRICS}
    # Only the target's own metric columns: eval_mu_wide_return is target mu_wide's, not mu's.
    theirs = {f"eval_{target}_{m}": f"eval_{m}" for m in EVAL_METRICS}
    out = {k: v for k, v in row.items() if k not in own and k not in theirs}
    out.update({new: row[k] for k, new in theirs.items() if k in row})
    return out


def _same_text(path: Path, text: str) -> bool:
    try:
        return path.read_text() == text
    except (OSError, UnicodeDecodeError):
        return False


def confined_run_path(exp_dir: Path, raw: Any, meta_path: Path) -> Path:
    """``exp_dir / raw`` if ``raw`` is a relative path that stays inside ``exp_dir``.

    An experiment record names its runs relative to its folder; one naming ``../other`` or
    ``/abs`` would make the report read (and average) another experiment's files. The run
    folder itself may be a symlink: ``sprl reproduce --with`` links a base experiment's
    complete runs so (:func:`sprlcli.benchmark.reuse_base_runs`); the folders above it may not.
    """
    rel = Path(raw) if isinstance(raw, str) and raw else None
    path = None
    if rel is not None and not rel.is_absolute() and ".." not in rel.parts:
        candidate = exp_dir / rel
        root, parent = exp_dir.resolve(), candidate.parent.resolve()
        if parent == root or root in parent.parents:
            path = candidate
    if path is None:
        raise ConfigError(
            f"{meta_path} names the run path {excerpt(raw)}, which is not inside {exp_dir}; "
            "run paths are relative to the experiment folder (runs/<target>/<curriculum>/"
            "seed<n>)."
        )
    return path
