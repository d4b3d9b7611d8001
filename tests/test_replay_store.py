"""SAC's replay buffer is checkpointed in segments: only what an iteration changed is written,
every kept checkpoint loads back exactly, and a resumed SAC run is the uninterrupted one."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from gymnasium import spaces
from sprl_agents import replay_store
from sprl_agents.replay_store import SegmentedReplayStore, changed_segments
from stable_baselines3.common.buffers import DictReplayBuffer, ReplayBuffer

OBS = spaces.Box(-1.0, 1.0, (6,), np.float32)
ACT = spaces.Box(-1.0, 1.0, (2,), np.float32)


def fill(buffer: ReplayBuffer, rows: int, rng: np.random.Generator) -> None:
    """Add ``rows`` vectorised steps of random transitions."""
    n = buffer.n_envs
    for _ in range(rows):
        obs = rng.standard_normal((n, *OBS.shape)).astype(np.float32)
        nxt = rng.standard_normal((n, *OBS.shape)).astype(np.float32)
        if isinstance(buffer, DictReplayBuffer):
            obs, nxt = {"o": obs}, {"o": nxt}
        buffer.add(
            obs,
            nxt,
            rng.standard_normal((n, 2)).astype(np.float32),
            rng.standard_normal(n).astype(np.float32),
            rng.random(n) < 0.1,
            [{} for _ in range(n)],
        )


def assert_same(a: ReplayBuffer, b: ReplayBuffer) -> None:
    arrays_a, arrays_b = replay_store.buffer_arrays(a), replay_store.buffer_arrays(b)
    assert arrays_a.keys() == arrays_b.keys() and arrays_a
    for key in arrays_a:
        np.testing.assert_array_equal(arrays_a[key], arrays_b[key], err_msg=key)
    assert (a.pos, a.full) == (b.pos, b.full)


def plain(size: int = 1000, n_envs: int = 2) -> ReplayBuffer:
    return ReplayBuffer(size, OBS, ACT, device="cpu", n_envs=n_envs)


def row_bytes(buffer: ReplayBuffer) -> int:
    return sum(a.nbytes // len(a) for a in replay_store.buffer_arrays(buffer).values())


@pytest.fixture
def small_segments(monkeypatch):
    """Segments of 10 rows of :func:`plain`'s buffers."""
    monkeypatch.setattr(replay_store, "SEGMENT_BYTES", 10 * row_bytes(plain(20)))


def test_changed_segments_follow_the_rows_written_since_the_last_save():
    # 10 rows from pos 95 of 100 wrap to pos 5: segments 9 (90-99) and 0 (0-9), 10 rows each
    assert changed_segments(95, 10, 5, 100, 10) == {9, 0}
    assert changed_segments(20, 5, 25, 100, 10) == {2}
    # the row at pos itself counts (optimize_memory_usage writes the next observation there)
    assert changed_segments(20, 10, 30, 100, 10) == {2, 3}
    assert changed_segments(20, 0, 20, 100, 10) == {2}
    # a whole buffer's worth, or counters that do not lead to pos: rewrite everything
    assert changed_segments(0, 100, 0, 100, 10) is None
    assert changed_segments(20, 5, 26, 100, 10) is None
    assert changed_segments(20, -1, 19, 100, 10) is None


@pytest.mark.parametrize("kind", [ReplayBuffer, DictReplayBuffer])
def test_a_checkpoint_writes_only_the_changed_segments_and_loads_back_exactly(
    tmp_path, monkeypatch, kind
):
    obs_space = spaces.Dict({"o": OBS}) if kind is DictReplayBuffer else OBS
    buffer = kind(1000, obs_space, ACT, device="cpu", n_envs=2)  # 500 rows of 2 envs
    rng = np.random.default_rng(0)
    store = SegmentedReplayStore(tmp_path / "store")
    monkeypatch.setattr(replay_store, "SEGMENT_BYTES", 50 * row_bytes(buffer))  # 10 segments
    steps = 0
    written: list[set[str]] = []
    for i, rows in enumerate([120, 30, 400]):  # the last one wraps around
        fill(buffer, rows, rng)
        steps += rows * 2
        before = {p.name for p in (tmp_path / "store").glob("*.npz")}
        ckpt = tmp_path / f"iter_{i}"
        ckpt.mkdir()
        store.save(buffer, ckpt / "agent.zip.replay.json", steps)
        written.append({p.name for p in (tmp_path / "store").glob("*.npz")} - before)
        fresh = kind(1000, obs_space, ACT, device="cpu", n_envs=2)
        SegmentedReplayStore(tmp_path).load(fresh, ckpt / "agent.zip.replay.json", steps)
        assert_same(buffer, fresh)
    # all 10 at first; then rows 120-150 (segments 2, 3: the row at pos 150 too); then
    # 400 rows from 150 wrap to 50: segments 3..9, 0 and 1 (row 50 is in segment 1)
    assert [len(w) for w in written] == [10, 2, 9]
    manifest = json.loads((tmp_path / "iter_1" / "agent.zip.replay.json").read_text())
    assert manifest["store"] == "../store" and manifest["pos"] == 150


def save_as_a_run_does(store, buffer, root, i, steps):
    """Checkpoint ``i`` into ``root/iter_i``, then drop all but the newest two (as RunDir)."""
    ckpt = root / f"iter_{i:05d}"
    ckpt.mkdir()
    store.save(buffer, ckpt / "agent.zip.replay.json", steps)
    for old in sorted(root.glob("iter_*"))[:-2]:
        shutil.rmtree(old)
    return ckpt / "agent.zip.replay.json"


def test_files_no_kept_checkpoint_names_are_deleted_and_kept_ones_stay_valid(
    tmp_path, small_segments
):
    buffer = plain(200)  # 100 rows, segments of 10
    rng = np.random.default_rng(1)
    root = tmp_path / "checkpoints"
    root.mkdir()
    store = SegmentedReplayStore(root / "agent_store")
    steps, named = 0, []
    for i in range(6):
        fill(buffer, 30, rng)
        steps += 60
        manifest = save_as_a_run_does(store, buffer, root, i, steps)
        named.append(set(json.loads(manifest.read_text())["segments"]))
        kept = sorted(root.glob("iter_*/agent.zip.replay.json"))
        for m in kept:  # each kept checkpoint loads
            SegmentedReplayStore(tmp_path).load(plain(200), m, 0)
        fresh = plain(200)
        SegmentedReplayStore(tmp_path).load(fresh, kept[-1], 0)
        assert_same(buffer, fresh)  # and the newest is the buffer
    on_disk = {p.name for p in (root / "agent_store").glob("*.npz")}
    # the files of the last three saves: the two kept checkpoints and the one dropped last
    assert on_disk == named[-1] | named[-2] | named[-3]
    assert on_disk != set().union(*named)  # older ones were deleted


def test_a_leftover_newer_checkpoint_keeps_its_segments(tmp_path, small_segments):
    """A kill after a checkpoint was renamed into place but before LATEST named it: resume
    loads the older one, and the newer one stays whole until the run drops it."""
    buffer = plain(200)
    rng = np.random.default_rng(4)
    root = tmp_path / "checkpoints"
    root.mkdir()
    writer = SegmentedReplayStore(root / "agent_store")
    for i in range(3):
        fill(buffer, 30, rng)
        save_as_a_run_does(writer, buffer, root, i, (i + 1) * 60)
    # LATEST said iter 1: resume from it, and save on (iter 3, 4) while iter 2 is still there
    resumed = plain(200)
    reader = SegmentedReplayStore(root / "agent_store")
    reader.load(resumed, root / "iter_00001" / "agent.zip.replay.json", 120)
    leftover = root / "iter_00002" / "agent.zip.replay.json"
    for i in (3, 4):
        fill(resumed, 30, rng)
        ckpt = root / f"iter_{i:05d}"
        ckpt.mkdir()
        reader.save(resumed, ckpt / "agent.zip.replay.json", 120 + (i - 2) * 60)
        SegmentedReplayStore(tmp_path).load(plain(200), leftover, 0)  # still whole


def test_a_run_reached_through_a_symlink_resumes_again_and_again(tmp_path, small_segments):
    real = tmp_path / "scratch" / "user" / "deep"
    real.mkdir(parents=True)
    (tmp_path / "runs").symlink_to(real)
    root = tmp_path / "runs" / "run" / "checkpoints"
    root.mkdir(parents=True)
    buffer = plain(200)
    rng = np.random.default_rng(5)
    store = SegmentedReplayStore(root / "agent_store")
    fill(buffer, 30, rng)
    manifest = save_as_a_run_does(store, buffer, root, 0, 60)
    for i in (1, 2, 3):  # resume, save, resume again: every time through the link
        agent_buffer = plain(200)
        store = SegmentedReplayStore(root / "agent_store")
        store.load(agent_buffer, manifest, i * 60)
        fill(agent_buffer, 30, rng)
        manifest = save_as_a_run_does(store, agent_buffer, root, i, (i + 1) * 60)
        assert json.loads(manifest.read_text())["store"] == "../agent_store"
    SegmentedReplayStore(tmp_path).load(plain(200), manifest, 0)


def test_another_segment_size_after_a_resume_rewrites_every_segment(tmp_path, monkeypatch):
    """A later sprl with another SEGMENT_BYTES must not mix the old files into its layout."""
    buffer = plain(1000)  # 500 rows
    rng = np.random.default_rng(6)
    monkeypatch.setattr(replay_store, "SEGMENT_BYTES", 50 * row_bytes(buffer))  # 10 segments
    fill(buffer, 120, rng)
    (tmp_path / "a").mkdir()
    SegmentedReplayStore(tmp_path / "store").save(buffer, tmp_path / "a" / "m.json", 240)
    monkeypatch.setattr(replay_store, "SEGMENT_BYTES", 55 * row_bytes(buffer))  # 10 too
    store = SegmentedReplayStore(tmp_path)
    store.load(buffer, tmp_path / "a" / "m.json", 240)
    fill(buffer, 10, rng)
    (tmp_path / "b").mkdir()
    store.save(buffer, tmp_path / "b" / "m.json", 260)
    fresh = plain(1000)
    SegmentedReplayStore(tmp_path).load(fresh, tmp_path / "b" / "m.json", 0)
    assert_same(buffer, fresh)


def test_a_one_env_agent_loads_a_checkpoint_of_several_envs(tmp_path, small_segments):
    """sprl watch and sprl evaluate build the agent on one env: the buffer keeps its layout."""
    buffer = plain(200, n_envs=2)
    fill(buffer, 30, np.random.default_rng(7))
    (tmp_path / "a").mkdir()
    SegmentedReplayStore(tmp_path / "store").save(buffer, tmp_path / "a" / "m.json", 60)
    loaded = SegmentedReplayStore(tmp_path).load(plain(200, n_envs=1), tmp_path / "a" / "m.json", 0)
    assert loaded.n_envs == 2
    assert_same(buffer, loaded)
    other = ReplayBuffer(200, spaces.Box(-1, 1, (3,), np.float32), ACT, device="cpu")
    with pytest.raises(ValueError, match="other transitions"):
        SegmentedReplayStore(tmp_path).load(other, tmp_path / "a" / "m.json", 0)


def test_the_first_save_after_a_load_deletes_nothing(tmp_path, small_segments):
    """The older checkpoint that a run keeps names files the resumed agent never saw."""
    buffer = plain(200)
    rng = np.random.default_rng(2)
    writer = SegmentedReplayStore(tmp_path / "store")
    manifests = []
    for i in range(3):
        fill(buffer, 40, rng)
        (tmp_path / f"iter_{i}").mkdir()
        manifests.append(tmp_path / f"iter_{i}" / "m.json")
        writer.save(buffer, manifests[-1], (i + 1) * 80)
    resumed = plain(200)
    reader = SegmentedReplayStore(tmp_path)
    reader.load(resumed, manifests[-1], 240)
    fill(resumed, 40, rng)
    (tmp_path / "iter_3").mkdir()
    reader.save(resumed, tmp_path / "iter_3" / "m.json", 320)
    SegmentedReplayStore(tmp_path).load(plain(200), manifests[-2], 0)  # still whole


def test_a_missing_segment_or_another_buffer_is_named(tmp_path, small_segments):
    buffer = plain(200)
    fill(buffer, 10, np.random.default_rng(3))
    store = SegmentedReplayStore(tmp_path / "store")
    store.save(buffer, tmp_path / "m.json", 20)
    with pytest.raises(ValueError, match="other transitions"):
        other = ReplayBuffer(200, spaces.Box(-1, 1, (3,), np.float32), ACT, device="cpu")
        SegmentedReplayStore(tmp_path).load(other, tmp_path / "m.json", 20)
    victim = sorted((tmp_path / "store").glob("*.npz"))[0]
    victim.unlink()
    with pytest.raises(ValueError, match=f"{victim.name}.*is missing"):
        SegmentedReplayStore(tmp_path).load(plain(200), tmp_path / "m.json", 20)


# --------------------------------------------------------------------------- end to end


def sac_config(iterations: int):
    from sprlcli import config as cfgmod

    raw = cfgmod.build_raw(
        {},
        {
            "env.name": "point_mass",
            "env.target": "mu1",
            "agent.name": "sac",
            "curriculum.name": "random",
            "train.iterations": iterations,
            "train.steps_per_iteration": 200,
            "train.n_envs": 2,
        },
        [
            "train.eval_every=0",
            "agent.params.learning_starts=100",
            "agent.params.batch_size=32",
            "agent.params.buffer_size=600",
        ],
    )
    return cfgmod.resolve(cfgmod.validate(raw, "test"), "test")


def test_a_sac_run_checkpoints_its_buffer_in_the_store_and_resumes_it_exactly(
    tmp_path, monkeypatch
):
    from sprlcli.runs import RunDir
    from sprlcli.training import Session, train

    monkeypatch.setattr(replay_store, "SEGMENT_BYTES", 4096)  # several segments of 300 rows
    cfg = sac_config(3)
    run = RunDir.create(tmp_path / "run", cfg, ["test"])
    trained = train(cfg, run)
    ckpts = sorted(run.checkpoints.glob("iter_*"))
    assert [c.name for c in ckpts] == ["iter_00002", "iter_00003"]
    for c in ckpts:  # the buffer is in the store, named by a manifest; no whole-buffer pickle
        manifest = json.loads((c / "agent.zip.replay.json").read_text())
        assert len(manifest["segments"]) > 1
        assert all((run.agent_store / name).is_file() for name in manifest["segments"])
        assert not list(c.glob("*.replay.pkl"))
    assert not list(run.final_model.parent.glob("*.replay.*"))  # the final model has no buffer

    resumed = Session.build(cfg)
    assert resumed.restore(run)
    assert_same(trained.agent.model.replay_buffer, resumed.agent.model.replay_buffer)
    assert resumed.agent.model.num_timesteps == trained.agent.model.num_timesteps == 600

    more = sac_config(5)
    run.write_config(more)
    run.reopen()
    train(more, run, resume=True)  # two more checkpoints from the store it loaded
    assert run.load_state(run.latest_checkpoint())["iteration"] == 5
    again = Session.build(more)
    assert again.restore(run) and again.agent.model.num_timesteps == 1000

    from sprlcli.watch import load_policy

    policy = load_policy(run.path, 4)  # a one-env agent on a checkpoint of two envs
    assert policy is not None


def test_evaluating_and_watching_a_sac_checkpoint_read_no_replay_buffer(tmp_path):
    """Acting needs only the policy: a checkpoint evaluates and plays with its run's replay
    store gone (a copied checkpoint), and the loaded agent holds no transitions."""
    import shutil

    from sprlcli.evaluate_run import evaluate_run
    from sprlcli.runs import RunDir
    from sprlcli.training import train
    from sprlcli.watch import load_policy

    cfg = sac_config(3)
    run = RunDir.create(tmp_path / "run", cfg, ["test"])
    train(cfg, run)
    shutil.rmtree(run.agent_store)  # what a resume would need, and acting must not

    policy = load_policy(run.path, 3)
    assert policy.session.agent.model.replay_buffer.size() == 0
    action = policy.act(policy.session.env.initial_observations(np.zeros((1, 2)), None)[0])
    assert np.isfinite(action).all()
    results = evaluate_run(run.path, episodes=2, use_checkpoint=True)
    assert results["model"] == "checkpoint iter_00003"
    assert np.isfinite(results["targets"]["mu1"]["return"])
