"""What a whole `sprl train` run costs, against its PPO learning (issue 13).

Run: python benchmarks/run_cost.py [--curricula wb_sprl,currot] [--iterations 200]
     [--target mu2] [--results DIR] [--report]

For each curriculum of ``reproductions/point_mass.yaml`` (all 11 by default) it trains one run
with the spec's paper settings (200 iterations x 4096 steps, n_offset 5, n_envs 16, 50 target
episodes every 5 iterations, a checkpoint every iteration, ``train.threads`` 1) on ``--target``
(mu2), seed 0. Each run is its own ``python -m sprlcli train --config FILE`` process with the
BLAS / OpenMP pools at one thread, as ``sprl reproduce`` runs its workers; the benchmark
records its wall time and CPU time (``os.wait4``, user + system) and splits the run by its own
``metrics.csv`` columns:

- learn: sum of ``learn_s`` (PPO: rollouts + update; PLR's and VDS's per-step hooks included);
- curriculum: sum of ``time_s - learn_s - eval_s`` (``observe`` + ``update`` + bookkeeping:
  ALP-GMM and GoalGAN do their fitting in ``observe``, so ``update_s`` alone would miss it);
- eval: sum of ``eval_s``;
- checkpoint: sum of ``checkpoint_s`` (writing the agent into each iteration's checkpoint);
- start-up and the rest: wall - sum(``time_s``) - sum(``checkpoint_s``): imports, building the
  session, the final model, and what every iteration does outside both columns: pickling the
  loop and curriculum state into the checkpoint, the snapshot, the metrics files (a few ms an
  iteration; GoalGAN's networks make it about 15 ms).

Per run it reports run / learn = wall / sum(learn_s) (goal <= 1.3) and the median per-iteration
curriculum time over the iterations that update / the median ``learn_s`` (goal <= 0.25). From
the runs it projects the point-mass ``paper`` profile (every curriculum x 2 targets x 10 seeds),
``--jobs`` runs at a time on as many cores, as ``sprl reproduce`` plans it: a curriculum that
reads the target trains 20 runs (mu1 is assumed to cost what mu2 does; ``--target mu1``
measures it), one that does not (Random, ALP-GMM, GoalGAN, ACL, PLR, VDS) 10 shared runs, and
its measured run is such a shared run (trained on mu1, evaluated on mu1 and mu2). The
projection is the sum over curricula of measured wall x runs / jobs. ``--no-share`` plans as
``share_runs: false`` would (20 separate runs of every curriculum).

``--n-envs N`` trains every run with N envs instead of the spec's 16 (PPO then collects the
same 4096 steps per iteration in 4096 / N steps per env): what PPO's own cost does to the
projection, as a decision about the spec rather than about sprl's overhead.

``--set KEY=VALUE`` (repeatable) changes every run's config as ``sprl train --set`` does, with
the value read as YAML (``--set curriculum.params.hidden=[64,64]``): the cost of other
settings, e.g. a cheaper VDS, as evidence for a decision about them. Keep such results apart
(``--results``); the table names the settings.

``--iterations N`` trains only N iterations (for development); the table then extrapolates
each part to 200 iterations (per-iteration parts x 200 / N, start-up once) and says so.
One-off costs inside an iteration are multiplied with it (POT's import at WB-SPRL's and
CURROT's first update, about 1 s; the first agent saves), and costs that come in bursts are
sampled coarsely (GoalGAN fits its GAN every ~9 iterations: 2 fits in a 20-iteration slice
stand for 20, where a whole run makes ~23): quote full-budget runs, not slices.
Each run's numbers are saved as ``DIR/<curriculum>.json`` (``--results``), so a long
measurement can be split into several invocations (e.g. to keep a pause of other jobs
short) and ``--report`` prints the table of everything saved. Runs from an older checkout
(``PYTHONPATH=OLD:OLD/plugins``, started outside this checkout so that it is not first on the
path, ``--label``) without ``eval_s`` / ``checkpoint_s`` columns are split as far as their
columns allow: evaluation then counts as curriculum time, checkpoints as start-up.
"""

from __future__ import annotations

import argparse
import csv
import datetime as dt
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import yaml

REPO = Path(__file__).resolve().parent.parent
SPEC = REPO / "reproductions" / "point_mass.yaml"
CURRICULA = (
    "default",
    "random",
    "g_sprl",
    "np_sprl",
    "wb_sprl",
    "currot",
    "alp_gmm",
    "goal_gan",
    "acl",
    "plr",
    "vds",
)
PAPER_ITERATIONS = 200
PAPER_RUNS_PER_CURRICULUM = 2 * 10  # targets x seeds of the paper profile
THREAD_VARS = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")
GOAL_RUN_OVER_LEARN = 1.3
GOAL_UPDATE_OVER_LEARN = 0.25


# --------------------------------------------------------------------------- one run


def run_config(
    curriculum: str,
    target: str,
    iterations: int | None,
    n_envs: int | None = None,
    share: bool = True,
) -> tuple[dict[str, Any], int]:
    """The config of the run ``sprl reproduce point_mass`` trains for ``curriculum`` on
    ``target``, seed 0, as a dict (``n_envs`` overrides the spec's ``train.n_envs``), and how
    many runs of the curriculum the paper profile trains: 20 (2 targets x 10 seeds), or 10
    for a curriculum whose runs are shared between the targets (its run then also evaluates
    on the other target). ``share`` False plans as ``share_runs: false`` would."""
    from sprlcli.experiment import plan

    with tempfile.TemporaryDirectory(prefix="run_cost_plan_") as tmp:
        spec = SPEC
        if not share:
            data = yaml.safe_load(SPEC.read_text())
            spec = Path(tmp) / SPEC.name
            spec.write_text(yaml.safe_dump({**data, "share_runs": False}, sort_keys=False))
        p = plan(str(spec), "paper", None, curriculum, Path(tmp) / "exp", skip_missing=False)
    runs = [
        r
        for r in p.runs
        if r.run.seed == 0 and any(v.run.target == target for v in r.views) and r.cfg
    ]
    if not runs or runs[0].cfg is None:
        raise SystemExit(f"{SPEC.name} has no run of {curriculum} on {target}")
    cfg = runs[0].cfg.model_dump(mode="json")
    if iterations is not None:
        cfg["train"]["iterations"] = iterations
    if n_envs is not None:
        cfg["train"]["n_envs"] = n_envs
    return cfg, len(p.runs)


def apply_set(cfg: dict[str, Any], assignment: str) -> None:
    """Apply ``a.b=value`` to ``cfg`` as ``sprl train --set`` does (the value read as YAML)."""
    from sprlcli.config import apply_set as set_in_config
    from sprlcli.config import parse_set
    from sprlcli.errors import ConfigError

    try:
        set_in_config(cfg, *parse_set(assignment))
    except ConfigError as exc:
        raise SystemExit(str(exc)) from None


def train_once(cfg: dict[str, Any], work: Path) -> dict[str, Any]:
    """Train ``cfg`` in a fresh process; wall and CPU seconds and the metrics rows."""
    work.mkdir(parents=True, exist_ok=True)
    cfg_file, out = work / "config.yaml", work / "run"
    cfg_file.write_text(yaml.safe_dump(cfg, sort_keys=False))
    env = dict(os.environ, **{v: "1" for v in THREAD_VARS}, PYTHONWARNINGS="ignore")
    cmd = [sys.executable, "-m", "sprlcli", "train", "--config", str(cfg_file)]
    cmd += ["--out", str(out), "--overwrite", "--json"]
    log = work / "train.log"
    with log.open("wb") as fh:
        start = time.perf_counter()
        proc = subprocess.Popen(cmd, env=env, stdout=fh, stderr=subprocess.STDOUT)
        # wait4 gives this child's own rusage (RUSAGE_CHILDREN would sum all children so far).
        _, status, usage = os.wait4(proc.pid, 0)
        wall = time.perf_counter() - start
    code = os.waitstatus_to_exitcode(status)
    if code != 0:
        tail = log.read_text(errors="replace").strip().splitlines()[-5:]
        raise SystemExit(f"sprl train failed ({code}): {' | '.join(tail)}")
    with (out / "metrics.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    ckpt_bytes = sum(f.stat().st_size for f in (out / "checkpoints").rglob("*") if f.is_file())
    n_ckpt = sum(1 for p in (out / "checkpoints").glob("iter_*"))
    return {
        "wall_s": wall,
        "cpu_s": usage.ru_utime + usage.ru_stime,
        "peak_rss_mib": usage.ru_maxrss / 1024,
        "checkpoint_mib": ckpt_bytes / max(1, n_ckpt) / 2**20,
        "rows": rows,
    }


# --------------------------------------------------------------------------- the split


def _col(rows: list[dict[str, str]], name: str) -> list[float] | None:
    if not rows or name not in rows[0]:
        return None
    return [float(r[name]) if r.get(name) not in (None, "") else 0.0 for r in rows]


def split(result: dict[str, Any], n_offset: int) -> dict[str, Any]:
    """A run's parts (seconds) from its metrics rows; see the module docstring."""
    rows = result["rows"]
    learn, time_s = _col(rows, "learn_s"), _col(rows, "time_s")
    update = _col(rows, "update_s")
    eval_s, ckpt = _col(rows, "eval_s"), _col(rows, "checkpoint_s")
    n = len(rows)
    evals = eval_s if eval_s is not None else [0.0] * n
    curriculum = [t - le - e for t, le, e in zip(time_s, learn, evals, strict=True)]
    updating = curriculum[n_offset:] or curriculum
    parts = {
        "iterations": n,
        "wall_s": result["wall_s"],
        "cpu_s": result["cpu_s"],
        "learn_s": sum(learn),
        "curriculum_s": sum(curriculum),
        "update_s": sum(update) if update else None,
        "eval_s": sum(eval_s) if eval_s is not None else None,
        "checkpoint_s": sum(ckpt) if ckpt is not None else None,
        "median_learn_s": statistics.median(learn),
        "median_curriculum_s": statistics.median(updating),
        "median_update_s": statistics.median(update[n_offset:] or update) if update else None,
        "checkpoint_mib": result.get("checkpoint_mib"),
        "peak_rss_mib": result.get("peak_rss_mib"),
    }
    parts["startup_s"] = result["wall_s"] - sum(time_s) - (parts["checkpoint_s"] or 0.0)
    return parts


def extrapolate(p: dict[str, Any], iterations: int = PAPER_ITERATIONS) -> dict[str, Any]:
    """``p``'s per-iteration parts scaled to ``iterations``; start-up counted once."""
    k = iterations / p["iterations"]
    out = dict(p)
    for key in ("learn_s", "curriculum_s", "update_s", "eval_s", "checkpoint_s"):
        if out[key] is not None:
            out[key] = p[key] * k
    out["wall_s"] = p["startup_s"] + (p["wall_s"] - p["startup_s"]) * k
    out["cpu_s"] = p["cpu_s"] * out["wall_s"] / p["wall_s"]
    out["iterations"] = iterations
    return out


# --------------------------------------------------------------------------- report


def machine() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{cpu}, {os.cpu_count()} cores, Python {platform.python_version()}"


def commit() -> str:
    try:
        out = subprocess.run(
            ["git", "-C", str(REPO), "describe", "--always", "--dirty"],
            capture_output=True,
            text=True,
            check=True,
        )
        return out.stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def _fmt(v: float | None, spec: str = ".1f") -> str:
    return "n/a" if v is None else format(v, spec)


def table(records: list[dict[str, Any]], jobs: int) -> str:
    lines = [
        "| curriculum | iterations | wall s | CPU s | learn s | curriculum s | eval s "
        "| checkpoint s | start-up s | run / learn | median upd / learn | ckpt MiB |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    total = total_cpu = total_learn = separate = 0.0
    for r in records:
        p = r["parts"]
        e = extrapolate(p) if p["iterations"] != PAPER_ITERATIONS else p
        # Records from before shared runs (session 11) count 20 runs per curriculum.
        count = r.get("runs_in_profile", PAPER_RUNS_PER_CURRICULUM)
        total += e["wall_s"] * count
        total_cpu += e["cpu_s"] * count
        total_learn += e["learn_s"] * count
        separate += e["cpu_s"] * PAPER_RUNS_PER_CURRICULUM
        ratio = e["wall_s"] / e["learn_s"]
        upd = p["median_curriculum_s"] / p["median_learn_s"]
        its = str(p["iterations"])
        if p["iterations"] != PAPER_ITERATIONS:
            its += f" (-> {PAPER_ITERATIONS})"
        ok_run = "" if ratio <= GOAL_RUN_OVER_LEARN else " x"
        ok_upd = "" if upd <= GOAL_UPDATE_OVER_LEARN else " x"
        lines.append(
            f"| {r['curriculum']} | {its} | {e['wall_s']:.1f} | {e['cpu_s']:.1f} "
            f"| {e['learn_s']:.1f} | {e['curriculum_s']:.1f} | {_fmt(e['eval_s'])} "
            f"| {_fmt(e['checkpoint_s'])} | {e['startup_s']:.1f} | {ratio:.2f}{ok_run} "
            f"| {upd:.2f}{ok_upd} | {_fmt(p['checkpoint_mib'], '.2f')} |"
        )
    n = len(records)
    # The mean per curriculum stands in for any curriculum not measured.
    scale = len(CURRICULA) / max(1, n)
    projected = total * scale / jobs
    projected_cpu = total_cpu * scale / jobs
    runs = round(sum(r.get("runs_in_profile", PAPER_RUNS_PER_CURRICULUM) for r in records) * scale)
    lines.append("")
    lines.append(
        f"Projected point-mass paper profile ({len(CURRICULA)} curricula x 2 targets x 10 "
        f"seeds = {len(CURRICULA) * PAPER_RUNS_PER_CURRICULUM} results from {runs} runs, at "
        f"{jobs} jobs on {jobs} cores, from these {n} runs): "
        f"{projected / 3600:.2f} h from their wall times, {projected_cpu / 3600:.2f} h from "
        "their CPU times (what the runs need when nothing else loads the cores); PPO's "
        f"learning alone is {total_learn / total:.0%} of it, "
        f"{projected_cpu * total_learn / total / 3600:.2f} h."
    )
    if runs != len(CURRICULA) * PAPER_RUNS_PER_CURRICULUM:
        lines.append(
            f"Without shared runs (share_runs: false, 20 runs of every curriculum, each costing "
            f"what its run here cost): {separate * scale / jobs / 3600:.2f} h from the CPU "
            "times, slightly more than such runs need, since a shared run also evaluates "
            "the second target."
        )
    lines.append("(x: misses the goal, run / learn <= 1.3 or median update / learn <= 0.25.)")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--curricula", default=",".join(CURRICULA))
    ap.add_argument("--target", default="mu2")
    ap.add_argument("--iterations", type=int, default=None, help="default: the spec's 200")
    ap.add_argument("--jobs", type=int, default=2, help="parallel runs of the projection")
    ap.add_argument(
        "--n-envs", type=int, default=None, help="train.n_envs for every run (default: the spec's)"
    )
    ap.add_argument("--results", type=Path, default=Path(tempfile.gettempdir()) / "sprl_run_cost")
    ap.add_argument("--report", action="store_true", help="only print the saved results")
    ap.add_argument(
        "--no-share",
        action="store_true",
        help="plan as share_runs: false (a run per target for every curriculum)",
    )
    ap.add_argument(
        "--set",
        dest="sets",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="change every run's config (YAML value), e.g. curriculum.params.hidden=[64,64]",
    )
    ap.add_argument(
        "--label",
        default=None,
        help="what to record as the commit (default: git describe of this checkout); e.g. "
        "when PYTHONPATH points the runs at another tree",
    )
    args = ap.parse_args()
    args.results.mkdir(parents=True, exist_ok=True)
    names = [c.strip() for c in args.curricula.split(",") if c.strip()]
    if not args.report:
        for name in names:
            cfg, count = run_config(
                name, args.target, args.iterations, args.n_envs, not args.no_share
            )
            for assignment in args.sets:
                apply_set(cfg, assignment)
            load = os.getloadavg()
            with tempfile.TemporaryDirectory(prefix=f"run_cost_{name}_") as tmp:
                res = train_once(cfg, Path(tmp))
            record = {
                "curriculum": name,
                "target": args.target,
                "n_envs": cfg["train"]["n_envs"],
                "runs_in_profile": count,
                "eval_targets": [cfg["env"]["target"], *cfg["train"]["eval_targets"]],
                "parts": split(res, cfg["train"]["n_offset"]),
                "settings": args.sets,
                "load_before": load,
                "load_after": os.getloadavg(),
                "date": dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds"),
                "commit": args.label or commit(),
                "machine": machine(),
            }
            (args.results / f"{name}.json").write_text(json.dumps(record, indent=1))
            p = record["parts"]
            print(
                f"{name}: wall {p['wall_s']:.1f} s, learn {p['learn_s']:.1f} s, "
                f"run/learn {p['wall_s'] / p['learn_s']:.2f}, "
                f"median curriculum/learn {p['median_curriculum_s'] / p['median_learn_s']:.2f}"
                f" (load {load[0]:.1f} -> {record['load_after'][0]:.1f})",
                flush=True,
            )
    records = []
    for name in CURRICULA:
        f = args.results / f"{name}.json"
        if f.exists() and name in names:
            records.append(json.loads(f.read_text()))
    if not records:
        return
    print()
    print(
        f"Machine: {records[0]['machine']}; commit(s): "
        f"{', '.join(sorted({r['commit'] for r in records}))}; dates "
        f"{min(r['date'] for r in records)} to {max(r['date'] for r in records)}; "
        f"load (1 min) {min(r['load_before'][0] for r in records):.1f} to "
        f"{max(r['load_after'][0] for r in records):.1f}; target {records[0]['target']}; "
        f"n_envs {', '.join(sorted({str(r.get('n_envs', 16)) for r in records}))}."
    )
    settings = sorted({" ".join(r.get("settings", [])) for r in records} - {""})
    if settings:
        print(f"Settings changed from the spec's: {'; '.join(settings)}.")
    print()
    print(table(records, args.jobs))


if __name__ == "__main__":
    main()
