"""The per-iteration run files: cached formatting writes what a fresh formatting would."""

from __future__ import annotations

import csv
import io
import json

import numpy as np

from sprlcli.runs import LineCache, RunDir, RunState, _json_default


def _read(path):
    return path.read_bytes().decode()  # csv ends lines with \r\n; keep them


def _dictwriter_text(rows):
    fields = []
    for row in rows:
        fields.extend(k for k in row if k not in fields)
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=fields, restval="")
    writer.writeheader()
    writer.writerows(rows)
    return buf.getvalue()


def test_metrics_and_updates_equal_a_fresh_formatting_as_rows_grow(tmp_path):
    run = RunDir(tmp_path)
    rows, updates = [], []
    for i in range(1, 9):
        row = {"iteration": i, "learn_s": 0.25 + i, "train_return": float(i) / 3}
        if i % 3 == 0:
            row["eval_return"] = 1.5 * i  # a column that appears later
        rows.append(row)
        updates.append({"iteration": i, "beta": [0.1, 0.2], "x": np.float64(i)})
        run.write_metrics(rows)
        run.write_updates(updates)
        assert _read(tmp_path / "metrics.csv") == _dictwriter_text(rows)
        want = "".join(json.dumps(u, default=_json_default) + "\n" for u in updates)
        assert _read(tmp_path / "updates.jsonl") == want
        # checkpoint_s reaches a row after its first write, as train() does it
        row["checkpoint_s"] = 0.01 * i
    run.write_metrics(rows)
    assert _read(tmp_path / "metrics.csv") == _dictwriter_text(rows)
    # A resume hands over new row objects (from the checkpoint): they are formatted afresh.
    fresh = [dict(r, train_return=-1.0) for r in rows[:5]]
    run.write_metrics(fresh)
    assert _read(tmp_path / "metrics.csv") == _dictwriter_text(fresh)


def test_line_cache_formats_only_new_or_grown_items():
    cache, calls = LineCache(), []

    def fmt(d):
        calls.append(dict(d))
        return str(sorted(d.items()))

    items = [{"a": 1}, {"a": 2}]
    cache.lines(items, fmt)
    cache.lines(items, fmt)
    assert len(calls) == 2
    items[1]["b"] = 3
    items.append({"a": 4})
    assert cache.lines(items, fmt)[1] == str([("a", 2), ("b", 3)])
    assert len(calls) == 4
    cache.lines(items, fmt, context="other header")
    assert len(calls) == 7


def _checkpoint(run: RunDir, iteration: int) -> None:
    folder = run.checkpoints / f"iter_{iteration:05d}"
    folder.mkdir(parents=True)
    (folder / "state.pkl").write_bytes(b"")
    (folder / "agent.zip").write_bytes(b"")


def test_state_and_iterations_done_follow_the_checkpoint_resume_would_use(tmp_path):
    run = RunDir(tmp_path / "run")
    assert (run.state(), run.iterations_done()) == (RunState.NEW, 0)
    run.path.mkdir()
    assert (run.state(), run.iterations_done()) == (RunState.RESTART, 0)
    run.config_path.write_text("{}")
    _checkpoint(run, 3)
    _checkpoint(run, 4)
    # No LATEST (a kill between the rename and the pointer), then a garbage one: both fall back
    # to the newest whole checkpoint, as resume does, never to iteration 0.
    assert (run.state(), run.iterations_done()) == (RunState.RESUME, 4)
    (run.checkpoints / "LATEST").write_text("garbage")
    assert RunDir(run.path).iterations_done() == 4
    (run.checkpoints / "LATEST").write_text("iter_00003")
    assert RunDir(run.path).iterations_done() == 3
    run.mark_complete()
    assert run.state() is RunState.COMPLETE
    run.reopen()
    assert run.state() is RunState.RESUME
