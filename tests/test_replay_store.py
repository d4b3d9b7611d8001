"""SAC's replay buffer is checkpointed in segments: only what an iteration changed is written,
every kept checkpoint loads back exactly, and a resumed SAC run is the uninterrupted one."""

from __future__ import annotations

import json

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


def test_files_no_recent_checkpoint_names_are_deleted_and_kept_ones_stay_valid(
    tmp_path, small_segments
):
    buffer = plain(200)  # 100 rows
    rng = np.random.default_rng(1)
    store = SegmentedReplayStore(tmp_path / "store")
    steps, manifests = 0, []
    for i in range(6):
        fill(buffer, 30, rng)
        steps += 60
        ckpt = tmp_path / f"iter_{i}"
        ckpt.mkdir()
        manifests.append(ckpt / "agent.zip.replay.json")
        store.save(buffer, manifests[-1], steps)
    named = [set(json.loads(m.read_text())["segments"]) for m in manifests]
    on_disk = {p.name for p in (tmp_path / "store").glob("*.npz")}
    # the newest three manifests' files (the run's two checkpoints and the one before them)
    assert on_disk == named[-1] | named[-2] | named[-3]
    for m in manifests[-3:]:  # each of them still loads
        SegmentedReplayStore(tmp_path).load(plain(200), m, 0)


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
    with pytest.raises(ValueError, match="another env, n_envs or buffer_size"):
        SegmentedReplayStore(tmp_path).load(plain(400), tmp_path / "m.json", 20)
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
