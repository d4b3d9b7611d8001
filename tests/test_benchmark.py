"""`sprl reproduce SPEC --with mycur`: a third-party curriculum beside the spec's, reported."""

from __future__ import annotations

import json

import pytest
from cli_runner import planned_states
from test_reproduce import tiny_spec, write_spec

from sprlcli.benchmark import extend_spec, parse_claim, parse_with, spec_yaml
from sprlcli.errors import ConfigError
from sprlcli.specs import Spec, load_spec

WITH = "fixed_context:context=[2.0, 1.0]"


def test_parse_with_and_claims_and_the_extended_spec(tmp_path):
    add = parse_with("mycur:delta=4,estimator.kind=window,context=[2.0, 1.0]")
    assert add.name == "mycur"
    assert add.params == {"delta": 4.0, "estimator": {"kind": "window"}, "context": [2.0, 1.0]}
    assert parse_with("mycur").params == {}
    with pytest.raises(ConfigError, match="is not key=value"):
        parse_with("mycur:delta")

    data = tiny_spec(claims=[])
    data["profiles"]["small"] = {"curricula": ["default"]}
    spec = Spec.model_validate(data)
    ext = extend_spec(spec, [add], ["mycur > default", "random < mycur @ mu1"])
    assert ext.name == "tiny+mycur" and list(ext.curricula) == ["default", "random", "mycur"]
    assert ext.profiles["small"].curricula == ["default", "mycur"]
    assert [(c.id, c.kind, c.a, c.b, c.test) for c in ext.claims] == [
        ("asked-1", "greater", "mycur", "default", "welch"),
        ("asked-2", "greater", "mycur", "random", "welch"),
    ]
    assert ext.claims[1].targets == ["mu1"]
    copy = tmp_path / "spec.yaml"
    copy.write_text(spec_yaml(ext))
    assert load_spec(copy) == ext  # the experiment folder's copy reads back the same
    with pytest.raises(ConfigError, match="no curriculum 'wb_sprl'"):
        parse_claim("mycur > wb_sprl", 1, ext)
    with pytest.raises(ConfigError, match="expected 'A > B'"):
        parse_claim("mycur beats default", 1, ext)
    with pytest.raises(ConfigError, match="already runs 'default'"):
        extend_spec(spec, [parse_with("default")], [])


def test_with_trains_only_the_new_curriculum_and_the_report_ranks_it(
    installed_plugin, tmp_path, sprl
):
    spec = write_spec(tmp_path, tiny_spec(curricula=("default",), claims=[]))
    base = tmp_path / "base"
    res = sprl("reproduce", spec, "--out", base, "--jobs", "2", "--no-plots")
    assert res.returncode == 0, res.stderr[-3000:]

    exp = tmp_path / "mine"
    args = ["reproduce", spec, "--with", WITH, "--base", base, "--out", exp, "--no-plots"]
    states = planned_states(*args)
    assert states == {
        "mu1/default/seed0": "reuse",
        "mu1/default/seed1": "reuse",
        "mu1/fixed_context/seed0": "new",
        "mu1/fixed_context/seed1": "new",
    }
    assert not exp.exists()  # a dry run writes nothing

    res = sprl(*args, "--jobs", "2", "--claim", "fixed_context > default")
    assert res.returncode in (0, 5), res.stderr[-3000:]  # the asked claim may fail: it is real
    assert "reusing 2 complete runs" in res.stderr and "2 to run" in res.stderr
    assert "rank" in res.stdout and "asked-1" in res.stdout  # the ranked table and the claim
    for seed in (0, 1):
        linked = exp / "runs" / "mu1" / "default" / f"seed{seed}"
        source = base / "runs" / "mu1" / "default" / f"seed{seed}"
        assert linked.is_symlink() and linked.resolve() == source.resolve()
        mine = exp / "runs" / "mu1" / "fixed_context" / f"seed{seed}"
        assert (mine / "COMPLETE").exists() and not mine.is_symlink()
    assert "fixed_context" in load_spec(exp / "spec.yaml").curricula

    rep = sprl("report", exp, "--json", "--no-plots", "--claim", "default > fixed_context")
    assert rep.returncode in (0, 5), rep.stderr[-3000:]
    report = json.loads(rep.stdout)
    assert report["spec"] == "tiny+fixed_context"
    rows = {r["curriculum"]: r for r in report["rows"]}
    assert set(rows) == {"default", "fixed_context"}
    assert sorted(r["rank"] for r in rows.values()) in ([1, 2], [1, 1])
    assert all(r["eval_discounted_return_n"] == 2 for r in rows.values())
    claims = {c["id"]: c for c in report["claims"]}
    assert set(claims) == {"asked-1", "asked-2"}
    assert (claims["asked-1"]["a"], claims["asked-1"]["b"]) == ("fixed_context", "default")
    assert (claims["asked-2"]["a"], claims["asked-2"]["b"]) == ("default", "fixed_context")
    for c in claims.values():
        assert c["test"] == "welch" and c["status"] in ("pass", "fail")
        assert c["p_value"] is not None and c["n_a"] == c["n_b"] == 2
    assert (exp / "report.md").read_text().count("| rank |") == 1


def test_a_base_run_is_reused_whatever_its_loggers(tmp_path):
    """--base reuse compares configs as sprl reproduce's own plan does: mirroring metrics to
    another logger changes no result, any other field does."""
    import yaml

    from sprlcli import config as cfgmod
    from sprlcli.benchmark import _same_config
    from sprlcli.config import RunConfig

    # A base run's config.yaml is resolved, as sprl train writes it.
    cfg = cfgmod.resolve(RunConfig.model_validate({"env": {"name": "point_mass"}}), "test")
    run = tmp_path / "run"
    run.mkdir()
    stored = cfg.model_dump(mode="json")
    stored["train"]["loggers"] = ["tensorboard"]
    (run / "config.yaml").write_text(yaml.safe_dump(stored))
    assert _same_config(run, cfg)
    stored["train"]["iterations"] = cfg.train.iterations + 1
    (run / "config.yaml").write_text(yaml.safe_dump(stored))
    assert not _same_config(run, cfg)
