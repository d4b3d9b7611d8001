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

from sprlcli.atomic import atomic_write
from sprlcli.config import RunConfig
from sprlcli.errors import ConfigError, PluginError, excerpt, reason
from sprlcli.launch import Task
from sprlcli.runs import RunDir, RunState
from sprlcli.specs import RunSpec, Spec

EXPERIMENT_FILE = "experiment.json"
SPEC_COPY = "spec.yaml"
RUNS_FOLDER = "runs"
LOCK_FILE = ".lock"


# --------------------------------------------------------------------------- the plan


@dataclass
class PlannedRun:
    """One run of a plan: where it lives, what it needs next, and its resolved config."""

    run: RunSpec
    path: Path
    state: RunState
    done: int = 0  # finished iterations
    cfg: RunConfig | None = None  # None only when a plugin it needs is missing
    reason: str = ""  # why it is missing

    @property
    def to_run(self) -> bool:
        """Whether the launcher has work for it (start, restart or resume)."""
        return self.state not in (RunState.COMPLETE, RunState.MISSING)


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

    def count(self, state: RunState) -> int:
        return sum(r.state is state for r in self.runs)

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


def plan(
    name_or_file: str,
    profile: str,
    seeds: str | None,
    only: str | None,
    out_dir: Path | None,
    skip_missing: bool,
    additions: list[str] | None = None,
    claims: list[str] | None = None,
) -> Plan:
    """Load the spec, expand and resolve its runs, and decide what each needs.

    ``additions`` (``--with`` items) and ``claims`` (``--claim``) extend the spec first
    (:mod:`sprlcli.benchmark`).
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
    planned = []
    for r in runs:
        key = (r.target, r.curriculum)
        path = folder.run_path(r.run_id)
        if key in missing:
            planned.append(PlannedRun(r, path, RunState.MISSING, reason=missing[key]))
            continue
        base = resolved[key]
        cfg = base.model_copy(update={"train": base.train.model_copy(update={"seed": r.seed})})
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
        planned.append(PlannedRun(r, path, state, done, cfg))
    return Plan(
        spec,
        spec_path,
        profile,
        folder,
        planned,
        spec_yaml=benchmark.spec_yaml(spec) if (added or claims) else None,
        base_name=base_name,
        additions=[a.name for a in added],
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
        return meta

    def write_record(self, plan: Plan) -> None:
        """Write spec.yaml and experiment.json for ``plan``: every run ever requested here
        (runs an earlier command asked for stay listed), in the spec's order."""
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
            r = planned.run
            runs.setdefault(
                r.run_id,
                {
                    "run_id": r.run_id,
                    "target": r.target,
                    "curriculum": r.curriculum,
                    "seed": r.seed,
                    "path": str(Path(RUNS_FOLDER) / r.run_id),
                },
            )
        order = {t.name: i for i, t in enumerate(plan.spec.targets)}
        corder = {c: i for i, c in enumerate(plan.spec.curricula)}
        meta = {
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
        atomic_write(self.spec_copy, plan.spec_yaml or Path(plan.spec_path).read_text())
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
            runs.append(
                RunRecord(
                    run_id, target, curriculum, seed, path, run.is_complete, run.read_metrics()
                )
            )
        if not isinstance(meta.get("profile"), str):
            raise ConfigError(f"{meta_path} names no profile; `sprl reproduce` writes this file.")
        return Experiment(self.path, spec, meta["profile"], runs, meta)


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
