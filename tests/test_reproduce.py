"""`sprl reproduce` / `sprl report` end to end on a tiny spec, claim checks, launchers."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from cli_runner import planned_states
from scipy import stats

from sprlcli.claims import check_claim, final_value, mean_sem
from sprlcli.figures import pick_iterations
from sprlcli.specs import ClaimSpec

TRAIN = {
    "iterations": 1,
    "steps_per_iteration": 512,
    "n_offset": 0,
    "n_envs": 4,
    "eval_every": 0,
    "eval_episodes": 4,
}


def tiny_spec(curricula=("default", "random"), seeds=2, claims=None, **train) -> dict:
    return {
        "name": "tiny",
        "env": {"name": "point_mass"},
        "targets": ["mu1"],
        "agent": {"name": "ppo", "params": {"n_epochs": 1, "batch_size": 128}},
        "curricula": {c: {} for c in curricula},
        "seeds": seeds,
        "train": {**TRAIN, **train},
        "evaluation": {
            "metric": "eval_discounted_return",
            "final_last": 1,
            "extra_metrics": ["eval_success_rate"],
        },
        "profiles": {"paper": {}},
        "claims": claims
        if claims is not None
        else [
            {
                "id": "holds",
                "text": "returns are below 1e9",
                "kind": "below",
                "a": "random",
                "value": 1e9,
                "test": "mean",
            },
            {
                "id": "breaks",
                "text": "returns are above 1e9",
                "kind": "above",
                "a": "default",
                "value": 1e9,
                "test": "mean",
            },
            {
                "id": "welch",
                "text": "random beats default",
                "kind": "greater",
                "a": "random",
                "b": "default",
            },
        ],
    }


def write_spec(tmp_path: Path, data: dict, name: str = "tiny.yaml") -> Path:
    path = tmp_path / name
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


# --------------------------------------------------------------------------- claims (pure)


def claim(**kw) -> ClaimSpec:
    return ClaimSpec.model_validate({"id": "c", "text": "t", "a": "x", **kw})


def test_welch_claim_matches_scipy_and_direction():
    rng = np.random.default_rng(0)
    a = list(rng.normal(5.0, 1.0, 10))
    b = list(rng.normal(3.0, 1.0, 10))
    res = check_claim(claim(kind="greater", b="y"), a, b)
    ref = stats.ttest_ind(a, b, equal_var=False, alternative="greater")
    assert res["status"] == "pass" and res["p_value"] == pytest.approx(ref.pvalue)
    assert res["p_value"] < 1e-3 and res["test"] == "welch"
    # the reverse direction is not significant, so "b does not beat a" holds
    rev = check_claim(claim(kind="greater", b="y"), b, a)
    assert rev["status"] == "fail" and rev["p_value"] > 0.99
    assert check_claim(claim(kind="not_greater", b="y"), b, a)["status"] == "pass"
    assert check_claim(claim(kind="not_greater", b="y"), a, b)["status"] == "fail"


def test_claim_edge_cases():
    # zero variance on both sides: the means decide
    res = check_claim(claim(kind="greater", b="y"), [1.0, 1.0], [0.0, 0.0])
    assert res["status"] == "pass" and res["p_value"] == 0.0
    # too few seeds for a t-test
    res = check_claim(claim(kind="greater", b="y"), [1.0], [0.0, 0.5])
    assert res["status"] == "not_checked" and "2 seeds" in res["reason"]
    # one-sample t-test below a value
    res = check_claim(
        claim(kind="below", value=0.1, metric="eval_success_rate"), [0.0, 0.02, 0.01], None
    )
    ref = stats.ttest_1samp([0.0, 0.02, 0.01], 0.1, alternative="less")
    assert res["status"] == "pass" and res["p_value"] == pytest.approx(ref.pvalue)
    assert check_claim(claim(kind="below", value=0.1), [0.0, 0.0, 0.0])["status"] == "pass"
    assert check_claim(claim(kind="below", value=0.1), [0.5, 0.5])["status"] == "fail"
    # approx: mean within tol; NaN values (no successful episode) fail the claim
    assert check_claim(claim(kind="approx", value=13, tol=5), [12.0, 16.0])["status"] == "pass"
    assert check_claim(claim(kind="approx", value=13, tol=5), [30.0, 20.0])["status"] == "fail"
    res = check_claim(claim(kind="approx", value=13, tol=5), [float("nan")])
    assert res["status"] == "fail" and "no finite value" in res["reason"]


def test_final_value_mean_sem_and_iteration_pick():
    rows = [{"eval_x": ""}, {"eval_x": "1"}, {"eval_x": ""}, {"eval_x": "3"}, {"eval_x": "5"}]
    assert final_value(rows, "eval_x", 2) == 4.0
    assert final_value(rows, "eval_x", 10) == 3.0
    assert final_value(rows, "eval_y", 1) is None
    # An evaluation where the metric is undefined (NaN: no successful episode for a success
    # length) is left out of the last K, not propagated; none defined gives NaN, not None.
    rows += [{"eval_x": "nan"}, {"eval_x": "7"}]
    assert final_value(rows, "eval_x", 3) == 6.0
    assert np.isnan(final_value([{"eval_x": "nan"}, {"eval_x": "nan"}], "eval_x", 2))
    m, s = mean_sem([1.0, 2.0, 3.0])
    assert m == 2.0 and s == pytest.approx(1.0 / np.sqrt(3))
    assert np.isnan(mean_sem([1.0])[1])
    assert pick_iterations(list(range(11)), 5) == [0, 2, 5, 8, 10]
    assert pick_iterations([0, 1], 5) == [0, 1]


# --------------------------------------------------------------------------- end to end


def test_reproduce_end_to_end_report_and_rerun(tmp_path, sprl):
    spec = write_spec(tmp_path, tiny_spec())
    exp = tmp_path / "exp"
    res = sprl("reproduce", str(spec), "--out", str(exp), "--jobs", "2")
    # every run completes; the impossible claim fails -> exit 5
    assert res.returncode == 5, res.stderr[-3000:]
    assert "breaks (mu1)" in res.stderr
    for rid in ("default/seed0", "default/seed1", "random/seed0", "random/seed1"):
        run = exp / "runs" / "mu1" / rid
        assert (run / "COMPLETE").exists() and (run / "log.txt").exists()
    assert "tiny (profile paper) target mu1" in res.stdout and "Welch" in res.stdout
    # every figure as PNG and PDF; without `plots.contexts` every curriculum gets a context plot
    for name in ("curves_mu1", "contexts_mu1_random", "contexts_mu1_default"):
        for ext in (".png", ".pdf"):
            assert (exp / "plots" / f"{name}{ext}").stat().st_size > 1000, name + ext

    # Rerun on the finished folder: nothing trains, and a failed claim still exits 5, with
    # --json too and when --only picks the runs of one curriculum. Nothing is rewritten
    # either: not the record, not the report, not a plot.
    written = sorted(exp.glob("*.*")) + sorted((exp / "plots").iterdir())
    mtimes = {p: p.stat().st_mtime_ns for p in written}
    for extra in (["--json"], ["--json", "--only", "random"]):
        again = sprl("reproduce", str(spec), "--out", str(exp), *extra)
        assert again.returncode == 5, (extra, again.stderr[-2000:])
    assert {c["id"] for c in json.loads(again.stdout)["report"]["claims"]} >= {"breaks"}
    assert {p: p.stat().st_mtime_ns for p in written} == mtimes

    rep = sprl("report", str(exp), "--json")
    assert rep.returncode == 5
    data = json.loads(rep.stdout)
    rows = {r["curriculum"]: r for r in data["rows"]}
    assert set(rows) == {"default", "random"} and rows["random"]["eval_discounted_return_n"] == 2
    # the table's numbers are the mean of the runs' final evaluations
    finals = []
    for s in (0, 1):
        lines = (exp / "runs" / "mu1" / "random" / f"seed{s}" / "metrics.csv").read_text()
        header, last = lines.strip().splitlines()[0].split(","), lines.strip().splitlines()[-1]
        finals.append(float(last.split(",")[header.index("eval_discounted_return")]))
    assert rows["random"]["eval_discounted_return_mean"] == pytest.approx(np.mean(finals))
    status = {c["id"]: c["status"] for c in data["claims"]}
    assert status["holds"] == "pass" and status["breaks"] == "fail"
    assert status["welch"] in ("pass", "fail")  # a real test on 2 seeds per side
    welch = next(c for c in data["claims"] if c["id"] == "welch")
    assert welch["p_value"] is not None and welch["alpha"] == 0.05

    md = sprl("report", str(exp), "--format", "md", "--no-plots")
    assert "| curriculum | eval_discounted_return | seeds |" in md.stdout
    assert "| breaks: returns are above 1e9 | FAIL |" in md.stdout
    iq = json.loads(sprl("report", str(exp), "--json", "--aggregate", "iqm", "--no-plots").stdout)
    r = next(r for r in iq["rows"] if r["curriculum"] == "random")
    assert r["iqm_ci_low"] <= r["eval_discounted_return_iqm"] <= r["iqm_ci_high"]
    assert {a["curriculum"] for a in iq["iqm_all"]} == {"default", "random"}
    assert sprl("report", str(exp), "--aggregate", "median").returncode == 2
    csv_out = sprl("report", str(exp), "--format", "csv", "--no-plots")
    header = csv_out.stdout.splitlines()[0].split(",")
    assert header[:4] == ["target", "curriculum", "seeds", "complete"]
    assert len(csv_out.stdout.strip().splitlines()) == 3

    # a second run finishes nothing new, and a dry run says every run is complete
    mtimes = {p: p.stat().st_mtime_ns for p in exp.glob("runs/*/*/*/metrics.csv")}
    again = sprl("reproduce", str(spec), "--out", str(exp), "--dry-run", "--json")
    assert again.returncode == 0
    assert {r["state"] for r in json.loads(again.stdout)["runs"]} == {"complete"}
    again = sprl("reproduce", str(spec), "--out", str(exp), "--no-plots")
    assert again.returncode == 5 and "4 already complete, 0 to run" in again.stderr
    assert {p: p.stat().st_mtime_ns for p in mtimes} == mtimes


@pytest.mark.slow
def test_kill_and_rerun_finishes_only_what_was_missing(tmp_path):
    spec = write_spec(tmp_path, tiny_spec(curricula=("default",), seeds=3, claims=[], iterations=2))
    exp = tmp_path / "exp"
    env = dict(os.environ, OMP_NUM_THREADS="1")
    cmd = [
        sys.executable,
        "-m",
        "sprlcli",
        "reproduce",
        str(spec),
        "--out",
        str(exp),
        "--jobs",
        "1",
        "--no-plots",
    ]
    proc = subprocess.Popen(
        cmd, env=env, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )
    deadline = time.time() + 240
    try:
        while not list(exp.glob("runs/*/*/*/COMPLETE")):
            assert proc.poll() is None and time.time() < deadline, "no run completed"
            time.sleep(0.2)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    done = [p.parent for p in exp.glob("runs/*/*/*/COMPLETE")]
    assert 1 <= len(done) < 3
    mtimes = {d: (d / "metrics.csv").stat().st_mtime_ns for d in done}
    res = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-3000:]
    assert f"3 runs, {len(done)} already complete, {3 - len(done)} to run" in res.stderr
    assert len(list(exp.glob("runs/*/*/*/COMPLETE"))) == 3
    assert {d: (d / "metrics.csv").stat().st_mtime_ns for d in done} == mtimes
    # the completed runs' logs show a single start: they were not run again
    for d in done:
        assert (d / "log.txt").read_text().count(" start ") == 1


def test_missing_plugin_is_named_and_skip_missing_runs_the_rest(tmp_path, sprl):
    data = tiny_spec(curricula=("default", "not_a_curriculum"), seeds=1, claims=[])
    spec = write_spec(tmp_path, data)
    exp = tmp_path / "exp"
    res = sprl("reproduce", str(spec), "--out", str(exp))
    assert res.returncode == 4
    assert "not_a_curriculum" in res.stderr and "mu1/not_a_curriculum/seed0" in res.stderr
    assert "--skip-missing" in res.stderr and not exp.exists()
    res = sprl("reproduce", str(spec), "--out", str(exp), "--skip-missing", "--no-plots")
    assert res.returncode == 0, res.stderr[-3000:]
    assert "skipping mu1/not_a_curriculum/seed0" in res.stderr
    assert (exp / "runs" / "mu1" / "default" / "seed0" / "COMPLETE").exists()
    assert not (exp / "runs" / "mu1" / "not_a_curriculum").exists()


def test_changed_spec_does_not_mix_into_existing_runs(tmp_path, sprl):
    spec = write_spec(tmp_path, tiny_spec(curricula=("default",), seeds=1, claims=[]))
    exp = tmp_path / "exp"
    assert sprl("reproduce", str(spec), "--out", str(exp), "--no-plots").returncode == 0
    spec = write_spec(
        tmp_path, tiny_spec(curricula=("default",), seeds=1, claims=[], eval_episodes=5)
    )
    res = sprl("reproduce", str(spec), "--out", str(exp), "--dry-run")
    assert res.returncode == 3
    assert "different configuration (train.eval_episodes: 4 on disk, 5 in the spec)" in res.stderr


def test_failed_run_reports_its_log_and_others_finish(tmp_path):
    from sprlcli.config import RunConfig, resolve
    from sprlcli.launch import Task, launch_local

    good = resolve(
        RunConfig.model_validate(
            {
                "env": {"name": "point_mass"},
                "train": TRAIN,
                "agent": {"params": {"n_epochs": 1, "batch_size": 128}},
            }
        ),
        "test",
    ).model_dump(mode="json")
    bad = json.loads(json.dumps(good))
    bad["agent"]["params"]["n_epochs"] = "many"  # SB3 fails when it trains
    tasks = [
        Task("bad", str(tmp_path / "bad"), bad, 512),
        Task("good", str(tmp_path / "good"), good, 512),
    ]
    results = launch_local(tasks, jobs=2)
    assert results["good"].status == "complete"
    assert results["bad"].status == "failed" and results["bad"].log.endswith("bad/log.txt")
    assert "Traceback" in Path(results["bad"].log).read_text()
    assert (tmp_path / "good" / "COMPLETE").exists()


@pytest.mark.slow
def test_ray_launcher_on_a_local_instance(tmp_path, sprl):
    pytest.importorskip("ray")
    spec = write_spec(tmp_path, tiny_spec(curricula=("default",), seeds=2, claims=[]))
    exp = tmp_path / "exp"
    res = sprl(
        "reproduce",
        str(spec),
        "--out",
        str(exp),
        "--launcher",
        "ray",
        "--jobs",
        "2",
        "--json",
        "--no-plots",
    )
    assert res.returncode == 0, res.stderr[-3000:]
    data = json.loads(res.stdout)
    assert sorted(r["status"] for r in data["results"]) == ["complete", "complete"]
    assert len(list(exp.glob("runs/mu1/default/seed*/COMPLETE"))) == 2
    assert data["report"]["rows"][0]["eval_discounted_return_n"] == 2


# --------------------------------------------------------------------------- IQM and figures


def test_iqm_is_the_mean_of_the_middle_half_and_its_interval_brackets_it():
    from sprlcli.claims import iqm, iqm_ci

    x = [0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 100.0]  # the outlier and 0, 1 / 6 are trimmed
    assert iqm(np.array(x)) == pytest.approx(np.mean([2.0, 3.0, 4.0, 5.0]))
    point, lo, hi = iqm_ci([x])
    assert lo <= point <= hi and hi - lo > 0
    # Stratified: resampling stays inside each target, so two constant targets give no width.
    point, lo, hi = iqm_ci([[1.0, 1.0, 1.0], [3.0, 3.0, 3.0]])
    assert (point, lo, hi) == (pytest.approx(2.0), pytest.approx(2.0), pytest.approx(2.0))
    assert all(np.isnan(v) for v in iqm_ci([[], [float("nan")]]))


def test_curriculum_styles_are_fixed_and_named_as_in_the_paper():
    from sprlcli.figures import curriculum_color, curriculum_label, metric_label

    assert [curriculum_label(c) for c in ("wb_sprl", "g_sprl", "np_sprl", "alp_gmm")] == [
        "WB-SPRL",
        "G-SPRL",
        "NP-SPRL",
        "ALP-GMM",
    ]
    assert curriculum_label("not_installed") == "not_installed"
    bundled = ["default", "random", "g_sprl", "np_sprl", "wb_sprl", "currot", "alp_gmm"]
    assert len({curriculum_color(c) for c in bundled}) == len(bundled)
    assert curriculum_color("third_party") == curriculum_color("third_party")
    assert metric_label("eval_success_rate") == "success rate on the target"
    assert metric_label("eval_feasible_success_rate", ("feasible",)) == (
        "success rate on feasible contexts"
    )


def test_context_figures_of_many_weighted_points_stay_small(tmp_path):
    """NP-SPRL's 2,500 weighted grid cells in five panels once made a 1.6 MB PDF: scatters
    of more than figures.RASTERIZE_ABOVE points are embedded as images, small ones stay vector."""
    from sprlcli import figures

    rng = np.random.default_rng(0)
    big = [(i, rng.uniform(0, 1, (2500, 2)), rng.random(2500)) for i in range(5)]
    small = [(i, rng.uniform(0, 1, (50, 2)), None) for i in range(5)]
    sizes = {}
    for name, data in (("big", big), ("small", small)):
        with figures._style() as plt:
            fig = figures._context_figure(plt, data, None, ("a", "b"), None, "C0")
            figures._save(plt, fig, tmp_path / name)
        sizes[name] = (tmp_path / f"{name}.pdf").stat().st_size
        assert (tmp_path / f"{name}.png").stat().st_size > 1000
    assert sizes["big"] < 700_000, sizes  # 2.2 MB as vector markers
    pdf = (tmp_path / "small.pdf").read_bytes()
    assert b"/Subtype /Image" not in pdf  # few points: drawn as vector markers
    assert b"/Subtype /Image" in (tmp_path / "big.pdf").read_bytes()


# --------------------------------------------------------------------------- launchers and signals


def test_sigterm_under_the_ray_launcher_cancels_its_tasks_like_ctrl_c(monkeypatch, tmp_path):
    """ray.init replaces SIGTERM's handler with sys.exit; the launcher puts sprl's back, so a
    SIGTERM cancels the tasks and stops as Ctrl-C does (exit 130), and stays graceful after."""
    import types

    from sprlcli import launch
    from sprlcli.__main__ import _terminate_as_interrupt

    calls: list[str] = []
    ray = types.ModuleType("ray")
    ray.is_initialized = lambda: False  # type: ignore[attr-defined]
    ray.init = lambda **kw: signal.signal(signal.SIGTERM, lambda s, f: sys.exit(s))  # type: ignore[attr-defined]

    def wait(pending, num_returns, timeout):
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(2.0)  # the handler runs here
        return [], pending

    ray.remote = lambda **kw: lambda fn: types.SimpleNamespace(remote=lambda t: t["run_id"])  # type: ignore[attr-defined]
    ray.wait = wait  # type: ignore[attr-defined]
    ray.cancel = lambda ref, force: calls.append(ref)  # type: ignore[attr-defined]
    ray.shutdown = lambda: calls.append("shutdown")  # type: ignore[attr-defined]
    monkeypatch.setitem(sys.modules, "ray", ray)
    config = {"train": {"steps_per_iteration": 8}}
    before = signal.signal(signal.SIGTERM, _terminate_as_interrupt)
    try:
        with pytest.raises(launch.LaunchInterrupted):
            launch.launch_ray([launch.Task("a", str(tmp_path / "a"), config, 16)], jobs=1)
        assert signal.getsignal(signal.SIGTERM) is _terminate_as_interrupt
    finally:
        signal.signal(signal.SIGTERM, before)
    assert calls == ["a", "shutdown"]


WORKER_CHILD_SIGNALS = """
import signal, subprocess, sys
from sprlcli import launch

class Conn:  # one task, then the launcher's None
    def __init__(self):
        self.queue, self.sent = [{"run_id": "a"}, None], []
    def recv(self):
        return self.queue.pop(0)
    def poll(self):
        return False
    def send(self, value):
        self.sent.append(value)

def run(task, stop):
    probe = (
        "import signal; print(signal.getsignal(signal.SIGTERM) is signal.SIG_DFL, "
        "signal.getsignal(signal.SIGINT) is signal.default_int_handler)"
    )
    return subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True).stdout

conn = Conn()
launch._worker_main(conn, run)
print(signal.getsignal(signal.SIGTERM) is launch._ignore_signal, conn.sent[0].strip())
"""


def test_a_worker_ignores_signals_but_the_programs_it_starts_do_not():
    """SIG_IGN would survive exec: a program a run starts could not be terminated."""
    out = subprocess.run(
        [sys.executable, "-c", WORKER_CHILD_SIGNALS], capture_output=True, text=True, timeout=120
    )
    assert out.returncode == 0, out.stderr[-2000:]
    # The worker has its no-op handler; its child has SIGTERM's default and Python's Ctrl-C.
    assert out.stdout.split() == ["True", "True", "True"]


# --------------------------------------------------------------------------- shared runs


def two_target_spec(share: bool = True) -> dict:
    data = tiny_spec(claims=[], seeds=1, iterations=2, eval_every=1)
    data["targets"] = ["mu1", "mu2"]
    data["share_runs"] = share
    return data


def test_a_target_free_curriculum_trains_once_and_reports_as_separate_runs(tmp_path, sprl):
    """Random never reads the target: its mu1 and mu2 runs of a seed are one shared run,
    evaluated on both targets, and the report is that of separate runs, number for number.
    Default trains on the target, so its runs stay apart."""
    shared, apart = tmp_path / "shared", tmp_path / "apart"
    said = {}
    for share, exp in ((True, shared), (False, apart)):
        spec = write_spec(tmp_path, two_target_spec(share), f"tiny_{share}.yaml")
        res = sprl("reproduce", str(spec), "--out", str(exp), "--no-plots")
        assert res.returncode == 0, res.stderr[-3000:]
        said[share] = " ".join(res.stderr.split())
    assert "3 runs for 4 results (1 shared: trained once" in said[True]
    assert "experiment" in said[False] and " 4 runs, 0 already complete" in said[False]
    runs = sorted(
        str(p.parent.relative_to(shared / "runs")) for p in shared.glob("runs/**/COMPLETE")
    )
    assert runs == ["mu1+mu2/random/seed0", "mu1/default/seed0", "mu2/default/seed0"]
    assert len(list(apart.glob("runs/**/COMPLETE"))) == 4
    meta = json.loads((shared / "experiment.json").read_text())
    assert meta["format"] == 2  # views of shared runs: an older sprl must not misread them
    record = {r["run_id"]: r for r in meta["runs"]}
    assert record["mu2/random/seed0"]["path"] == "runs/mu1+mu2/random/seed0"
    assert record["mu2/random/seed0"]["eval_target"] == "mu2"
    assert "eval_target" not in record["mu1/random/seed0"]
    # the same numbers: evaluation on mu2 draws the contexts a run on mu2 draws
    assert (shared / "results.csv").read_text() == (apart / "results.csv").read_text()
    metrics = (shared / "runs" / "mu1+mu2" / "random" / "seed0" / "metrics.csv").read_text()
    alone = (apart / "runs" / "mu2" / "random" / "seed0" / "metrics.csv").read_text()
    header, row = (line.split(",") for line in metrics.splitlines()[:2])
    header2, row2 = (line.split(",") for line in alone.splitlines()[:2])
    assert (
        row[header.index("eval_mu2_discounted_return")]
        == row2[header2.index("eval_discounted_return")]
    )
    assert (
        row[header.index("train_discounted_return")]
        == row2[header2.index("train_discounted_return")]
    )

    # A folder that holds the runs separately (an older sprl made them) keeps them: sharing
    # now is nothing to run, not a second training.
    spec = write_spec(tmp_path, two_target_spec(True), "tiny_again.yaml")
    dry = sprl("reproduce", str(spec), "--out", str(apart), "--dry-run", "--json")
    assert dry.returncode == 0, dry.stderr[-2000:]
    planned = json.loads(dry.stdout)["runs"]
    assert {r["state"] for r in planned} == {"complete"} and len(planned) == 4
    # --with on a base that holds them separately reuses them so; what it adds is shared.
    states = planned_states(
        "reproduce", spec, "--with", "acl", "--base", apart, "--out", tmp_path / "with"
    )
    assert states == {
        "mu1+mu2/acl/seed0": "new",
        "mu1/default/seed0": "reuse",
        "mu1/random/seed0": "reuse",
        "mu2/default/seed0": "reuse",
        "mu2/random/seed0": "reuse",
    }

    # A record that names a target the shared run was not evaluated on is refused, by name.
    meta = json.loads((shared / "experiment.json").read_text())
    entry = next(r for r in meta["runs"] if r["run_id"] == "mu2/random/seed0")
    entry["eval_target"] = "nope"
    (shared / "experiment.json").write_text(json.dumps(meta))
    bad = sprl("report", str(shared), "--no-write")
    assert bad.returncode == 3 and "Traceback" not in bad.stderr
    assert "run mu2/random/seed0" in bad.stderr and "no eval_nope_* columns" in bad.stderr
