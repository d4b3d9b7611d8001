"""Reproduction specs: schema errors, every bundled spec resolves, expansion and filters."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest
import yaml

from sprlcli import registry
from sprlcli.config import resolve
from sprlcli.errors import ConfigError
from sprlcli.specs import (
    Spec,
    bundled_specs,
    expand,
    find_spec,
    load_spec,
    parse_only,
    parse_seeds,
    spec_dirs,
)

BUNDLED = ("point_mass", "maze", "pick_and_place", "stump_tracks")


def tiny_spec(**over) -> dict:
    spec = {
        "name": "tiny",
        "env": {"name": "point_mass"},
        "targets": ["mu1", {"name": "mu2"}],
        "agent": {"name": "ppo", "params": {"n_epochs": 1}},
        "curricula": {"default": None, "random": {}},
        "seeds": 3,
        "train": {"iterations": 2, "steps_per_iteration": 512, "n_offset": 0, "eval_episodes": 5},
        "evaluation": {"metric": "eval_discounted_return", "final_last": 1},
        "profiles": {"paper": None, "smoke": {"iterations": 1, "seeds": [7], "targets": ["mu2"]}},
        "claims": [
            {
                "id": "c1",
                "text": "random beats default",
                "kind": "greater",
                "a": "random",
                "b": "default",
            }
        ],
    }
    spec.update(over)
    return spec


def write(tmp_path: Path, data: dict) -> Path:
    path = tmp_path / "spec.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


# --------------------------------------------------------------------------- errors


def test_unknown_key_names_file_yaml_path_and_allowed_keys(tmp_path):
    data = tiny_spec()
    data["claims"][0]["kindd"] = "greater"
    path = write(tmp_path, data)
    with pytest.raises(ConfigError) as exc:
        load_spec(path)
    msg = exc.value.message
    assert str(path) in msg
    assert "claims[0].kindd" in msg
    assert "did you mean 'kind'" in msg and "Allowed: id, text, kind, a, b" in msg
    assert exc.value.exit_code == 3


def test_bad_literal_lists_allowed_values(tmp_path):
    data = tiny_spec()
    data["claims"][0]["kind"] = "bigger"
    with pytest.raises(ConfigError) as exc:
        load_spec(write(tmp_path, data))
    msg = exc.value.message
    assert "claims[0].kind" in msg
    for allowed in ("greater", "not_greater", "above", "below", "approx"):
        assert f"'{allowed}'" in msg


def test_missing_and_nested_errors_have_paths(tmp_path):
    data = tiny_spec()
    del data["train"]["iterations"]
    data["profiles"]["smoke"]["iterationz"] = 3
    with pytest.raises(ConfigError) as exc:
        load_spec(write(tmp_path, data))
    msg = exc.value.message
    assert "train.iterations: required key missing" in msg
    assert "profiles.smoke.iterationz: unknown key; did you mean 'iterations'?" in msg


@pytest.mark.parametrize("name", ["../../evil", "/tmp/abs", ".hidden", "a b", ""])
def test_a_spec_name_must_be_a_folder_name(tmp_path, name):
    """The name makes the default experiment folder experiments/<name>-<profile>."""
    with pytest.raises(ConfigError, match="name: a spec's name names its experiment folder"):
        load_spec(write(tmp_path, tiny_spec(name=name)))


@pytest.mark.parametrize("key", ["curricula", "targets", "seeds"])
def test_an_empty_profile_subset_is_refused_not_read_as_all(tmp_path, key):
    data = tiny_spec()
    data["profiles"]["smoke"][key] = []
    with pytest.raises(ConfigError, match=rf"profiles.smoke.{key}: List should have at least 1"):
        load_spec(write(tmp_path, data))


def test_an_empty_claim_target_list_is_refused(tmp_path):
    data = tiny_spec()
    data["claims"][0]["targets"] = []
    with pytest.raises(ConfigError, match=r"claims\[0\].targets: List should have at least 1"):
        load_spec(write(tmp_path, data))


def test_train_and_profiles_are_checked_as_a_run_configs_train(tmp_path):
    """A spec's train section is TrainSection's fields (its bounds and validators) minus the
    seed; a spec that names no n_envs runs 8 envs, as specs always have."""
    data = tiny_spec()
    data["train"].update(device="gpu0", n_envs=2**20, seed=3)
    data["profiles"]["smoke"].update(device="cpu:x", loggers="csv,nope")
    with pytest.raises(ConfigError) as exc:
        load_spec(write(tmp_path, data))
    msg = exc.value.message
    assert "train.device: unknown device 'gpu0'" in msg
    assert "train.n_envs: Input should be less than or equal to 65536" in msg
    assert "train.seed: unknown key" in msg
    assert "profiles.smoke.device: unknown device 'cpu:x'" in msg
    assert "profiles.smoke.loggers: unknown logger 'nope'" in msg
    spec = load_spec(write(tmp_path, tiny_spec()))
    assert spec.train.n_envs == 8 and spec.profiles["smoke"].n_envs is None
    runs = expand(spec, "smoke")
    assert runs[0].config.train.n_envs == 8 and runs[0].config.train.iterations == 1


def test_claim_kind_needs_its_fields(tmp_path):
    data = tiny_spec(
        claims=[{"id": "x", "text": "t", "kind": "approx", "a": "random", "value": 1.0}]
    )
    with pytest.raises(ConfigError, match=r"claims\[0\]: a 'approx' claim needs tol"):
        load_spec(write(tmp_path, data))
    data = tiny_spec(
        claims=[
            {
                "id": "x",
                "text": "t",
                "kind": "greater",
                "a": "random",
                "b": "default",
                "test": "mean",
            }
        ]
    )
    with pytest.raises(ConfigError, match="test 'mean' does not apply.*allowed: welch"):
        load_spec(write(tmp_path, data))


def test_cross_references_are_checked(tmp_path):
    data = tiny_spec()
    data["profiles"]["smoke"]["curricula"] = ["wb_sprl"]
    with pytest.raises(ConfigError) as exc:
        load_spec(write(tmp_path, data))
    assert "profiles.smoke.curricula[0]: unknown curriculum 'wb_sprl'" in exc.value.message
    assert "Allowed: default, random" in exc.value.message
    data = tiny_spec()
    data["claims"][0]["targets"] = ["mu3"]
    with pytest.raises(ConfigError, match=r"claims\[0\].targets\[0\].*Allowed: mu1, mu2"):
        load_spec(write(tmp_path, data))
    data = tiny_spec(profiles={"smoke": {}})
    with pytest.raises(ConfigError, match="the 'paper' profile is required"):
        load_spec(write(tmp_path, data))


def test_find_spec_by_name_path_and_env_var(tmp_path, monkeypatch):
    assert find_spec("point_mass").name == "point_mass.yaml"
    with pytest.raises(ConfigError, match="Did you mean 'point_mass'"):
        find_spec("point_mas")
    d = tmp_path / "extra"
    d.mkdir()
    (d / "mine.yaml").write_text(yaml.safe_dump(tiny_spec()))
    monkeypatch.setenv("SPRL_REPRODUCTIONS", str(d))
    assert find_spec("mine") == d / "mine.yaml"
    assert load_spec(find_spec("mine")).name == "tiny"


def test_a_folder_argument_is_not_read_as_a_spec(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "point_mass").mkdir()  # e.g. the user's results: the bundled spec still wins
    assert find_spec("point_mass").name == "point_mass.yaml"
    exp = tmp_path / "exp"
    exp.mkdir()
    (exp / "experiment.json").write_text("{}")
    with pytest.raises(ConfigError, match=r"is a folder, not a reproduction spec.*--out"):
        find_spec(str(exp))


def test_spec_folders_are_searched_and_named_once(tmp_path, monkeypatch):
    # The checkout's reproductions/ is also the editable install's package data, and a user may
    # name it (or the working directory's) in SPRL_REPRODUCTIONS again.
    checkout = Path(__file__).resolve().parents[1] / "reproductions"
    monkeypatch.chdir(checkout.parent)
    monkeypatch.setenv("SPRL_REPRODUCTIONS", os.pathsep.join([str(checkout), str(tmp_path)]))
    dirs = [d.resolve() for d in spec_dirs()]
    assert len(dirs) == len(set(dirs))
    assert checkout in dirs and tmp_path.resolve() in dirs
    with pytest.raises(ConfigError) as err:
        find_spec("nope")
    assert str(err.value).count(str(checkout)) == 1


def test_schema_error_through_cli_exits_3(tmp_path, sprl):
    data = tiny_spec()
    data["seeds"] = "ten"
    path = write(tmp_path, data)
    res = sprl("reproduce", str(path), "--dry-run")
    assert res.returncode == 3, res.stderr
    assert str(path) in res.stderr and "seeds" in res.stderr


# --------------------------------------------------------------------------- expansion


def test_expansion_ids_order_and_profile_overrides(tmp_path):
    spec = load_spec(write(tmp_path, tiny_spec()))
    runs = expand(spec, "paper")
    assert [r.run_id for r in runs] == [
        f"{t}/{c}/seed{s}" for t in ("mu1", "mu2") for c in ("default", "random") for s in range(3)
    ]
    assert runs[0].config.train.iterations == 2 and runs[0].config.agent.params == {"n_epochs": 1}
    smoke = expand(spec, "smoke")
    assert [r.run_id for r in smoke] == ["mu2/default/seed7", "mu2/random/seed7"]
    assert smoke[0].config.train.iterations == 1 and smoke[0].config.train.seed == 7
    assert smoke[0].config.env.target == "mu2"
    # deterministic: the same expansion twice
    assert [r.config for r in expand(spec, "paper")] == [r.config for r in runs]


def test_seed_and_only_filters(tmp_path):
    spec = load_spec(write(tmp_path, tiny_spec()))
    assert parse_seeds("0-2") == [0, 1, 2]
    assert parse_seeds("0,3,5-6") == [0, 3, 5, 6]
    for bad in ("a", "3-1", ",", "\u0663", "0-\u0663"):
        with pytest.raises(ConfigError):
            parse_seeds(bad)
    runs = expand(spec, "paper", seeds=[4, 5], only=parse_only("random", spec, "paper"))
    assert [r.run_id for r in runs] == [
        "mu1/random/seed4",
        "mu1/random/seed5",
        "mu2/random/seed4",
        "mu2/random/seed5",
    ]
    with pytest.raises(ConfigError, match="no curriculum 'wb'.*Allowed: default, random"):
        parse_only("wb", spec, "paper")
    with pytest.raises(ConfigError, match="no profile 'fast'. Allowed: paper, smoke"):
        expand(spec, "fast")


def test_target_with_env_params_becomes_env_config(tmp_path):
    spec = load_spec(find_spec("stump_tracks"))
    runs = expand(spec, "smoke")
    assert runs[0].run_id == "mostly_trivial/random/seed0"
    assert runs[0].config.env.params["variant"] == "mostly_trivial"
    assert runs[0].config.env.target == "uniform"
    assert runs[0].config.agent.params["learning_starts"] == 500


# --------------------------------------------------------------------------- bundled specs


@pytest.mark.parametrize("name", BUNDLED)
def test_bundled_spec_resolves_every_run_of_every_profile(name):
    spec = load_spec(bundled_specs()[name])
    assert set(spec.profiles) >= {"paper", "quick", "smoke"}
    assert spec.validated_with.get("sprl")
    assert len(spec.claims) >= 3
    seen: dict[str, object] = {}
    for profile in spec.profiles:
        runs = expand(spec, profile)
        assert len({r.run_id for r in runs}) == len(runs)
        for r in runs:
            # resolution does not depend on the seed or the budget: check each combination once
            key = json.dumps(
                [
                    r.config.env.model_dump(),
                    r.config.agent.model_dump(),
                    r.config.curriculum.model_dump(),
                ],
                sort_keys=True,
                default=str,
            )
            if key not in seen:
                seen[key] = resolve(r.config, f"{name} {profile} {r.run_id}")
    # every curriculum's parameters are pinned: resolution adds no key the spec lacks
    for cname, params in spec.curricula.items():
        cls = registry.load("curricula", cname)
        assert set(params) == set(cls.Params.model_fields), (name, cname)


def test_point_mass_spec_pins_the_paper_table():
    spec = load_spec(bundled_specs()["point_mass"])
    assert spec.train.iterations == 200 and spec.train.steps_per_iteration == 4096
    assert spec.train.n_offset == 5 and len(spec.seeds) == 10
    assert [t.name for t in spec.targets] == ["mu1", "mu2"]
    c = spec.curricula
    assert (c["wb_sprl"]["delta"], c["wb_sprl"]["epsilon"], c["wb_sprl"]["delta_h"]) == (4, 0.25, 6)
    assert c["g_sprl"]["std_lower_bound"] == [0.2, 0.1875] and c["g_sprl"]["kl_threshold"] == 8000
    assert c["np_sprl"]["entropy_lower_bound"] == 4 and c["np_sprl"]["kl_threshold"] == 1000
    assert (c["goal_gan"]["n_rollout"], c["vds"]["n_ep"]) == (200, 3)
    assert spec.agent.params["n_epochs"] == 4 and spec.agent.params["gae_lambda"] == 0.99
    quick = expand(spec, "quick")
    assert len(quick) == 30 and {r.curriculum for r in quick} == {
        "default",
        "random",
        "g_sprl",
        "np_sprl",
        "wb_sprl",
    }


@pytest.mark.parametrize("name", BUNDLED)
def test_quick_profile_keeps_the_paper_per_run_budget(name):
    """`quick` may cut seeds and curricula only: a cut budget cannot show the claims."""
    spec = load_spec(bundled_specs()[name])
    paper, quick = expand(spec, "paper"), expand(spec, "quick")
    assert len({r.seed for r in quick}) == 3
    assert {r.curriculum for r in quick} <= {r.curriculum for r in paper}
    budget = {"iterations", "steps_per_iteration", "n_offset", "eval_every", "eval_episodes"}
    ref = paper[0].config.train.model_dump(include=budget)
    for r in quick:
        assert r.config.train.model_dump(include=budget) == ref, r.run_id
    claimed = {c.a for c in spec.claims} | {c.b for c in spec.claims if c.b}
    assert claimed & set(spec.curricula) <= {r.curriculum for r in quick}


@pytest.mark.parametrize("name", BUNDLED)
def test_reduced_budget_profiles_do_not_enforce_claims(name):
    spec = load_spec(bundled_specs()[name])
    paper = expand(spec, "paper")[0].config.train
    for pname, prof in spec.profiles.items():
        runs = expand(spec, pname)
        cut = runs[0].config.train.iterations < paper.iterations or (
            runs[0].config.train.steps_per_iteration < paper.steps_per_iteration
        )
        if cut:
            assert prof is not None and prof.enforce_claims is False, (name, pname)
    assert isinstance(Spec.model_validate(spec.model_dump()), Spec)


def test_plots_contexts_must_name_curricula_of_the_spec(tmp_path):
    data = tiny_spec()
    data["plots"] = {"contexts": ["wb_sprl"]}
    path = tmp_path / "s.yaml"
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(ConfigError, match=r"plots.contexts\[0\]: unknown curriculum 'wb_sprl'"):
        load_spec(path)


@pytest.mark.parametrize(
    ("name", "runs", "results", "shared"),
    [
        # 5 target-dependent curricula x 2 targets + 6 target-free ones once, x 10 seeds
        ("point_mass", 160, 220, {"random", "alp_gmm", "goal_gan", "acl", "plr", "vds"}),
        # the targets are env variants (env_params): a run on one is not a run on the other
        ("stump_tracks", None, None, set()),
    ],
)
def test_paper_profiles_share_the_runs_of_target_free_curricula(
    tmp_path, name, runs, results, shared
):
    from sprlcli.experiment import plan

    p = plan(name, "paper", None, None, tmp_path / "exp", skip_missing=False)
    sharing = {r.run.curriculum for r in p.runs if len(r.views) > 1}
    assert sharing == shared
    if runs is not None:
        assert (len(p.runs), p.results) == (runs, results)
    for r in p.runs:
        if len(r.views) > 1:
            targets = [v.run.target for v in r.views]
            assert r.run.run_id == f"{'+'.join(targets)}/{r.run.curriculum}/seed{r.run.seed}"
            assert r.cfg is not None and r.cfg.train.eval_targets == targets[1:]
            assert [v.eval_target for v in r.views] == [None, *targets[1:]]
    assert p.results == len(expand(load_spec(bundled_specs()[name]), "paper"))


def test_a_shared_runs_row_reads_as_a_run_on_its_other_target():
    from sprlcli.experiment import as_target

    row = {
        "iteration": "5",
        "train_return": "1.0",
        "eval_discounted_return": "2.0",
        "eval_success_rate": "0.5",
        "eval_mu2_discounted_return": "3.0",
        "eval_mu2_success_rate": "1.0",
        "eval_feasible_success_rate": "0.25",  # an env's extra target stays as it is
    }
    assert as_target(row, "mu2") == {
        "iteration": "5",
        "train_return": "1.0",
        "eval_feasible_success_rate": "0.25",
        "eval_discounted_return": "3.0",
        "eval_success_rate": "1.0",
    }
    # a target named like a metric's first word cannot take the run's own columns
    odd = {"eval_success_rate": "0.5", "eval_success_success_rate": "1.0"}
    assert as_target(odd, "success") == {"eval_success_rate": "1.0"}
    # nor target mu the columns of a target mu_wide
    wide = {"eval_return": "1", "eval_mu_return": "2", "eval_mu_wide_return": "3"}
    assert as_target(wide, "mu") == {"eval_return": "2", "eval_mu_wide_return": "3"}
