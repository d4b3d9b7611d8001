"""Baseline curricula (ALP-GMM, ACL, GoalGAN, PLR, VDS) driven by synthetic episodes.

No RL: a known J(c) on the 2-D point-mass box [-4, 4] x [0.5, 8] has a learnable region
where performance improves over time (or with practice) and is flat elsewhere; each method
must move its sampling where its own criterion says (progress, intermediate difficulty,
value loss, ensemble disagreement). That each resumes exactly from its state is the plugin
kit's check (tests/test_plugin_kit.py).
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from sprl_curricula.acl import ACL, cell_of, exp3s_policy, exp3s_update, normalise_min_max
from sprl_curricula.alp_gmm import ALPGMM, absolute_learning_progress, component_probabilities
from sprl_curricula.goal_gan import (
    GoalGAN,
    GoalGenerator,
    LeakyReLU01,
    NormalisedInput,
    goid_labels,
    mlp,
    train_lsgan_reference,
    xavier_init,
)
from sprl_curricula.plr import PLR, gae, max_mc_score, positive_value_loss, rank_probabilities
from sprl_curricula.vds import VDS, QEnsemble, disagreement_probabilities, train_q_ensemble

from sprlcli.api import CurriculumContext, EpisodeBatch
from sprlcli.contexts import ContextSpace, Uniform

SPACE = ContextSpace(low=np.array([-4.0, 0.5]), high=np.array([4.0, 8.0]), names=("pos", "width"))
REGION_LO, REGION_HI = np.array([1.0, 5.0]), np.array([3.0, 7.0])  # 4 / 60 of the box


def in_region(c: np.ndarray) -> np.ndarray:
    return np.all((c >= REGION_LO) & (c <= REGION_HI), axis=1)


def make_ctx(seed: int, **kw) -> CurriculumContext:
    return CurriculumContext(
        space=SPACE,
        target=Uniform(SPACE.low, SPACE.high),
        initial=lambda family: Uniform(SPACE.low, SPACE.high),
        rng=np.random.default_rng(seed),
        gamma=0.95,
        **kw,
    )


def episodes(contexts: np.ndarray, values: np.ndarray, successes=None) -> EpisodeBatch:
    n = len(contexts)
    succ = values > 0.5 if successes is None else successes
    return EpisodeBatch(
        contexts=contexts,
        discounted_returns=values,
        returns=values,
        successes=np.asarray(succ, dtype=bool),
        lengths=np.full(n, 100),
    )


def step(cur, contexts, values, successes=None) -> dict:
    batch = episodes(contexts, values, successes)
    cur.observe(batch)
    return cur.update(batch)


# --------------------------------------------------------------------------- ALP-GMM


def test_alp_is_distance_to_nearest_previous_value():
    hist_c = np.array([[0.0, 1.0], [3.0, 3.0]])
    hist_v = np.array([1.0, 5.0])
    c = np.array([[2.9, 3.0], [0.1, 1.0], [0.1, 1.05]])
    v = np.array([2.0, 1.5, 4.0])
    # nearest previous: hist[1], hist[0], then the batch's own second episode
    np.testing.assert_allclose(absolute_learning_progress(c, v, hist_c, hist_v), [3.0, 0.5, 2.5])
    assert absolute_learning_progress(c[:1], v[:1], np.zeros((0, 2)), np.zeros(0))[0] == 0.0
    np.testing.assert_allclose(component_probabilities(np.array([0.0, 1.0, 3.0])), [0, 0.25, 0.75])


def drive_alp_gmm(cur: ALPGMM, iterations: int, start: int = 0) -> list[dict]:
    infos = []
    for it in range(start, start + iterations):
        c = cur.sample(40)
        # Performance in the region rises over 30 iterations; elsewhere it never moves.
        j = np.where(in_region(c), 5.0 * min(1.0, it / 30), 0.0)
        infos.append(step(cur, c, j))
    return infos


def test_alp_gmm_concentrates_on_progress():
    cur = ALPGMM(ALPGMM.Params(), make_ctx(0))
    infos = drive_alp_gmm(cur, 20)
    assert infos[1]["bootstrapping"] and not infos[-1]["bootstrapping"]
    assert any(f["k"] >= 2 for info in infos for f in info["fits"])
    frac = in_region(cur.sample(2000)).mean()
    # uniform: 0.067; p_rand = 0.2 caps it near 0.8
    assert frac > 0.5
    snap = cur.snapshot()
    assert SPACE.contains(snap.particles).all() and in_region(snap.particles).mean() > 0.5


# --------------------------------------------------------------------------- ACL


def test_exp3s_pieces():
    w = np.zeros(4)
    pi = exp3s_policy(w, 0.2)
    np.testing.assert_allclose(pi, 0.25)
    w2 = exp3s_update(w, 2, 1.0, pi, eta=0.1, alpha=0.01)
    assert np.argmax(w2) == 2 and np.allclose(np.delete(w2, 2), w2[0])
    w3 = exp3s_update(w, 2, -1.0, pi, eta=0.1, alpha=0.01)
    assert np.argmin(w3) == 2
    assert normalise_min_max(2.0, 0.0, 4.0) == 0.0 and normalise_min_max(4.0, 0.0, 4.0) == 1.0
    assert normalise_min_max(1.0, 1.0, 1.0) == 0.0


def test_acl_concentrates_on_cells_with_progress():
    cur = ACL(ACL.Params(grid=8), make_ctx(0))  # the paper's eta = 0.01, eps = 0.2
    region_cells = in_region(cur.centers)
    assert region_cells.sum() == 4
    practice = np.zeros(len(cur.centers))
    fracs = []
    for _ in range(20):
        c = cur.sample(40)
        arms = cell_of(c, cur.centers)
        j = np.zeros(len(c))
        for i, a in enumerate(arms):
            # Every play of a learnable cell improves it a little (mastered after 100 plays).
            practice[a] += region_cells[a]
            j[i] = min(5.0, 0.05 * practice[a])
        info = step(cur, c, j)
        fracs.append(region_cells[arms].mean())
    assert info["bandit_updates"] > 0 and info["alp_max"] > 0
    assert cur.policy()[region_cells].sum() > 0.4  # 4 of 64 cells: 0.0625 when uniform
    assert np.mean(fracs[-5:]) > 0.4
    samples = cur.sample(500)
    assert SPACE.contains(samples).all()


# --------------------------------------------------------------------------- GoalGAN


def goid_region(c: np.ndarray) -> np.ndarray:
    return (c[:, 0] > 0) & (c[:, 1] > 4)


def small_gan_params(**kw) -> GoalGAN.Params:
    base = dict(
        generator_layers=[32, 32],
        discriminator_layers=[32, 32],
        n_rollout=50,
        gan_steps=150,
        pretrain_steps=100,
        rollouts_per_goal=4,
    )
    return GoalGAN.Params(**{**base, **kw})


def drive_goal_gan(cur: GoalGAN, iterations: int, env_rng: np.random.Generator) -> list[dict]:
    infos = []
    for _ in range(iterations):
        c = cur.sample(40)
        # Intermediate difficulty (success 0.5) for x > 0, y > 4; x < 0 easy; the rest impossible.
        p = np.where(goid_region(c), 0.5, np.where(c[:, 0] < 0, 1.0, 0.0))
        s = env_rng.random(len(c)) < p
        infos.append(step(cur, c, s.astype(float), s))
    return infos


def test_goid_labels():
    np.testing.assert_array_equal(
        goid_labels(np.array([0.0, 0.25, 0.5, 0.75, 1.0]), 0.25, 0.75), [0, 1, 1, 1, 0]
    )


@pytest.mark.parametrize(
    ("gan", "replay"), [("reference", "once"), ("plain", "labelled"), ("reference", "labelled")]
)
def test_goal_gan_generates_goals_of_intermediate_difficulty(gan, replay):
    cur = GoalGAN(small_gan_params(gan=gan, replay=replay), make_ctx(1))
    before = goid_region(cur.snapshot().particles).mean()
    infos = drive_goal_gan(cur, 15, np.random.default_rng(1))
    trainings = [t for info in infos for t in info["trainings"]]
    # 600 episodes of 4 rollouts per goal: 3 trainings of 50 goals, fewer when replays
    # take episodes without being labelled
    assert len(trainings) == (2 if replay == "once" else 3)
    assert all(t["trained"] for t in trainings)
    assert infos[-1]["success_buffer"] > 0  # easy goals were mastered and kept for replay
    after = goid_region(cur.snapshot().particles).mean()
    # the region is 27% of the box; replay of easy goals (p_success) and noise dilute it
    assert before < 0.4 and after > 0.5
    assert SPACE.contains(cur.sample(100)).all()


def _unfrozen_lsgan_steps(g, d, g_opt, d_opt, goals, labels, steps, batch, noise_dim, rng):
    """The LSGAN loop as written before the generator step froze D (the specification)."""
    from sprl_curricula.goal_gan import lsgan_discriminator_loss, lsgan_generator_loss

    x_all = torch.as_tensor(goals, dtype=torch.float32)
    y_all = torch.as_tensor(labels, dtype=torch.float32)
    for _ in range(steps):
        idx = torch.as_tensor(rng.integers(len(x_all), size=batch))
        z = torch.as_tensor(rng.standard_normal((batch, noise_dim)), dtype=torch.float32)
        with torch.no_grad():
            fake = g(z)
        d_loss = lsgan_discriminator_loss(
            d(x_all[idx]).squeeze(-1), y_all[idx], d(fake).squeeze(-1)
        )
        d_opt.zero_grad()
        d_loss.backward()
        d_opt.step()
        z = torch.as_tensor(rng.standard_normal((batch, noise_dim)), dtype=torch.float32)
        g_loss = lsgan_generator_loss(d(g(z)).squeeze(-1))
        g_opt.zero_grad()
        g_loss.backward()
        g_opt.step()


def test_plain_lsgan_steps_match_the_unfrozen_loop_bit_for_bit():
    from sprl_curricula.goal_gan import GoalGenerator, mlp, train_lsgan

    def build():
        torch.manual_seed(3)
        g = GoalGenerator(2, [16, 16], SPACE.low, SPACE.high)
        d = mlp([2, 16, 1])
        opts = [torch.optim.RMSprop(m.parameters(), lr=1e-3, foreach=True) for m in (g, d)]
        return g, d, *opts

    data = np.random.default_rng(0)
    goals = SPACE.uniform(50, data)
    labels = (data.random(50) < 0.4).astype(float)
    ours, ref = build(), build()
    train_lsgan(*ours, goals, labels, 20, 8, 2, np.random.default_rng(1))
    _unfrozen_lsgan_steps(*ref, goals, labels, 20, 8, 2, np.random.default_rng(1))
    for a, b in zip(ours[0].state_dict().values(), ref[0].state_dict().values(), strict=True):
        assert torch.equal(a, b)
    for a, b in zip(ours[1].state_dict().values(), ref[1].state_dict().values(), strict=True):
        assert torch.equal(a, b)
    assert all(p.requires_grad for p in ours[1].parameters())  # D trainable again


def test_reference_batches_run_through_the_goals_in_order_and_wrap_around():
    from sprl_curricula.goal_gan import reference_batch

    np.testing.assert_array_equal(reference_batch(5, 8, 3), np.arange(5))  # all, when few
    batches = [reference_batch(10, 4, k).tolist() for k in range(4)]
    assert batches == [[0, 1, 2, 3], [4, 5, 6, 7], [8, 9, 0, 1], [2, 3, 4, 5]]


def test_reference_lsgan_step_trains_d_on_labelled_and_generated_goals_together():
    """One joint discriminator batch with targets b / a / a, and the generator pushed
    towards c: after training on good goals in one corner, D rates them above the rest and
    G's goals move there."""

    torch.manual_seed(0)
    g = GoalGenerator(2, [32, 32], SPACE.low, SPACE.high, SPACE.high - SPACE.low)
    d = NormalisedInput(mlp([2, 32, 32, 1], LeakyReLU01), SPACE.low, SPACE.high)
    xavier_init(g)
    xavier_init(d)
    opts = [torch.optim.RMSprop(m.parameters(), lr=1e-3) for m in (g, d)]
    data = np.random.default_rng(0)
    goals = SPACE.uniform(200, data)
    labels = in_region(goals).astype(float)
    d_loss, g_loss = train_lsgan_reference(
        g, d, *opts, goals, labels, 400, 64, 2, np.random.default_rng(1)
    )
    assert np.isfinite([d_loss, g_loss]).all()
    with torch.no_grad():
        rating = d(torch.as_tensor(goals, dtype=torch.float32)).squeeze(-1).numpy()
        fake = g(torch.randn(500, 2)).numpy()
    # D rates the good goals above the bad ones (not at b: G's goals, rated a, sit there too)
    assert rating[labels == 1].min() > rating[labels == 0].mean()
    assert in_region(fake).mean() > 0.3  # 4 / 60 of the box when uniform
    assert all(p.requires_grad for p in d.parameters())


def _reference_code_lsgan_steps(g_net, d_net, g_opt, d_opt, x, y, steps, batch, rng):
    """The reference code's FCGAN.train, written out on normalised goals x: minibatches taken
    in order and wrapping around (all of x when there are no more than ``batch``), one
    discriminator step on them stacked with G's batch (targets 2y - 1, and -1 for generated),
    then one generator step on the same noise."""
    start = 0
    for _ in range(steps):
        if len(x) <= batch:
            real_x, real_y = x, y
        else:
            idx = [(start + i) % len(x) for i in range(batch)]
            real_x, real_y = x[idx], y[idx]
            start = (start + batch) % len(x)
        z = torch.as_tensor(rng.standard_normal((batch, 2)), dtype=torch.float32)
        with torch.no_grad():
            fake = torch.tanh(g_net(z))
        target = torch.cat([2 * real_y - 1, -torch.ones(batch)])
        loss = ((target - d_net(torch.cat([real_x, fake])).squeeze(-1)) ** 2).mean()
        d_opt.zero_grad()
        loss.backward()
        d_opt.step()
        loss = ((d_net(torch.tanh(g_net(z))).squeeze(-1) - 1) ** 2).mean()
        g_opt.zero_grad()
        loss.backward()
        g_opt.step()


@pytest.mark.parametrize("n_goals", [50, 150])  # fewer than a batch, and wrapping around
def test_reference_gan_steps_are_the_reference_codes(n_goals):
    """train_lsgan_reference on sprl's modules (goals in the box, D normalising them) takes the
    steps the reference code takes on normalised goals, up to float rounding."""
    import copy

    torch.manual_seed(0)
    g_net, d_net = mlp([2, 16, 16, 2]), mlp([2, 16, 16, 1], LeakyReLU01)
    xavier_init(g_net)
    xavier_init(d_net)
    ref_g, ref_d = copy.deepcopy(g_net), copy.deepcopy(d_net)
    g = GoalGenerator(2, [16, 16], SPACE.low, SPACE.high, SPACE.high - SPACE.low)
    g.net.load_state_dict(g_net.state_dict())
    d = NormalisedInput(d_net, SPACE.low, SPACE.high)
    data = np.random.default_rng(0)
    goals = SPACE.uniform(n_goals, data)
    labels = (data.random(n_goals) < 0.4).astype(float)
    ours = [torch.optim.RMSprop(m.parameters(), lr=1e-3) for m in (g, d)]
    theirs = [torch.optim.RMSprop(m.parameters(), lr=1e-3) for m in (ref_g, ref_d)]
    train_lsgan_reference(g, d, *ours, goals, labels, 30, 64, 2, np.random.default_rng(1))
    centre, width = (SPACE.low + SPACE.high) / 2, SPACE.high - SPACE.low
    x = torch.as_tensor((goals - centre) / width, dtype=torch.float32)
    y = torch.as_tensor(labels, dtype=torch.float32)
    _reference_code_lsgan_steps(ref_g, ref_d, *theirs, x, y, 30, 64, np.random.default_rng(1))
    for mine, ref in ((g.net, ref_g), (d.net, ref_d)):
        for a, b in zip(mine.parameters(), ref.parameters(), strict=True):
            torch.testing.assert_close(a, b, atol=1e-5, rtol=1e-4)
    assert not torch.allclose(g.net[0].weight, g_net[0].weight)  # the steps did move G


def _rmsprop_run(opt_cls, steps, start=None):
    """A small net trained ``steps`` steps by opt_cls(lr=1e-2) on a fixed regression, its last
    layer's bias frozen (no gradient: skipped by the step); optionally from (net, opt) state."""
    torch.manual_seed(0)
    net = mlp([3, 8, 1])
    net[2].bias.requires_grad_(False)
    if opt_cls is torch.optim.RMSprop:
        opt = opt_cls(net.parameters(), lr=1e-2, foreach=True)
    else:
        opt = opt_cls(net.parameters(), lr=1e-2)
    if start is not None:
        net.load_state_dict(start[0])
        opt.load_state_dict(start[1])
    data = np.random.default_rng(1)
    x = torch.as_tensor(data.standard_normal((32, 3)), dtype=torch.float32)
    y = x.sum(dim=1, keepdim=True) ** 2
    for _ in range(steps):
        opt.zero_grad()
        ((net(x) - y) ** 2).mean().backward()
        opt.step()
    return net, opt


def test_lean_rmsprop_steps_as_torch_rmsprop_bit_for_bit():
    import copy

    from sprl_curricula._baselines import LeanRMSprop

    torch_net, torch_opt = _rmsprop_run(torch.optim.RMSprop, 7)
    lean_net, lean_opt = _rmsprop_run(LeanRMSprop, 7)
    for a, b in zip(torch_net.parameters(), lean_net.parameters(), strict=True):
        assert torch.equal(a, b)
    ours, theirs = lean_opt.state_dict(), torch_opt.state_dict()
    assert ours["param_groups"] == theirs["param_groups"]
    assert ours["state"].keys() == theirs["state"].keys()  # the frozen bias has no state
    for k, st in theirs["state"].items():
        for name in ("step", "square_avg"):
            assert torch.equal(ours["state"][k][name], st[name])
            assert ours["state"][k][name].dtype == st[name].dtype
    # state_dicts are interchangeable: torch's resumes as lean and goes on the same
    start = (copy.deepcopy(torch_net.state_dict()), copy.deepcopy(torch_opt.state_dict()))
    resumed, _ = _rmsprop_run(LeanRMSprop, 3, start)
    straight, _ = _rmsprop_run(torch.optim.RMSprop, 10)
    for a, b in zip(resumed.parameters(), straight.parameters(), strict=True):
        assert torch.equal(a, b)
    assert not torch.equal(resumed[0].weight, torch_net[0].weight)  # it did step on
    lean_opt.zero_grad()
    assert all(p.grad is None for p in lean_net.parameters())


def test_the_reference_gan_is_built_as_the_reference_code_builds_it():
    from sprl_curricula.goal_gan import NormalisedInput

    cur = GoalGAN(small_gan_params(pretrain_steps=0), make_ctx(0))
    assert isinstance(cur.discriminator, NormalisedInput)
    acts = [m for m in cur.discriminator.modules() if isinstance(m, torch.nn.LeakyReLU)]
    assert len(acts) == 2 and all(a.negative_slope == 0.1 for a in acts)
    np.testing.assert_allclose(cur.generator.half_range.numpy(), SPACE.high - SPACE.low)
    for net in (cur.generator, cur.discriminator):
        for layer in net.modules():
            if isinstance(layer, torch.nn.Linear):
                assert torch.count_nonzero(layer.bias) == 0
                bound = np.sqrt(6.0 / (layer.in_features + layer.out_features))  # Xavier
                assert float(layer.weight.detach().abs().max()) <= bound
    plain = GoalGAN(small_gan_params(pretrain_steps=0, gan="plain"), make_ctx(0))
    assert not any(isinstance(m, torch.nn.LeakyReLU) for m in plain.discriminator.modules())


def test_a_snapshot_replays_with_the_share_of_episodes_that_replay():
    params = small_gan_params(
        pretrain_steps=0, p_success=0.5, rollouts_per_goal=3, delta_noise=0.0, replay="once"
    )
    cur = GoalGAN(params, make_ctx(4))
    assert cur.replay_share() == pytest.approx(0.5 / (0.5 + 3 * 0.5))  # 0.25
    cur.success_buffer = np.array([[-3.5, 1.0]])
    c = cur.sample(4000)
    played = np.all(c == cur.success_buffer[0], axis=1).mean()
    shown = np.all(cur.snapshot().particles == cur.success_buffer[0], axis=1).mean()
    assert abs(played - 0.25) < 0.03 and abs(shown - 0.25) < 0.05
    labelled = GoalGAN(params.model_copy(update={"replay": "labelled"}), make_ctx(4))
    assert labelled.replay_share() == 0.5


def test_a_replayed_goal_is_played_once_and_never_labelled():
    cur = GoalGAN(small_gan_params(pretrain_steps=0, p_success=1.0, replay="once"), make_ctx(3))
    cur.success_buffer = np.array([[-2.0, 2.0], [2.0, 6.0]])
    c = cur.sample(6)
    assert len({tuple(x) for x in c.round(9)}) == 6  # six episodes, six noisy replays
    assert np.all(np.min(np.abs(c[:, None, :] - cur.success_buffer[None]).sum(-1), 1) < 3)
    step(cur, c, np.ones(6))
    assert (cur.goals, cur.pending, cur.replayed) == ([], {}, {})
    # labelled: the same buffer's goals are rolled out rollouts_per_goal times and labelled
    cur = GoalGAN(
        small_gan_params(pretrain_steps=0, p_success=1.0, replay="labelled", rollouts_per_goal=2),
        make_ctx(3),
    )
    cur.success_buffer = np.array([[-2.0, 2.0], [2.0, 6.0]])
    c = cur.sample(6)
    np.testing.assert_array_equal(c[0], c[1])
    step(cur, c, np.ones(6))
    assert len(cur.goals) == 3 and cur.labels == [0.0, 0.0, 0.0]  # mastered: not GOID


def test_goal_gan_checkpoint_from_before_its_options_resumes_only_as_it_was_trained():
    from sprlcli.errors import ConfigError

    old = dict(replay="labelled", gan="plain")
    cur = GoalGAN(small_gan_params(**old), make_ctx(0))
    drive_goal_gan(cur, 3, np.random.default_rng(0))
    state = cur.state_dict()
    del state["replayed"]  # sprl 0.1 kept no replayed goals
    again = GoalGAN(small_gan_params(**old), make_ctx(1))
    again.load_state_dict(state)
    np.testing.assert_array_equal(again.sample(8), cur.sample(8))
    with pytest.raises(ConfigError, match="replay: labelled"):
        GoalGAN(small_gan_params(), make_ctx(1)).load_state_dict(state)


def test_a_goal_gan_checkpoint_resumes_only_under_the_gan_it_was_trained_with():
    from sprlcli.errors import ConfigError

    cur = GoalGAN(small_gan_params(), make_ctx(0))
    state = cur.state_dict()
    other = GoalGAN(small_gan_params(gan="plain"), make_ctx(1))
    before = [t.clone() for t in other.generator.state_dict().values()]
    with pytest.raises(ConfigError, match="gan: reference"):
        other.load_state_dict(state)
    after = list(other.generator.state_dict().values())
    assert all(torch.equal(a, b) for a, b in zip(before, after, strict=True))  # untouched


def test_abandoned_episodes_drop_the_queued_copies_of_their_goals_under_replay_once():
    cur = GoalGAN(small_gan_params(pretrain_steps=0, rollouts_per_goal=3), make_ctx(2))
    cur.sample(2)  # one goal handed out twice, its third copy queued
    assert len(cur.queue) == 1
    cur.episodes_abandoned()
    assert (cur.queue, cur.pending, cur.replayed) == ([], {}, {})


def test_goal_gan_repeats_each_goal_for_its_label():
    cur = GoalGAN(small_gan_params(pretrain_steps=0, rollouts_per_goal=3), make_ctx(2))
    c = cur.sample(7)
    np.testing.assert_array_equal(c[0], c[2])
    assert not np.array_equal(c[2], c[3])
    np.testing.assert_array_equal(c[3], c[5])


# --------------------------------------------------------------------------- PLR


def test_plr_scores_and_priorities():
    adv = gae(np.array([1.0, 0.0]), np.zeros(2), np.zeros(2), np.array([0.0, 1.0]), 0.5, 1.0)
    np.testing.assert_allclose(adv, [1.0, 0.0])
    assert positive_value_loss(np.array([-1.0, 2.0, 0.0])) == pytest.approx(2 / 3)
    p = rank_probabilities(np.array([0.1, 3.0, 1.0]), beta=1.0)
    np.testing.assert_allclose(p, np.array([1 / 3, 1.0, 0.5]) / (11 / 6))
    # max_mc: mean of max(R_max - V(s_t), 0)
    assert max_mc_score(2.5, np.array([1.0, 2.0, 3.0])) == pytest.approx((1.5 + 0.5) / 3)


def drive_plr(cur: PLR, steps: int, n_env: int = 8, horizon: int = 10):
    """Episodes of ``horizon`` steps; reward 1 per step in the learnable region, 0 elsewhere.
    The fake critic predicts 0 everywhere, so only the region has positive value loss."""
    contexts = cur.sample(n_env)
    t = np.zeros(n_env, dtype=int)
    fresh = []
    for _ in range(steps):
        obs = np.concatenate([contexts, t[:, None]], axis=1)
        rew = in_region(contexts).astype(float)
        t += 1
        done = t >= horizon
        nxt = np.concatenate([contexts, t[:, None]], axis=1)
        cur.observe_transitions(obs, np.zeros((n_env, 2)), rew, nxt, done, contexts.copy())
        if done.any():
            new = cur.sample(int(done.sum()))
            fresh.append(new)
            contexts[done], t[done] = new, 0
    return np.concatenate(fresh)


@pytest.mark.parametrize("score", ["gae", "max_mc"])
def test_plr_replays_levels_with_high_value_loss(score):
    cur = PLR(PLR.Params(score=score), make_ctx(0, value_fn=lambda obs: np.zeros(len(obs))))
    drive_plr(cur, 2000)
    info = cur.update(episodes(np.zeros((0, 2)), np.zeros(0)))
    assert info["buffer"] == 100 and info["replaying"] and info["replayed"] > 0
    late = drive_plr(cur, 1000)
    # p = 0.7 of the draws are replays, nearly all of the top-ranked (region) levels
    assert in_region(late).mean() > 0.5
    assert in_region(cur.snapshot().particles).mean() > 0.5


def test_plr_needs_a_critic():
    cur = PLR(PLR.Params(), make_ctx(0))
    with pytest.raises(RuntimeError, match="critic"):
        drive_plr(cur, 20)


# --------------------------------------------------------------------------- VDS

C_STAR = np.array([2.0, 6.0])


def fake_disagreement(c: np.ndarray) -> np.ndarray:
    return np.exp(-np.sum((c - C_STAR) ** 2, axis=1))


def test_vds_samples_in_proportion_to_disagreement():
    cur = VDS(VDS.Params(), make_ctx(0))
    cur.disagreement_fn = fake_disagreement
    first = cur.sample(1000)
    assert np.linalg.norm(first.mean(0) - SPACE.low / 2 - SPACE.high / 2) < 0.5  # uniform
    info = cur.update(episodes(np.zeros((0, 2)), np.zeros(0)))
    snap = cur.snapshot()
    np.testing.assert_allclose(
        snap.weights, fake_disagreement(snap.particles) / fake_disagreement(snap.particles).sum()
    )
    x = cur.sample(4000)
    assert np.linalg.norm(x.mean(0) - C_STAR) < 0.3
    # P(|c - c*| < 1) under p ∝ d, estimated from the candidates, matches the samples.
    near = np.linalg.norm(snap.particles - C_STAR, axis=1) < 1
    expected = snap.weights[near].sum()
    assert abs((np.linalg.norm(x - C_STAR, axis=1) < 1).mean() - expected) < 0.05
    assert info["disagreement_max"] <= 1.0
    np.testing.assert_allclose(disagreement_probabilities(np.zeros(3)), 1 / 3)


def test_q_ensemble_learns_td_targets():
    rng = np.random.default_rng(0)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(0)
        model = QEnsemble(5, 4, [32, 32])
    opt = torch.optim.Adam(model.parameters(), lr=3e-3)
    x = rng.uniform(-1, 1, size=(1024, 4))
    r = np.sin(2 * x[:, 0]) + x[:, 1]  # terminal transitions: Q* = r
    losses = train_q_ensemble(model, opt, x, r, x, np.ones(1024), 0.9, 30, 8, rng)
    assert losses[-1] < 0.1 * losses[0]
    with torch.no_grad():
        q = model(torch.as_tensor(x, dtype=torch.float32)).numpy()
    assert np.abs(q.mean(0) - r).mean() < 0.15 and q.shape == (5, 1024)


def vds_ctx(seed: int) -> CurriculumContext:
    # s = [c, 0, 0]; a deterministic linear "policy"
    return make_ctx(
        seed,
        initial_obs_fn=lambda c, rng: np.concatenate([c, np.zeros((len(c), 2))], axis=1),
        policy_fn=lambda obs: -0.1 * obs[:, :2],
        steps_per_iteration=256,
    )


def drive_vds(cur: VDS, steps: int, n_env: int = 4, seed: int = 0) -> None:
    rng = np.random.default_rng(seed)
    contexts = cur.sample(n_env)
    for k in range(steps):
        obs = np.concatenate([contexts, rng.normal(size=(n_env, 2))], axis=1)
        act = rng.normal(size=(n_env, 2))
        done = np.full(n_env, (k + 1) % 16 == 0)
        rew = in_region(contexts).astype(float)
        cur.observe_transitions(obs, act, rew, obs + 0.01, done, contexts)
        if done.any():
            contexts = cur.sample(n_env)


def test_vds_trains_its_ensemble_and_uses_it():
    cur = VDS(VDS.Params(hidden=[32, 32], n_candidates=200), vds_ctx(0))
    drive_vds(cur, 64)
    info = cur.update(episodes(np.zeros((0, 2)), np.zeros(0)))
    assert info["trained"] and info["transitions"] == 256
    assert np.isfinite(info["td_loss_last_epoch"]) and info["disagreement_max"] > 0
    snap = cur.snapshot()
    assert len(snap.particles) == 200 and snap.weights.sum() == pytest.approx(1.0)
    np.testing.assert_allclose(
        snap.weights, disagreement_probabilities(cur.ensemble_disagreement(snap.particles))
    )


# --------------------------------------------------------------------------- parameters


@pytest.mark.parametrize("cls", [ACL, ALPGMM, GoalGAN, PLR, VDS])
def test_params_forbid_unknown_keys(cls):
    with pytest.raises(ValueError):
        cls.Params(not_a_param=1)


def test_plr_max_mc_scores_a_replayed_level_against_its_best_return():
    """max_mc (the paper's reference code): a level keeps the best discounted return seen on
    it, and a later, worse episode on it still scores R_max - V(s_t)."""
    vf = lambda o: np.full(len(o), 0.5)  # noqa: E731
    cur = PLR(PLR.Params(score="max_mc"), make_ctx(0, value_fn=vf, horizon=3))
    c = np.array([[1.0, 2.0]])

    def episode(reward: float) -> None:
        for t in range(3):
            obs = np.array([[1.0, 2.0, t]])
            cur.observe_transitions(obs, np.zeros((1, 2)), np.full(1, reward),
                                    obs + [0, 0, 1], np.array([t == 2]), c)  # fmt: skip

    best = 2.0 * (1 + 0.95 + 0.95**2)
    episode(2.0)
    assert cur.max_returns[0] == pytest.approx(best)
    assert cur.scores[0] == pytest.approx(best - 0.5)  # V = 0.5 at s_0 .. s_3
    episode(0.0)  # the same level again, no reward: still scored against the best
    assert len(cur.levels) == 1 and cur.max_returns[0] == pytest.approx(best)
    assert cur.scores[0] == pytest.approx(best - 0.5)


def test_plr_resumes_a_checkpoint_written_before_max_mc_only_with_the_gae_score():
    """A checkpoint without best returns was trained with gae (the only score then): it resumes
    under score gae, and under max_mc it is a ConfigError saying what to set."""
    from sprlcli.errors import ConfigError

    cur = PLR(PLR.Params(score="gae"), make_ctx(0, value_fn=lambda o: np.zeros(len(o))))
    drive_plr(cur, 50)
    state = cur.state_dict()
    del state["max_returns"]
    again = PLR(PLR.Params(score="gae"), make_ctx(1, value_fn=lambda o: np.zeros(len(o))))
    again.load_state_dict(state)
    np.testing.assert_array_equal(again.levels, cur.levels)
    np.testing.assert_array_equal(again.scores, cur.scores)
    assert again.max_returns.shape == (len(cur.levels),)
    with pytest.raises(ConfigError, match="score: gae"):
        PLR(PLR.Params(), make_ctx(1, value_fn=lambda o: np.zeros(len(o)))).load_state_dict(state)


def test_plr_max_mc_with_negative_returns():
    """Returns below 0 (pick-and-place's -1 per step): a new level's best return is its own
    return, not 0, so it scores R - V, not -V."""
    vf = lambda o: np.full(len(o), -5.0)  # noqa: E731
    cur = PLR(PLR.Params(score="max_mc"), make_ctx(0, value_fn=vf, horizon=3))
    c = np.array([[1.0, 2.0]])
    for t in range(3):
        obs = np.array([[1.0, 2.0, t]])
        cur.observe_transitions(obs, np.zeros((1, 2)), np.full(1, -1.0),
                                obs + [0, 0, 1], np.array([t == 2]), c)  # fmt: skip
    ret = -(1 + 0.95 + 0.95**2)
    assert cur.max_returns[0] == pytest.approx(ret)
    assert cur.scores[0] == pytest.approx(ret + 5.0)


def test_plr_bootstraps_only_at_the_time_limit():
    """With the horizon known, an episode cut at it bootstraps from V(s_T) (adding gamma V to
    the last advantage); without it every episode end counts as a termination."""

    def score(horizon: int | None) -> float:
        vf = lambda o: np.ones(len(o))  # noqa: E731 - a critic that is too low: rewards are 2
        cur = PLR(PLR.Params(score="gae", lam=1.0), make_ctx(0, value_fn=vf, horizon=horizon))
        c = np.array([[1.0, 2.0]])
        for t in range(5):
            obs = np.array([[1.0, 2.0, t]])
            done = np.array([t == 4])
            cur.observe_transitions(obs, np.zeros((1, 2)), np.full(1, 2.0), obs, done, c)
        return float(cur.scores[0])

    # deltas: 2 + 0.95 - 1 = 1.95 inside; last 1.95 (bootstrapped) or 2 - 1 = 1 (terminal)
    def advantages(deltas):  # A_t = sum_k (gamma lambda)^k delta_{t+k}, lambda = 1
        return np.array([sum(0.95**k * d for k, d in enumerate(deltas[t:])) for t in range(5)])

    adv_trunc = advantages(np.full(5, 1.95))
    adv_term = advantages(np.array([1.95, 1.95, 1.95, 1.95, 1.0]))
    assert score(5) == pytest.approx(adv_trunc.mean())
    assert score(None) == pytest.approx(adv_term.mean())


# --------------------------------------------------------------------------- review fixes


def test_plr_replays_on_a_finite_support_smaller_than_its_buffer():
    support = np.linspace(0.0, 1.0, 11)[:, None]
    space = ContextSpace(np.array([0.0]), np.array([1.0]), ("c",), support=support)
    ctx = CurriculumContext(
        space=space,
        target=Uniform([0.0], [1.0]),
        initial=lambda family: Uniform([0.0], [1.0]),
        rng=np.random.default_rng(0),
        gamma=0.95,
        value_fn=lambda obs: np.zeros(len(obs)),
    )
    cur = PLR(PLR.Params(), ctx)  # buffer_size 100 > 11 distinct levels
    contexts = cur.sample(4)
    for t in range(400):
        obs = np.concatenate([contexts, np.full((4, 1), t % 5)], axis=1)
        done = np.full(4, t % 5 == 4)
        cur.observe_transitions(obs, np.zeros((4, 1)), contexts[:, 0], obs, done, contexts.copy())
        if done.any():
            contexts = cur.sample(4)
    info = cur.update(episodes(np.zeros((0, 1)), np.zeros(0)))
    assert info["buffer"] == 11 and info["replaying"] and info["replayed"] > 0


def test_plr_forgets_episodes_cut_off_by_a_reset():
    vf = lambda o: np.zeros(len(o))  # noqa: E731
    cur = PLR(PLR.Params(score="gae", lam=1.0), make_ctx(0, value_fn=vf))
    c = np.array([[1.0, 2.0]])
    for t in range(6):  # an episode in flight when the loop resets every slot
        cur.observe_transitions(np.array([[1.0, 2.0, t]]), np.zeros((1, 2)), np.ones(1),
                                np.array([[1.0, 2.0, t + 1]]), np.array([False]), c)  # fmt: skip
    cur.episodes_abandoned()
    for t in range(3):  # a fresh 3-step episode with reward 1 per step, V = 0
        done = np.array([t == 2])
        cur.observe_transitions(np.array([[1.0, 2.0, t]]), np.zeros((1, 2)), np.ones(1),
                                np.array([[1.0, 2.0, t + 1]]), done, c)  # fmt: skip
    adv = [sum(0.95**k for k in range(3 - t)) for t in range(3)]  # terminal at step 3
    assert float(cur.scores[-1]) == pytest.approx(np.mean(adv))


def test_acl_weights_by_the_policy_the_batch_was_sampled_with(monkeypatch):
    import sprl_curricula.acl as acl_mod

    cur = ACL(ACL.Params(grid=4), make_ctx(0))
    c = cur.sample(40)
    step(cur, c, np.zeros(40))  # first plays: no progress yet
    seen = []
    real = acl_mod.exp3s_update

    def spy(w, arm, reward, pi, *args):
        seen.append(np.array(pi, copy=True))
        return real(w, arm, reward, pi, *args)

    monkeypatch.setattr(acl_mod, "exp3s_update", spy)
    pi_before = cur.policy()
    step(cur, c, np.random.default_rng(1).uniform(0, 5, 40))
    assert len(seen) > 1
    for pi in seen:
        np.testing.assert_array_equal(pi, pi_before)
