"""`sprl barycenter` as a command: formats, report, plot, and bad input (exit 3, no output)."""

from __future__ import annotations

import functools
import json
import pickle
from pathlib import Path

import numpy as np
import pytest
import torch
import typer
from typer.testing import CliRunner

from sprlcli.api import Snapshot
from sprlcli.barycenter_cmd import barycenter
from sprlcli.errors import SprlError
from sprlcli.particles_io import read_particles, write_particles


def _with_exit_codes(fn):
    # What the lead's cli.main does: a SprlError becomes one paragraph and its exit code.
    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        try:
            return fn(*args, **kwargs)
        except SprlError as exc:
            typer.echo(exc.message, err=True)
            raise typer.Exit(exc.exit_code) from None

    return wrapper


app = typer.Typer()
app.command("barycenter")(_with_exit_codes(barycenter))


@app.command("version")
def _version() -> None:  # a second command keeps "barycenter" a named subcommand
    pass


@pytest.fixture(autouse=True)
def _one_torch_thread():
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def run(*args: str):
    return CliRunner().invoke(app, ["barycenter", *map(str, args)])


@pytest.fixture
def two_sets(tmp_path: Path) -> tuple[Path, Path]:
    rng = np.random.default_rng(0)
    a, b = tmp_path / "a.npy", tmp_path / "b.npy"
    np.save(a, rng.normal(0.0, 1.0, size=(400, 1)))
    np.save(b, rng.normal(5.0, 2.0, size=(400, 1)))
    return a, b


def test_1d_barycenter_written_and_reported(two_sets, tmp_path):
    a, b = two_sets
    out = tmp_path / "bary.npy"
    res = run(a, b, "--weights", "0.3", "0.7", "--out", out, "--backend", "exact")
    assert res.exit_code == 0, res.output
    z = np.load(out)
    xa, xb = np.sort(np.load(a)[:, 0]), np.sort(np.load(b)[:, 0])
    np.testing.assert_allclose(np.sort(z[:, 0]), 0.3 * xa + 0.7 * xb, atol=1e-9)
    for word in ("a.npy", "b.npy", "exact", "W2", "400"):
        assert word in res.stdout


def test_json_report_has_w2_moments_and_backend(two_sets, tmp_path):
    a, b = two_sets
    out = tmp_path / "bary.csv"
    res = run(a, b, "-w", "0.5", "-w", "0.5", "--out", out, "--json", "--backend", "exact")
    assert res.exit_code == 0, res.output
    rep = json.loads(res.stdout)
    assert rep["backend"] == "exact" and rep["converged"]
    # On the geodesic at t = 1/2 the barycenter is W2(a, b) / 2 from both ends.
    d = [row["w2"] for row in rep["inputs"]]
    assert d[0] == pytest.approx(d[1], rel=1e-6)
    xa, xb = np.load(a), np.load(b)
    assert rep["barycenter"]["mean"][0] == pytest.approx(0.5 * (xa.mean() + xb.mean()))
    quantile_avg = 0.5 * (np.sort(xa[:, 0]) + np.sort(xb[:, 0]))
    assert rep["barycenter"]["std"][0] == pytest.approx(quantile_avg.std(), rel=1e-9)
    assert read_particles(out).particles.shape == (400, 1)
    assert set(rep["seconds"]) == {"barycenter", "w2", "total"}


def test_w2_column_plan_matches_debiased_and_can_be_dropped(tmp_path):
    """The default W2 column costs no OT solve beyond the barycenter's; it agrees with the
    debiased Sinkhorn divergences computed from scratch, and --w2 none leaves it out."""
    rng = np.random.default_rng(4)
    a, b = tmp_path / "a.npy", tmp_path / "b.npy"
    np.save(a, rng.normal(0.0, 1.0, size=(300, 2)))
    np.save(b, rng.normal(3.0, 1.0, size=(300, 2)))
    reports = {}
    for mode in ("plan", "debiased", "none"):
        out = tmp_path / f"{mode}.npy"
        res = run(a, b, "--out", out, "--json", "--backend", "sinkhorn", "--w2", mode)
        assert res.exit_code == 0, res.output
        reports[mode] = json.loads(res.stdout)
    plan = [r["w2"] for r in reports["plan"]["inputs"]]
    debiased = [r["w2"] for r in reports["debiased"]["inputs"]]
    assert plan == pytest.approx(debiased, rel=0.02)
    assert plan == pytest.approx([0.5 * np.sqrt(18.0)] * 2, rel=0.1)  # W2(N(0,I), N(3,I))/2
    assert [r["w2"] for r in reports["none"]["inputs"]] == [None, None]
    assert run(a, b, "--out", tmp_path / "x.npy", "--w2", "nope").exit_code == 2


def test_train_snapshots_are_inputs_and_weights_carry_over(tmp_path):
    rng = np.random.default_rng(1)
    paths = []
    for k in range(2):
        w = rng.uniform(0.5, 1.5, size=300)
        snap = Snapshot(particles=rng.normal(3 * k, 1.0, size=(300, 2)), weights=w / w.sum())
        path = tmp_path / f"iter_{k:05d}.npz"
        # As sprl train writes them: particles, weights and representation extras.
        np.savez(path, particles=snap.particles, weights=snap.weights, mean=np.zeros(2))
        paths.append(path)
    out = tmp_path / "bary.npz"
    res = run(*paths, "--weights", "0.6", "0.4", "--out", out, "--backend", "exact", "--json")
    assert res.exit_code == 0, res.output
    got = read_particles(out)
    ref = read_particles(paths[0])
    np.testing.assert_allclose(got.weights, ref.weights)
    other = read_particles(paths[1])
    expected_mean = 0.6 * (ref.weights @ ref.particles) + 0.4 * (other.weights @ other.particles)
    np.testing.assert_allclose(got.weights @ got.particles, expected_mean, atol=1e-9)


def test_csv_with_header_and_sinkhorn_backend_and_n(tmp_path):
    rng = np.random.default_rng(2)
    a, b = tmp_path / "a.csv", tmp_path / "b.csv"
    np.savetxt(a, rng.normal(size=(200, 2)), delimiter=",", header="x,y", comments="")
    np.savetxt(b, rng.normal(size=(250, 2)) + [4.0, 0.0], delimiter=",")
    out = tmp_path / "bary.npz"
    res = run(a, b, "--out", out, "--backend", "sinkhorn", "--n", "150", "--seed", "3", "--json")
    assert res.exit_code == 0, res.output
    rep = json.loads(res.stdout)  # KeOps / GeomLoss notices must not reach stdout
    assert rep["backend"].startswith("sinkhorn/")
    z = read_particles(out)
    assert z.particles.shape == (150, 2) and z.weights is None
    np.testing.assert_allclose(z.particles.mean(axis=0), [2.0, 0.0], atol=0.25)


@pytest.mark.parametrize("d", [1, 2, 3])
def test_plot_is_drawn_for_each_dimension(tmp_path, d):
    rng = np.random.default_rng(d)
    a, b = tmp_path / "a.npy", tmp_path / "b.npy"
    np.save(a, rng.normal(size=(100, d)))
    np.save(b, rng.normal(size=(100, d)) + 2)
    plot = tmp_path / "p.png"
    res = run(a, b, "--out", tmp_path / "o.npy", "--plot", plot, "--backend", "exact")
    assert res.exit_code == 0, res.output
    assert plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert ("first two of 3 dimensions" in res.stdout) == (d == 3)


def _bad_inputs(tmp: Path) -> dict[str, tuple[list[str], str]]:
    """name -> (argv after the command, the file or option the message must name)."""
    rng = np.random.default_rng(0)
    good = tmp / "good.npy"
    np.save(good, rng.normal(size=(50, 2)))
    cases: dict[str, tuple[list[str], str]] = {}

    def case(name: str, path: Path, extra: list[str] | None = None) -> None:
        cases[name] = ([str(good), str(path), *(extra or [])], path.name)

    nan = tmp / "nan.npy"
    arr = rng.normal(size=(50, 2))
    arr[3, 1] = np.nan
    np.save(nan, arr)
    case("nan", nan)
    inf = tmp / "inf.csv"
    inf.write_text("1,2\n3,inf\n")
    case("inf", inf)
    dim3 = tmp / "dim3.npy"
    np.save(dim3, rng.normal(size=(50, 3)))
    case("dimension", dim3)
    empty = tmp / "empty.csv"
    empty.write_text("")
    case("empty file", empty)
    header_only = tmp / "header_only.csv"
    header_only.write_text("x,y\n")
    case("no rows", header_only)
    empty_npy = tmp / "empty.npy"
    np.save(empty_npy, np.zeros((0, 2)))
    case("empty array", empty_npy)
    case("missing", tmp / "missing.npy")
    obj = tmp / "obj.npy"
    np.save(obj, np.array([{"a": 1}, None], dtype=object), allow_pickle=True)
    case("object array", obj)
    pkl = tmp / "pickle.npy"
    pkl.write_bytes(pickle.dumps(np.zeros((3, 2))))
    case("pickle", pkl)
    obj_npz = tmp / "obj.npz"
    np.savez(obj_npz, particles=np.array([[1, "a"]], dtype=object))
    case("object npz", obj_npz)
    no_key = tmp / "nokey.npz"
    np.savez(no_key, points=np.zeros((3, 2)))
    case("npz without particles", no_key)
    text = tmp / "text.csv"
    text.write_text("x,y\n1,2\n3,abc\n")
    case("non-numeric csv", text)
    for name, w in {
        "negative weights": np.r_[-0.1, np.full(49, 1.1 / 49)],
        "weights not summing to 1": np.full(50, 0.03),
        "weight count": np.full(40, 1 / 40),
    }.items():
        path = tmp / f"{name.replace(' ', '_')}.npz"
        np.savez(path, particles=rng.normal(size=(50, 2)), weights=w)
        case(name, path)
    cases["--weights count"] = ([str(good), str(good), "--weights", "1.0"], "--weights")
    cases["--weights negative"] = (
        [str(good), str(good), "--weights", "1.2", "--weights", "-0.2"],
        "--weights",
    )
    cases["--weights sum"] = ([str(good), str(good), "--weights", "0.3", "0.3"], "--weights")
    exists = tmp / "exists.npz"
    exists.write_bytes(b"keep me")
    cases["existing output"] = ([str(good), str(good), "--out-exists"], "exists.npz")
    return cases


def test_every_bad_input_exits_3_names_the_file_and_writes_nothing(tmp_path):
    cases = _bad_inputs(tmp_path)
    for name, (argv, named) in cases.items():
        out = tmp_path / "out.npz"
        plot = tmp_path / "out.png"
        if "--out-exists" in argv:
            argv = [a for a in argv if a != "--out-exists"]
            out = tmp_path / "exists.npz"
        before = sorted(p.name for p in tmp_path.iterdir())
        res = run(*argv, "--out", out, "--plot", plot, "--backend", "exact")
        assert res.exit_code == 3, f"{name}: exit {res.exit_code}\n{res.output}"
        assert named in res.output, f"{name}: message does not name {named}: {res.output}"
        assert "Traceback" not in res.output
        assert sorted(p.name for p in tmp_path.iterdir()) == before, f"{name} wrote a file"
    assert (tmp_path / "exists.npz").read_bytes() == b"keep me"


def test_overwrite_replaces_an_existing_output(two_sets, tmp_path):
    a, b = two_sets
    out = tmp_path / "o.npy"
    out.write_bytes(b"old")
    assert run(a, b, "--out", out, "--backend", "exact", "--overwrite").exit_code == 0
    assert np.load(out).shape == (400, 1)


def test_exact_ot_that_cannot_fit_in_memory_is_refused_before_computing(
    two_sets, tmp_path, monkeypatch
):
    from sprlcli import barycenter_cmd

    a, b = two_sets  # 400 x 400 pairs: about 5 MB for the exact solver's matrices
    here = barycenter_cmd.available_memory()
    assert here is None or here > 2**20  # Linux: MemAvailable, in bytes
    monkeypatch.setattr(barycenter_cmd, "available_memory", lambda: 1_000_000)
    res = run(a, b, "--out", tmp_path / "o.npy", "--backend", "exact")
    assert res.exit_code == 1 and "needs about" in res.output and "--backend sinkhorn" in res.output
    assert not (tmp_path / "o.npy").exists()
    monkeypatch.setattr(barycenter_cmd, "available_memory", lambda: 10**8)
    assert run(a, b, "--out", tmp_path / "o.npy", "--backend", "exact").exit_code == 0


def test_usage_errors_exit_2(two_sets, tmp_path):
    a, _ = two_sets
    assert run(a, "--out", tmp_path / "o.npy").exit_code == 2
    assert run(a, a, "--out", tmp_path / "o.npy", "--backend", "greedy").exit_code == 2


def test_write_particles_round_trips_every_format(tmp_path):
    rng = np.random.default_rng(5)
    x = rng.normal(size=(20, 3))
    w = rng.uniform(size=20)
    w /= w.sum()
    for ext in (".npz", ".csv"):
        back = read_particles(write_particles(tmp_path / f"p{ext}", x, w))
        np.testing.assert_allclose(back.particles, x, rtol=1e-15)
        np.testing.assert_allclose(back.weights, w, rtol=1e-12)
    back = read_particles(write_particles(tmp_path / "p.npy", x))
    np.testing.assert_array_equal(back.particles, x)
    assert back.weights is None
    with pytest.raises(SprlError):
        write_particles(tmp_path / "p.npy", x)  # exists, no overwrite
    with pytest.raises(SprlError):
        write_particles(tmp_path / "q.npy", x, w)  # .npy cannot hold weights
    assert not list(tmp_path.glob(".*tmp"))
