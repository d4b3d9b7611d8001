"""A checkpoint's loop state pickles its tensors as numpy arrays and reads them back exact."""

from __future__ import annotations

import pickle
import sys
import warnings

import numpy as np
import pytest
import torch

from sprlcli import state_pickle
from sprlcli.runs import RunDir


def _dumped(state) -> bytes:
    return state_pickle.dumps(state)


def _assert_same(a, b) -> None:
    """Equal structure, types, dtypes, shapes and bits (NaN included)."""
    assert type(a) is type(b), (type(a), type(b))
    if isinstance(a, dict):
        assert list(a) == list(b)
        for k in a:
            _assert_same(a[k], b[k])
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b)
        for x, y in zip(a, b, strict=True):
            _assert_same(x, y)
    elif isinstance(a, torch.Tensor):
        assert (a.dtype, a.shape, a.requires_grad) == (b.dtype, b.shape, b.requires_grad)
        assert torch.equal(_bits(a), _bits(b))
    elif isinstance(a, np.ndarray):
        assert a.dtype == b.dtype and np.array_equal(a, b, equal_nan=True)
    else:
        assert a == b


def _bits(t: torch.Tensor) -> torch.Tensor:
    return t.detach().contiguous().view(-1).view(torch.uint8)


def _network_state() -> dict:
    torch.manual_seed(3)
    net = torch.nn.Sequential(torch.nn.Linear(3, 8), torch.nn.Tanh(), torch.nn.Linear(8, 1))
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    net(torch.randn(5, 3)).pow(2).mean().backward()
    opt.step()
    return {"model": net.state_dict(), "optimizer": opt.state_dict()}


def test_plain_tensors_round_trip_exactly_without_torchs_storage_reduction():
    state = {
        **_network_state(),
        "torch_rng": torch.get_rng_state(),  # uint8
        "f64": torch.tensor([1.0, float("nan"), -0.0, float("inf")], dtype=torch.float64),
        "i64": torch.arange(6).reshape(2, 3),
        "flags": torch.tensor([True, False]),
        "scalar": torch.tensor(7.0),  # 0-d, as an optimiser's step counter
        "transposed": torch.randn(3, 4).t(),  # not contiguous
        "numpy": np.linspace(0.0, 1.0, 5),
        "rows": [{"iteration": 1, "time_s": 0.5}],
    }
    data = _dumped(state)
    assert b"_rebuild_tensor" not in data  # no tensor took torch's per-storage path
    back = pickle.loads(data)
    _assert_same(state, back)
    # What torch's own pickling (every checkpoint written before) loads to is the same state.
    _assert_same(pickle.loads(pickle.dumps(state)), back)


def test_loaded_tensors_are_writable_and_load_into_a_network_and_optimiser():
    state = _network_state()
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # torch warns on a tensor over a read-only array
        back = pickle.loads(_dumped(state))
        back["model"]["0.weight"].add_(0.0)
    net = torch.nn.Sequential(torch.nn.Linear(3, 8), torch.nn.Tanh(), torch.nn.Linear(8, 1))
    net.load_state_dict(back["model"])
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    opt.load_state_dict(back["optimizer"])
    _assert_same(state["model"], net.state_dict())


def test_tensors_numpy_cannot_hold_keep_torchs_own_pickling():
    param = torch.nn.Parameter(torch.randn(2))
    tagged = torch.zeros(2)
    tagged.origin = "note"  # type: ignore[attr-defined]
    state = {
        "tagged": tagged,
        "bf16": torch.tensor([1.5, -2.0], dtype=torch.bfloat16),
        "grad": torch.randn(2, requires_grad=True),
        "param": param,
        "conj": torch.tensor([1 + 2j]).conj(),
    }
    back = pickle.loads(_dumped(state))
    for key in ("bf16", "grad", "param", "tagged"):
        _assert_same(state[key], back[key])
    assert back["tagged"].origin == "note"
    assert torch.equal(back["conj"].resolve_conj(), state["conj"].resolve_conj())


def test_without_torch_imported_the_state_is_a_plain_pickle(monkeypatch):
    monkeypatch.delitem(sys.modules, "torch")
    state = {"iteration": 3, "x": np.arange(3)}
    assert _dumped(state) == pickle.dumps(state, protocol=pickle.HIGHEST_PROTOCOL)


def test_a_checkpoint_written_this_way_loads_through_the_run_directory(tmp_path):
    run = RunDir(tmp_path / "run")
    state = {
        "iteration": 2,
        "curriculum": _network_state(),
        "rows": [],
        "updates": [],
        "torch_rng": torch.get_rng_state(),
        "env_steps": 10,
        "settings": {},
    }
    run.save_checkpoint(2, state, lambda path: open(path, "wb").close())
    loaded = run.load_state(run.latest_checkpoint())
    _assert_same(state["curriculum"], loaded["curriculum"])
    _assert_same(state["torch_rng"], loaded["torch_rng"])


@pytest.mark.parametrize("dtype", [torch.float16, torch.int8, torch.int16, torch.complex64])
def test_every_numpy_dtype_round_trips(dtype):
    t = (torch.randn(4) * 10).to(dtype)
    _assert_same(t, pickle.loads(_dumped(t)))
